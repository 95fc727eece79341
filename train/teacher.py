"""Whole-frame targets from a trained net (the teacher), for a student trained on whole frames.

The partial labels name one direction per frame.  A net trained on them, run on the full image
through the runtime's decoder, names all three, and that full-image max is exactly what the
evaluation and the robot read.  A view, though, sees only itself (docs/benchmarks.md, "What the
net gets wrong on a drive it trained on"), so a net trained on views meets the full frame only at
test time.  The student (`tracenet train --teacher MODEL.onnx --full-frames N`) is trained on
whole frames of every training drive, labelled or not, against:

- the trajectory's own knowledge where it has any: the frame's own direction and the other
  drives' directions +1, its absent directions -1 (these always win);
- the teacher's full-image probability elsewhere: >= hi -> +1, <= lo -> -1, in between unknown.

No truth is read: the teacher was trained on the partial labels only.  The scores are computed
once per (teacher file, drive) and cached beside the checkpoint (teacher-scores.npz, written
atomically), so a resumed run does not score again.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from runtime.decode import decode
from runtime.files import atomic_path

CACHE = "teacher-scores.npz"
# how frames reach the teacher (OnnxPredictor(resize=True)); part of the cache key, so scores
# computed under another rule are recomputed, not reused (before: a stretch to the input size)
PREPROCESS = "robot_input"


def file_digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def score_drive(predictor, drive, classes, progress=None) -> np.ndarray:
    """(F, K) the decoder's probability of each class (in `classes` order) on every frame."""
    order = [predictor.classes.index(c) for c in classes]
    out = np.zeros((len(drive), len(classes)), np.float32)
    for i in range(len(drive)):
        att, dist, _, layout = predictor(drive.image(i))
        probs = [a.probability for a in decode(att, dist, layout)]
        out[i] = [probs[k] for k in order]
        if progress is not None:
            progress.update(1)
    return out


def teacher_scores(model_path, drives, classes, cache_dir, threads: int = 2, show_progress: bool = True) -> list:
    """Per drive, (F, K) probabilities from the teacher file; read from cache_dir/teacher-scores.npz
    when it holds this file's scores for these drives, else computed and cached."""
    from train.evaluate import OnnxPredictor

    model_path = Path(model_path)
    if model_path.suffix != ".onnx" or not model_path.is_file():
        raise FileNotFoundError(f"{model_path}: the teacher must be an exported .onnx file")
    digest = file_digest(model_path)
    keys = [f"{d.name}:{len(d)}" for d in drives]
    cache = Path(cache_dir) / CACHE
    if cache.exists():
        with np.load(cache) as z:
            made_by = str(z["preprocess"]) if "preprocess" in z.files else "stretch"
            if str(z["digest"]) == digest and list(z["keys"]) == keys and made_by == PREPROCESS:
                return [z[f"d{i}"] for i in range(len(drives))]
    predictor = OnnxPredictor(model_path, threads, resize=True)  # probabilities only
    missing = [c for c in classes if c not in predictor.classes]
    if missing:
        raise ValueError(f"{model_path}: the teacher has no class {', '.join(missing)}")
    bar = None
    if show_progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(d) for d in drives), desc="teacher", ncols=90, leave=False)
    scores = [score_drive(predictor, d, classes, bar) for d in drives]
    if bar is not None:
        bar.close()
    with atomic_path(cache, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, digest=digest, keys=np.array(keys), preprocess=PREPROCESS,
                     **{f"d{i}": s for i, s in enumerate(scores)})
    return scores


def frame_targets(probs: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(F, K) probabilities -> (F, K) targets: +1 at >= hi, -1 at <= lo, 0 (unknown) between."""
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"teacher band ({lo}, {hi}): need 0 <= lo < hi <= 1")
    y = np.zeros(probs.shape, np.float32)
    y[probs >= hi] = 1.0
    y[probs <= lo] = -1.0
    return y
