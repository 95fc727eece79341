"""Per-frame photometric normalisation: the module, its frame statistics in training views, the
model's sliding-window equivalence with them, and the exported graph (train/model/photometric.py)."""
from __future__ import annotations

import collections

import numpy as np
import onnx
import pytest
import torch

from export import verify
from export.onnx_export import export_checkpoint
from runtime.inference import ModelSession
from tests.test_export import tiny_checkpoint
from train import augment as A
from train.checkpoint import load_checkpoint
from train.dataset import Example, ViewSampler, to_tensor
from train.model.config import IMAGENET_MEAN, IMAGENET_STD
from train.model.photometric import PhotometricNorm, frame_statistics
from train.views import PartialLabel

torch.set_num_threads(1)
MODES = ("standardise", "grey_world")


def tensor(img):
    return to_tensor([img], IMAGENET_MEAN, IMAGENET_STD)


def dusk(img):
    return A.white_balance(A.brightness(img, 0.4), 0.6)  # uint8, 0.4x as bright with a warm cast


@pytest.fixture(scope="module")
def scene():
    return A.demo_scene(0, hw=(96, 160))


@pytest.mark.parametrize("mode", MODES)
def test_norm_undoes_a_dim_warm_cast(scene, mode):
    x, xd = tensor(scene), tensor(dusk(scene))
    norm = PhotometricNorm(mode)
    before = (x - xd).abs().mean().item()
    after = (norm(x) - norm(xd)).abs().mean().item()
    assert before > 0.8
    assert after < 0.05 * before, (before, after)
    assert norm(x).shape == x.shape


def test_norm_floors_flat_frames_and_rejects_bad_modes():
    black = tensor(np.zeros((32, 32, 3), np.uint8))
    for mode in PhotometricNorm.MODES:
        assert torch.isfinite(PhotometricNorm(mode)(black)).all()
    assert torch.equal(PhotometricNorm("none")(black), black)
    with pytest.raises(ValueError, match="mode"):
        PhotometricNorm("histogram")


def test_frame_statistics_are_the_modules_own(scene):
    mu, sd = PhotometricNorm.statistics(tensor(scene))
    s = frame_statistics(scene)
    np.testing.assert_allclose(s[0], mu.flatten().numpy(), atol=1e-5)
    np.testing.assert_allclose(s[1], sd.flatten().numpy(), atol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_a_view_with_its_frames_statistics_is_the_crop_of_the_normalised_frame(scene, mode):
    norm = PhotometricNorm(mode)
    full = norm(tensor(scene))
    view = np.ascontiguousarray(scene[16:80, 32:128])
    given = norm(tensor(view), torch.from_numpy(frame_statistics(scene))[None])
    torch.testing.assert_close(given, full[:, :, 16:80, 32:128], atol=1e-5, rtol=1e-5)
    own = norm(tensor(view))  # the view's own statistics: not the same pixels
    assert (own - full[:, :, 16:80, 32:128]).abs().mean() > 0.02


def test_sampler_gives_each_view_its_augmented_frames_statistics():
    frame = A.demo_scene(3, hw=(314, 628), junction=True)

    class Store:
        def image(self, d, f):
            return frame

    exs = [Example(0, i, PartialLabel(c, 314.0, 200.0, 5.0)) for i, c in enumerate((0, 1, 2, 0, 1, 2))]
    plain = ViewSampler(Store(), exs, 224, mirror=False, frame_stats=True)
    _, t, _ = plain.batch(np.random.default_rng(0), 6)
    assert t["frame_stats"].shape == (6, 2, 3)
    for s in t["frame_stats"].numpy():
        np.testing.assert_allclose(s, frame_statistics(frame), atol=1e-6)
    assert "frame_stats" not in ViewSampler(Store(), exs, 224).batch(np.random.default_rng(0), 2)[1]
    # under augmentation: the statistics of the whole frame under that view's light, from a subsample
    aug = A.Augmenter("strong")
    sampler = ViewSampler(Store(), exs, 224, mirror=False, augmenter=aug, frame_stats=True)
    p = A.AugmentParams(brightness=0.45, temperature=0.7, contrast=0.8, gamma=1.3)
    got = sampler._frame_statistics(frame, p)
    want = frame_statistics(aug.apply(frame, p)[0])
    np.testing.assert_allclose(got, want, atol=0.01)
    assert np.abs(want - frame_statistics(frame)).max() > 0.3  # the light changed them a lot


@pytest.fixture(scope="module", params=MODES)
def photo_ckpt(request, tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("photo") / f"{request.param}.pt", photometric_norm=request.param)


def test_model_full_frame_equals_views_with_frame_statistics(photo_ckpt):
    """The paper's test time (full image = sliding window of the training views) with per-frame
    statistics: a grid-aligned crop with the full frame's statistics gives the same cells."""
    net = load_checkpoint(photo_ckpt)[0].eval()
    img = verify.probe_frame((480, 480), seed=2)
    img[:160] = img[:160] // 2 + 120  # a bright "sky" above the crop: its statistics are not the frame's
    with torch.no_grad():
        full, _ = net.infer(tensor(img))
        crop = np.ascontiguousarray(img[160:, 160:])
        same, _ = net.infer(tensor(crop), torch.from_numpy(frame_statistics(img))[None])
        own, _ = net.infer(tensor(crop))
    m = verify.receptive_margin(net)
    a, b = same[:, :, m:, m:], full[:, :, 10 + m:, 10 + m:]
    assert a.numel() > 0
    torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    # without them the crop is another picture (the tiny random net is not very sensitive to it)
    assert (own[:, :, m:, m:] - b).abs().max() > 20 * max(float((a - b).abs().max()), 1e-6)


def test_export_puts_the_normalisation_in_the_graph(photo_ckpt, tmp_path, scene):
    out = tmp_path / "model.onnx"
    mode = load_checkpoint(photo_ckpt)[1].photometric_norm
    report = export_checkpoint(photo_ckpt, out, (314, 628), log=lambda line: None)
    assert report["fp32"]["sliding_window"]["frames"][0]["attention_cells"] > 0
    ops = collections.Counter(n.op_type for n in onnx.load(str(out)).graph.node if n.name.startswith("input/"))
    assert ops["ReduceMean"] == (2 if mode == "standardise" else 1) and ops["Cast"] >= 2, ops
    sess = ModelSession(out, warmup_runs=1)
    assert sess.layout.input.photometric_norm == mode
    # the robot's session on a dusk copy of a day frame sees (nearly) the day frame
    day = A.demo_scene(1, hw=(314, 628), junction=True)
    a_day, _ = sess.run(day)
    a_dusk, _ = sess.run(dusk(day))
    plain = ModelSession(export_checkpoint(tiny_checkpoint(tmp_path / "plain.pt"), tmp_path / "plain.onnx",
                                           (314, 628), log=lambda line: None)["file"], warmup_runs=1)
    p_day, _ = plain.run(day)
    p_dusk, _ = plain.run(dusk(day))
    assert np.abs(a_day - a_dusk).mean() < 0.25 * np.abs(p_day - p_dusk).mean()


def test_a_graph_without_the_normalisation_fails_the_check(photo_ckpt):
    """The defect an exporter could make: the stage left out of the graph (the runtime would then
    feed un-normalised frames to a net trained on normalised ones).  check_against_torch sees it."""
    import dataclasses

    from export import graph as export_graph

    net = load_checkpoint(photo_ckpt)[0].eval()
    lay = net.layout((314, 628))
    lay = dataclasses.replace(lay, input=dataclasses.replace(lay.input, layout="NHWC-uint8", color="BGR"))
    good = export_graph.build_graph(net)
    mode, net.cfg.photometric_norm = net.cfg.photometric_norm, "none"
    try:
        bad = export_graph.build_graph(net)
    finally:
        net.cfg.photometric_norm = mode
    sizes = [(224, 224), (314, 628)]
    verify.check_against_torch(verify.session(good.SerializeToString()), lay, net, sizes, atol=1e-4)
    with pytest.raises(verify.ExportCheckError, match="differs from torch"):
        verify.check_against_torch(verify.session(bad.SerializeToString()), lay, net, sizes, atol=1e-4)


def test_flat_frames_stay_finite_through_the_float_graph(tmp_path):
    """standardise on the NCHW-float input: var = E[x^2] - E[x]^2 of non-integer values came out
    a hair below 0 for a flat channel, and Sqrt made every output NaN (a lens cap, a black frame).
    Each uniform frame must give finite maps, as torch does."""
    import onnxruntime as ort

    ckpt = tiny_checkpoint(tmp_path / "std.pt", photometric_norm="standardise")
    out = tmp_path / "float.onnx"
    export_checkpoint(ckpt, out, (256, 384), nhwc_uint8=False, log=lambda line: None)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    bad = []
    for value in np.linspace(-2.2, 2.6, 25):   # the normalised range of 0..255
        outs = sess.run(None, {name: np.full((1, 3, 256, 384), value, np.float32)})
        if not all(np.isfinite(o).all() for o in outs):
            bad.append(round(float(value), 3))
    textured = verify.probe_frame((256, 384), seed=1).astype(np.float32) / 255.0
    x = np.ascontiguousarray(textured.transpose(2, 0, 1)[None])
    x[:, 2] = 0.37                               # one flat channel in a textured frame
    if not all(np.isfinite(o).all() for o in sess.run(None, {name: x})):
        bad.append("one flat channel")
    assert bad == []
