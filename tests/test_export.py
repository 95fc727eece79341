"""`tracenet export`: the graph, its metadata contract, the self-checks, atomic writing, bad input.

A tiny real TraceNet (mobilenetv2 x0.25, BatchNorm statistics randomised so eval mode is a real
affine map) goes through the real exporter and ONNX Runtime; the runtime's own ModelSession
loads the result.  A graph with its top pad frozen at the tracing size (what a plain trace of
TraceNet.infer gives) is the defect the checks must catch.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from export import graph as export_graph
from export import verify
from export.onnx_export import export_checkpoint, parse_size
from runtime.errors import TraceNetError
from runtime.inference import ModelSession
from runtime.layout import parse_layout
from train.checkpoint import load_checkpoint, save_checkpoint
from train.dataset import to_tensor
from train.model import TraceNetConfig, build_model

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
TINY = dict(backbone="mobilenetv2", width_mult=0.25, att_hidden=16, dist_hidden=8)
SIZES = [(224, 224), (314, 628), (250, 410)]


def tiny_checkpoint(path, seed=0, **overrides):
    torch.manual_seed(seed)
    cfg = TraceNetConfig(**{**TINY, **overrides})
    net = build_model(cfg, load_pretrained=False)
    g = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)
    for m in [*net.attention.modules(), *net.distance.modules()]:  # O(1) outputs, not the 0.01 init's
        if isinstance(m, torch.nn.Conv2d):
            fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1]
            m.weight.data.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / fan_in) ** 0.5)
    extra = {"train_config": {"labels": "runs/labels/labels-index.json", "hold_out": ["drive-07"], "epochs": 3,
                              "seed": 0}, "val": {"val_top1": 0.5}}
    save_checkpoint(path, net, cfg, epoch=2, extra=extra)
    return Path(path)


def freeze_pad(model: onnx.ModelProto, rows: int = 6) -> onnx.ModelProto:
    """The defect: the top pad of the tracing height (6 rows at H = 314) for every height."""
    model = onnx.ModelProto.FromString(model.SerializeToString())
    top = next(n for n in model.graph.node if n.name == export_graph.STAGE_PREFIX + "top_shape")
    model.graph.initializer.append(numpy_helper.from_array(np.array([rows], np.int64), "frozen"))
    top.input[1] = "frozen"  # (batch, channels) + rows + (width)
    return model


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


@pytest.fixture(scope="module")
def net(ckpt):
    return load_checkpoint(ckpt)[0]


@pytest.fixture(scope="module")
def exported(ckpt, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "model.onnx"
    report = export_checkpoint(ckpt, out, (314, 628), log=lambda line: None)
    return out, report


def test_the_file_is_a_clean_checked_graph_with_dynamic_size(exported):
    path, _ = exported
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    (inp,) = model.graph.input
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert inp.type.tensor_type.elem_type == onnx.TensorProto.UINT8 and dims == ["batch", "height", "width", 3]
    assert [o.name for o in model.graph.output] == ["attention", "distance"]  # no top-1 head
    ops = {n.op_type for n in model.graph.node}
    assert not ops & {"Identity", "Constant", "BatchNormalization", "GlobalAveragePool", "Gemm"}
    assert model.opset_import[0].version == export_graph.DEFAULT_OPSET >= 17


def test_metadata_is_the_models_layout_plus_provenance(exported, ckpt, net):
    path, _ = exported
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    lay = parse_layout(meta)
    want = net.layout((314, 628))
    assert lay.classes == ("straight", "left", "right")
    assert (lay.attention, lay.distance) == (want.attention, want.distance)
    assert lay.attention.row_offset == lay.attention.offset - 6  # 6 rows of top pad at H = 314
    assert dataclasses.replace(lay.input, layout="NCHW-float", color="RGB") == want.input
    assert (lay.input.layout, lay.input.color, lay.input.height, lay.input.width) == ("NHWC-uint8", "BGR", 314, 628)
    assert (lay.threshold, lay.max_distance_m) == (want.threshold, want.max_distance_m)
    prov = lay.provenance
    assert prov["checkpoint_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert prov["data"] == {"labels": "runs/labels/labels-index.json", "hold_out": ["drive-07"]}
    assert prov["epoch"] == 2 and prov["val"] == {"val_top1": 0.5} and prov["precision"] == "fp32"
    assert prov["backbone"] == "mobilenetv2" and prov["width_mult"] == 0.25
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    if head:
        assert prov["git"].startswith(head)
    assert prov["exported_at"].endswith("+00:00") and prov["tracenet_version"]
    assert '"pad_top_rows": 6' in meta["tracenet.grid"]


def test_provenance_is_strict_json_when_the_checkpoint_recorded_nan(ckpt, tmp_path):
    # the trainer records val NaN when it has no validation frames (train/trainer.py)
    from export import metadata

    payload = torch.load(ckpt, map_location="cpu", weights_only=False)
    payload["extra"]["val"] = {"val_top1": float("nan"), "val_ml_recall": float("nan")}
    lay = dataclasses.replace(load_checkpoint(ckpt)[0].layout((314, 628)),
                              provenance=metadata.provenance(ckpt, payload, 18))
    text = lay.to_metadata()["tracenet.provenance"]

    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    prov = json.loads(text, parse_constant=refuse)
    assert prov["val"] == {"val_top1": None, "val_ml_recall": None}


def test_the_runtime_session_matches_torch_at_every_size(exported, net):
    """The file through runtime.inference.ModelSession (uint8 BGR in) against TraceNet.infer, at
    sizes whose top pad is 0, 6 and 6 rows: the in-graph pad follows the height."""
    path, report = exported
    sess = ModelSession(path, threads=1, warmup_runs=1)
    assert (sess.height, sess.width) == (314, 628) and sess.nhwc and not sess.rgb
    assert sess.attention_shape == (1, 3, 20, 40) and sess.distance_shape == (1, 3, 7, 27)
    for h, w in SIZES:
        img = verify.probe_frame((h, w), seed=h + w)
        att, dist = sess.run(img)
        with torch.no_grad():
            ta, td = net.infer(to_tensor([img], net.cfg.mean, net.cfg.std))
        assert att.shape == ta.shape and dist.shape == td.shape
        assert np.abs(att - ta.numpy()).max() <= 1e-4 and np.abs(dist - td.numpy()).max() <= 1e-4
        assert np.abs(ta.numpy()).max() > 0.1  # the comparison is not between two near-zero maps
    assert set(report["fp32"]["torch_max_diff"]) == {"224x224", "314x628", "250x410"}
    assert len(sess.infer(verify.probe_frame((314, 628)))) == 3


def export_with_term(tmp_path, name, term, std, **overrides):
    """A tiny net whose optional, zero-initialised term (the parameter `term(net)` returns) is
    given random weights, exported at 314x628 -> (net, its session, the export report)."""
    ckpt = tiny_checkpoint(tmp_path / f"{name}.pt", **overrides)
    net = load_checkpoint(ckpt)[0]
    torch.nn.init.normal_(term(net), 0.0, std)
    save_checkpoint(ckpt, net, net.cfg, epoch=2, extra={"train_config": {}, "val": {}})
    report = export_checkpoint(ckpt, tmp_path / f"{name}.onnx", (314, 628), log=lambda line: None)
    return net, ModelSession(tmp_path / f"{name}.onnx", threads=1, warmup_runs=1), report


def torch_attention(net, img):
    with torch.no_grad():
        return net.infer(to_tensor([img], net.cfg.mean, net.cfg.std))[0].numpy()


def test_global_context_exports_and_matches_torch_at_every_size(tmp_path):
    """The per-image context term is a ReduceMean and a 1x1 conv in the graph, computed on
    whatever size the robot feeds: ONNX Runtime matches torch at each."""
    net, sess, _ = export_with_term(tmp_path, "ctx", lambda n: n.context.net.weight, 0.5, global_context=True)
    assert sess.layout.provenance["global_context"] is True
    for h, w in SIZES:
        img = verify.probe_frame((h, w), seed=h + w)
        assert np.abs(sess.run(img)[0] - torch_attention(net, img)).max() <= 1e-4


def test_the_centre_head_exports_as_the_decoder_reads_it(tmp_path):
    """--centre-head: the file still has the two outputs; its attention maps take their max from
    the existence maps and their argmax from the centre maps, match torch at every size, and pass
    the sliding-window check up to the per-class shift."""
    net, sess, report = export_with_term(tmp_path, "centre", lambda n: n.centre.net[-1].weight, 0.5,
                                         centre_head=True)
    assert report["fp32"]["sliding_window"]["frames"] and sess.layout.provenance["centre_head"] is True
    for h, w in SIZES:
        img = verify.probe_frame((h, w), seed=h + w)
        att = sess.run(img)[0]
        assert np.abs(att - torch_attention(net, img)).max() <= 1e-4
        with torch.no_grad():
            out = net(to_tensor([img], net.cfg.mean, net.cfg.std))
        assert np.allclose(att.max(axis=(2, 3)), out["attention"].amax(dim=(2, 3)).numpy(), atol=1e-4)
        # the centre map's argmax cell: that cell, or one tied with it to float noise (a random
        # net's maps are nearly flat: on an avx512 CPU two cells 6e-8 apart swapped order)
        centre = out["centre"][0].flatten(1).numpy()                                  # (K, h*w)
        picked = np.take_along_axis(centre, att[0].reshape(3, -1).argmax(1)[:, None], 1)[:, 0]
        assert np.allclose(picked, centre.max(1), rtol=0, atol=1e-6)


def test_row_position_exports_and_matches_torch_at_every_size(tmp_path):
    """--row-position: each cell's height above the bottom is computed in the graph from the
    size the robot feeds (a Range over the rows, not the tracing size's constants): ONNX Runtime
    matches torch at each size, and the export's sliding-window check passes."""
    net, sess, report = export_with_term(tmp_path, "rows", lambda n: n.attention.row_weight, 0.2,
                                         row_position=True)
    assert report["fp32"]["sliding_window"]["frames"]
    assert sess.layout.provenance["row_position"] is True
    for h, w in SIZES:
        img = verify.probe_frame((h, w), seed=h + w)
        att = sess.run(img)[0]
        assert np.abs(att - torch_attention(net, img)).max() <= 1e-4
        with torch.no_grad():
            kept = net.attention.row_weight.clone()
            net.attention.row_weight.zero_()
            without = torch_attention(net, img)
            net.attention.row_weight.copy_(kept)
        assert np.abs(att - without).max() > 1e-2   # the row term is in the file


def test_mirror_average_moves_each_max_to_the_mean_of_the_image_and_its_mirror(ckpt, exported, tmp_path):
    """--mirror-average: per class, the file's max logit is the mean of the plain file's max
    logit on the frame and on its mirror (left and right swapped); argmax cells and distances
    are the plain file's; it matches torch and says so in its provenance."""
    out = tmp_path / "mirror.onnx"
    report = export_checkpoint(ckpt, out, (314, 628), mirror_average=True, log=lambda line: None)
    assert max(report["fp32"]["torch_max_diff"].values()) <= 1e-4  # the checks ran on the mirrored graph
    plain, mirrored = ModelSession(exported[0], warmup_runs=1), ModelSession(out, warmup_runs=1)
    assert mirrored.layout.provenance["mirror_average"] is True
    assert plain.layout.provenance["mirror_average"] is False
    swap = [plain.layout.classes.index({"left": "right", "right": "left"}.get(c, c)) for c in plain.layout.classes]
    assert swap != list(range(len(swap)))
    for h, w in SIZES:
        img = verify.probe_frame((h, w), seed=h * w)
        att, dist = plain.run(img)
        att_m, _ = plain.run(np.ascontiguousarray(img[:, ::-1]))
        fused, fused_dist = mirrored.run(img)
        own_max, mirror_max = att[0].max(axis=(1, 2)), att_m[0][swap].max(axis=(1, 2))
        assert np.abs(own_max - mirror_max).max() > 0.01   # the mirror says something else (>> the 1e-4 below)
        np.testing.assert_allclose(fused[0].max(axis=(1, 2)), (own_max + mirror_max) / 2, atol=1e-4)
        flat = fused[0].reshape(len(swap), -1)
        assert (flat.argmax(axis=1) == att[0].reshape(len(swap), -1).argmax(axis=1)).all()
        np.testing.assert_allclose(fused_dist, dist, atol=1e-4)
    # `tracenet evaluate CKPT --mirror-average` scores what this file outputs; a plain checkpoint
    # what the plain file does; an ONNX file with the flag is refused (its graph decides)
    from train.evaluate import load_predictor

    img = verify.probe_frame((314, 628), seed=3)
    for flag, sess in [(True, mirrored), (False, plain)]:
        att_t, dist_t, _, _ = load_predictor(ckpt, 1, mirror_average=flag)(img)
        att_o, dist_o = sess.run(img)
        np.testing.assert_allclose(att_t, att_o[0], atol=1e-4)
        np.testing.assert_allclose(dist_t, dist_o[0], atol=1e-4)
    with pytest.raises(ValueError, match="scored as it was exported"):
        load_predictor(out, 1, mirror_average=True)


def test_a_larger_view_exports_and_is_checked_at_its_own_sizes(tmp_path):
    """--view-size 288: the distance head spans 288 pixels; the export checks one view, the
    declared frame and an odd size no smaller than the view, and the file says so."""
    ckpt = tiny_checkpoint(tmp_path / "v288.pt", view_size=288)
    report = export_checkpoint(ckpt, tmp_path / "v288.onnx", (314, 628), log=lambda line: None)
    assert set(report["fp32"]["torch_max_diff"]) == {"288x288", "314x628", "314x474"}
    sess = ModelSession(tmp_path / "v288.onnx", threads=1, warmup_runs=1)
    assert sess.layout.distance.window == (288, 288) and sess.layout.provenance["view_size"] == 288
    att, dist = sess.run(verify.probe_frame((314, 628)))
    assert dist.shape[2:] == (20 - 18 + 1, 40 - 18 + 1)   # one distance cell per 288-pixel view


def test_sliding_window_report_covers_both_heads(exported):
    sliding = exported[1]["fp32"]["sliding_window"]
    assert sliding["margin_cells"] == 10  # MobileNetV2's 267-pixel receptive field
    assert sum(f["attention_cells"] for f in sliding["frames"]) > 0
    assert sum(f["distance_cells"] for f in sliding["frames"]) > 0
    assert sliding["frames"][0]["size"] == "314x628"


def test_nchw_float_variant_gives_the_same_maps(ckpt, exported, tmp_path):
    out = tmp_path / "float.onnx"
    export_checkpoint(ckpt, out, (314, 628), nhwc_uint8=False, opset=17, log=lambda line: None)
    float_sess, uint8_sess = ModelSession(out, warmup_runs=1), ModelSession(exported[0], warmup_runs=1)
    assert not float_sess.nhwc and float_sess.rgb
    assert float_sess.session.get_inputs()[0].shape == ["batch", 3, "height", "width"]
    img = verify.probe_frame((314, 628), seed=5)
    for a, b in zip(float_sess.run(img), uint8_sess.run(img)):
        assert np.abs(a - b).max() <= 1e-5


def test_the_checks_catch_a_pad_frozen_at_the_tracing_height(net):
    lay = dataclasses.replace(net.layout((314, 628)))
    lay = dataclasses.replace(lay, input=dataclasses.replace(lay.input, layout="NHWC-uint8", color="BGR"))
    good = export_graph.build_graph(net)
    bad = verify.session(freeze_pad(good).SerializeToString())
    verify.check_against_torch(verify.session(good.SerializeToString()), lay, net, SIZES)
    with pytest.raises(verify.ExportCheckError, match="224x224"):
        verify.check_against_torch(bad, lay, net, SIZES)
    verify.check_against_torch(bad, lay, net, [(314, 628)])  # right at the height it was frozen at ...
    with pytest.raises(verify.ExportCheckError, match="sliding window"):  # ... but not on a grid-aligned crop
        verify.check_sliding_window(bad, lay, net, (314, 628), margin=10)


def test_a_failed_check_writes_nothing(ckpt, tmp_path, monkeypatch):
    out = tmp_path / "model.onnx"
    out.write_bytes(b"the previous model")
    real = export_graph.build_graph
    monkeypatch.setattr(export_graph, "build_graph", lambda *a, **k: freeze_pad(real(*a, **k)))
    with pytest.raises(verify.ExportCheckError, match="224x224"):
        export_checkpoint(ckpt, out, (314, 628), log=lambda line: None)
    assert out.read_bytes() == b"the previous model"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.onnx"]  # no temporary left


def test_input_size_and_opset_are_checked(ckpt, tmp_path):
    assert parse_size("314x628") == (314, 628)
    with pytest.raises(TraceNetError, match="HEIGHTxWIDTH"):
        parse_size("628")
    with pytest.raises(TraceNetError, match="at least the view size 224"):
        export_checkpoint(ckpt, tmp_path / "m.onnx", (200, 628), log=lambda line: None)
    with pytest.raises(TraceNetError, match="--opset 12"):
        export_checkpoint(ckpt, tmp_path / "m.onnx", (314, 628), opset=12, log=lambda line: None)
    assert list(tmp_path.iterdir()) == []


# --- the command line: one-line errors, exit status 1, nothing written --------------------------
def cli(*args):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "tracenet.cli", "export", *map(str, args)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


def assert_one_line_error(proc, *words):
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1, proc.stderr
    for w in words:
        assert w in proc.stderr, proc.stderr


@pytest.fixture(scope="module")
def bad_checkpoints(ckpt, tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    truncated = root / "truncated.pt"
    data = ckpt.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    other = root / "other.pt"  # the weights of a x0.25 net under a x0.5 net's config
    payload = torch.load(ckpt, weights_only=True)
    payload["model_args"]["width_mult"] = 0.5
    torch.save(payload, other)
    return truncated, other


def test_cli_truncated_checkpoint_leaves_the_destination_untouched(bad_checkpoints, tmp_path):
    out = tmp_path / "model.onnx"
    out.write_bytes(b"the previous model")
    proc = cli(bad_checkpoints[0], "--out", out)
    assert_one_line_error(proc, "truncated.pt", "truncated")
    assert out.read_bytes() == b"the previous model" and len(list(tmp_path.iterdir())) == 1


def test_cli_other_architecture_and_unwritable_destination(bad_checkpoints, ckpt, tmp_path):
    proc = cli(bad_checkpoints[1], "--out", tmp_path / "model.onnx")
    assert_one_line_error(proc, "other.pt", "another architecture")
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the destination's folder should be")
    proc = cli(ckpt, "--out", blocker / "model.onnx")
    assert_one_line_error(proc, "not-a-folder/model.onnx", "cannot write")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-a-folder"]


@pytest.mark.skipif(importlib.util.find_spec("train.model.backbones.efficientnet_lite") is None,
                    reason="efficientnet_lite0 backbone not in this checkout")
def test_static_pads_fold_into_the_convs_and_stay_exact(tmp_path):
    """EfficientNet-Lite's TF-style Pad before each stride-2 conv becomes the conv's own pads
    (else int8 runs each Pad in float between a DequantizeLinear and a QuantizeLinear)."""
    ckpt = tiny_checkpoint(tmp_path / "lite.pt", backbone="efficientnet_lite0", width_mult=1.0)
    net = load_checkpoint(ckpt)[0]
    model = export_graph.build_graph(net)
    pads = [n.name for n in model.graph.node if n.op_type == "Pad"]
    assert pads == []  # the input stage's top rows are a Concat (they hold the adapter's shift, not 0)
    asym = [list(a.ints) for n in model.graph.node if n.op_type == "Conv" for a in n.attribute if a.name == "pads"]
    assert [0, 0, 2, 2] in asym and [1, 1, 3, 3] in asym  # (k//2 - 1, k//2 + 1) for k = 3 and 5
    lay = net.layout((314, 628))
    lay = dataclasses.replace(lay, input=dataclasses.replace(lay.input, layout="NHWC-uint8", color="BGR"))
    diffs = verify.check_against_torch(verify.session(model.SerializeToString()), lay, net, SIZES)
    assert max(diffs.values()) <= 1e-4


def test_metadata_the_runtime_would_refuse_fails_the_export(tmp_path):
    """The fp32 export never read its metadata back the way the robot does: a checkpoint with a
    threshold of 1 exported "ok" and the robot refused the file at start. Now the export fails,
    naming the checkpoint, and leaves no file."""
    ckpt = tiny_checkpoint(tmp_path / "t1.pt", threshold=1.0)
    out = tmp_path / "m.onnx"
    with pytest.raises(TraceNetError, match=r"t1\.pt: the exported metadata would be refused by the runtime: .*threshold"):
        export_checkpoint(ckpt, out, (314, 628), log=lambda line: None)
    assert not out.exists() and not list(tmp_path.glob(".m.onnx.*"))


def test_the_rename_of_the_model_is_made_durable(tmp_path, monkeypatch):
    """os.replace alone can be lost with a power cut: the folder is fsynced after it."""
    from export import onnx_export

    synced = []
    monkeypatch.setattr(onnx_export, "fsync_folder", lambda folder: synced.append(Path(folder)))
    out = tmp_path / "models" / "m.onnx"
    export_checkpoint(tiny_checkpoint(tmp_path / "t.pt"), out, (314, 628), log=lambda line: None)
    assert out.is_file() and synced == [out.parent]
