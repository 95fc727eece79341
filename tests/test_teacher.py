"""Whole frames on a teacher's targets (train/teacher.py, `tracenet train --teacher`): the band,
the trajectory's knowledge winning over the teacher, the mirror, the cached scores, a real run."""
import numpy as np
import pytest
import torch

from export.onnx_export import export_checkpoint
from runtime.drivelog import read_drive
from runtime.decode import decode
from tests.train_factory import make_labelled_drives
from train import teacher
from train.checkpoint import read_payload
from train.dataset import Example, ViewSampler, teacher_examples
from train.evaluate import OnnxPredictor
from train.model.config import CLASSES
from train.trainer import TrainConfig, train
from train.views import PartialLabel

TINY = {"backbone": "mobilenetv2", "width_mult": 0.25, "att_hidden": 16, "dist_hidden": 8}
S, L, R = (CLASSES.index(c) for c in ("straight", "left", "right"))


def test_band_maps_probabilities_to_targets():
    p = np.array([[0.95, 0.5, 0.05], [0.9, 0.1, 0.11]], np.float32)
    assert teacher.frame_targets(p, 0.1, 0.9).tolist() == [[1, 0, -1], [1, -1, 0]]
    with pytest.raises(ValueError, match="teacher band"):
        teacher.frame_targets(p, 0.9, 0.1)


class _Store:
    def image(self, drive, frame):
        return np.zeros((240, 320, 3), np.uint8)


def test_the_trajectory_wins_over_the_teacher_and_the_mirror_swaps_it():
    """A labelled left frame whose teacher says left 0 / right 1 / straight 0.5 (unknown), and
    whose labels list right absent: left +1 (own), right -1 (absent), straight unknown.  An
    unlabelled frame takes the teacher's targets as they are, its pseudo class forced nowhere."""
    lab = Example(0, 0, PartialLabel(L, 60.0, 120.0, 0.0), absent=(R,))
    scores = {0: np.zeros((2, len(CLASSES)), np.float32)}
    scores[0][:, [S, L, R]] = [[0.5, 0.0, 1.0], [0.02, 0.95, 0.5]]
    pool = teacher_examples([lab], [0], scores, 0.1, 0.9)
    assert [e.pseudo for e in pool] == [False, True] and pool[1].label.cls == L
    sampler = ViewSampler(_Store(), [lab], 224, mirror=False, frame_examples=pool[:1])
    _, y = sampler.full_batch(np.random.default_rng(0), 1)
    assert y[0, [S, L, R]].tolist() == [0.0, 1.0, -1.0]
    sampler = ViewSampler(_Store(), [lab], 224, mirror=False, frame_examples=pool[1:])
    _, y = sampler.full_batch(np.random.default_rng(0), 1)
    assert y[0, [S, L, R]].tolist() == [-1.0, 1.0, 0.0]
    mirrored = ViewSampler(_Store(), [lab], 224, mirror=True, frame_examples=pool[1:])
    _, y = mirrored.full_batch(np.random.default_rng(1), 40)
    assert {tuple(r) for r in y[:, [S, L, R]].tolist()} == {(-1.0, 1.0, 0.0), (-1.0, 0.0, 1.0)}


def test_student_trains_on_cached_teacher_scores(tmp_path, monkeypatch):
    index = make_labelled_drives(tmp_path, n_frames=15, unlabelled_tail=3)
    base = dict(labels=str(index), epochs=1, steps_per_epoch=2, warmup_steps=1, straight_keep=1.0,
                augment="none", val_fraction=0.3, threads=1, model=dict(TINY))
    first = train(TrainConfig(out=str(tmp_path / "teacher"), batch_size=4, **base), progress=False)
    onnx_path = tmp_path / "teacher.onnx"
    export_checkpoint(first, onnx_path, (240, 320), log=lambda line: None)

    student = train(TrainConfig(out=str(tmp_path / "student"), teacher=str(onnx_path), full_frames=2,
                                batch_size=0, init=str(first), **base), progress=False)
    with np.load(tmp_path / "student" / teacher.CACHE) as z:
        scores = z["d0"]
    drive = read_drive(tmp_path / "drive_0")
    assert scores.shape == (15, len(CLASSES)) and ((scores >= 0) & (scores <= 1)).all()
    pred = OnnxPredictor(onnx_path)
    att, dist, _, layout = pred(drive.image(13))   # an unlabelled frame is scored too
    want = {a.direction: a.probability for a in decode(att, dist, layout)}
    assert scores[13].tolist() == pytest.approx([want[c] for c in CLASSES], abs=1e-6)
    p = read_payload(student)
    assert p["extra"]["train_config"]["teacher"] == str(onnx_path)
    assert p["extra"]["train_config"]["init"] == str(first)
    a, b = read_payload(first)["model"], p["model"]
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))

    # a second run over the same file and drives reads the cache instead of scoring again
    monkeypatch.setattr(teacher, "score_drive", lambda *a, **k: pytest.fail("scored again"))
    train(TrainConfig(out=str(tmp_path / "student"), teacher=str(onnx_path), full_frames=2, batch_size=0,
                      **base), overwrite=True, progress=False)   # the cache stays
    # ... but not a cache its frames reached another way (files written before the robot's crop
    # rule have no "preprocess" entry: they were stretched)
    cache = tmp_path / "student" / teacher.CACHE
    with np.load(cache) as z:
        old = {k: z[k] for k in z.files if k != "preprocess"}
    np.savez(cache, **old)
    rescored = []
    monkeypatch.setattr(teacher, "score_drive", lambda p, d, c, bar=None: rescored.append(d) or np.zeros((len(d), len(c))))
    teacher.teacher_scores(onnx_path, [read_drive(tmp_path / "drive_0")], CLASSES, tmp_path / "student",
                           threads=1, show_progress=False)
    assert len(rescored) == 1
    with np.load(cache) as z:
        assert str(z["preprocess"]) == teacher.PREPROCESS
    with pytest.raises(ValueError, match="--teacher sets the targets of whole frames"):
        train(TrainConfig(out=str(tmp_path / "x"), teacher=str(onnx_path), batch_size=4, **base), progress=False)
