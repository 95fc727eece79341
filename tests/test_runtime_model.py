"""The inference session on real (tiny) ONNX models: both input layouts, and every bad model file."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.inference import ModelError, ModelSession, sha256_file
from tests.model_factory import build_model, paint_frame, save_model

REPO = Path(__file__).resolve().parents[1]
H, W = 256, 384  # the distance head's 224-px window needs at least 224 rows


@pytest.mark.parametrize("layout, color", [("NCHW-float", "RGB"), ("NHWC-uint8", "RGB"), ("NHWC-uint8", "BGR"),
                                           ("NCHW-float", "BGR")])
def test_layouts_decode_the_painted_directions(tmp_path, layout, color):
    path = save_model(tmp_path / "m.onnx", height=H, width=W, layout=layout, color=color)
    s = ModelSession(path, warmup_runs=1)
    assert (s.width, s.height) == (W, H) and s.layout.input.layout == layout
    affs = s.infer(paint_frame(H, W, {"left": (40, 120), "straight": (168, 40)}))
    by = {a.direction: a for a in affs}
    assert [a.direction for a in affs] == ["straight", "left", "right"]
    assert by["left"].exists and by["straight"].exists and not by["right"].exists
    # the attention centre is the centre of the 16-px cell that holds the painted point
    assert (by["left"].u, by["left"].v) == (39.5, 119.5)
    assert (by["straight"].u, by["straight"].v) == (167.5, 39.5)
    assert by["straight"].distance_m == pytest.approx(12.0) and by["left"].distance_m == pytest.approx(6.0)


def test_both_layouts_give_the_same_maps(tmp_path):
    a = ModelSession(save_model(tmp_path / "a.onnx", height=H, width=W), warmup_runs=0)
    b = ModelSession(save_model(tmp_path / "b.onnx", height=H, width=W, layout="NHWC-uint8"), warmup_runs=0)
    img = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    (att_a, dist_a), (att_b, dist_b) = a.run(img), b.run(img)
    assert att_a.shape == (1, 3, H // 16, W // 16)
    np.testing.assert_allclose(att_a, att_b, atol=1e-4)
    np.testing.assert_allclose(dist_a, dist_b, atol=1e-4)


@pytest.mark.parametrize("shape, dtype", [((H, W + 16, 3), np.uint8), ((H // 2, W // 2, 3), np.uint8),
                                          ((H, W), np.uint8), ((H, W, 4), np.uint8), ((H, W, 3), np.float32)])
def test_a_frame_of_another_size_or_type_is_refused_naming_the_model_size(tmp_path, shape, dtype):
    # the graph would run on another size, but the layout's pixel positions are for the declared one
    s = ModelSession(save_model(tmp_path / "m.onnx", height=H, width=W), warmup_runs=0)
    with pytest.raises(ModelError, match=rf"m.onnx: frame is .*, the model takes uint8 \({H}, {W}, 3\)"):
        s.infer(np.zeros(shape, dtype))


def test_missing_file(tmp_path):
    with pytest.raises(ModelError, match="model file not found"):
        ModelSession(tmp_path / "none.onnx")


def test_corrupt_file(tmp_path):
    good = save_model(tmp_path / "m.onnx", height=H, width=W)
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 3])  # a truncated copy
    with pytest.raises(ModelError, match="not a loadable ONNX model") as e:
        ModelSession(bad)
    assert "\n" not in str(e.value) and str(bad) in str(e.value)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        ModelSession(junk)


@pytest.mark.parametrize("meta, match", [
    ({"tracenet.head.attention": None}, "tracenet.head.attention"),
    ({"tracenet.format": "99"}, "format"),
    ({"tracenet.input": "{not json"}, "tracenet.input"),
    ({"tracenet.head.distance": json.dumps({"output": "dist", "stride": 16, "offset": 7.5, "window": [224, 224]})},
     "output 'dist'"),
    ({"tracenet.classes": json.dumps(["straight", "left"])}, "channels"),
    ({"tracenet.input": json.dumps({"height": H, "width": W, "layout": "NHWC-uint8", "mean": [0] * 3,
                                    "std": [1] * 3})}, "metadata says NHWC-uint8"),
])
def test_wrong_metadata(tmp_path, meta, match):
    path = save_model(tmp_path / "m.onnx", height=H, width=W, metadata=meta)
    with pytest.raises(ModelError, match=match) as e:
        ModelSession(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_sha256_pin(tmp_path):
    path = save_model(tmp_path / "m.onnx", height=H, width=W)
    ModelSession(path, sha256=sha256_file(path), warmup_runs=0)
    with pytest.raises(ModelError, match="does not match the pinned"):
        ModelSession(path, sha256="0" * 64)


def test_unknown_provider(tmp_path):
    path = save_model(tmp_path / "m.onnx", height=H, width=W)
    with pytest.raises(ModelError, match=r"\[model\] providers: NoSuchExecutionProvider"):
        ModelSession(path, providers=("NoSuchExecutionProvider",))


def test_model_is_a_real_onnx_file_with_tracenet_metadata(tmp_path):
    import onnx

    m = onnx.load(str(save_model(tmp_path / "m.onnx", height=H, width=W)))
    props = {p.key: p.value for p in m.metadata_props}
    assert json.loads(props["tracenet.classes"]) == ["straight", "left", "right"]
    assert build_model(height=H, width=W).graph.input[0].name == "image"


@pytest.mark.parametrize("case", ["missing", "corrupt", "metadata"])
def test_daemon_refuses_bad_model_with_one_line_and_exit_1(tmp_path, case):
    from tests.model_factory import write_painted_drive

    model = tmp_path / "m.onnx"
    if case == "corrupt":
        model.write_bytes(b"not an onnx file")
    elif case == "metadata":
        save_model(model, height=H, width=W, metadata={"tracenet.classes": None})
    drive = write_painted_drive(tmp_path / "drive", [{}] * 3, width=W, height=H)
    cfg = tmp_path / "runtime.toml"
    cfg.write_text(f'[model]\npath = "{model}"\n[camera]\nsource = "{drive}"\n'
                   f'[can]\ninterface = "virtual"\nchannel = "bad-model"\n'
                   f'[debug]\ncandump_log = "{tmp_path / "can.log"}"\n')
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "run", "--config", str(cfg)], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 1
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and str(model) in errors[0], r.stderr
    assert "Traceback" not in r.stderr
    # the controller was told: a fault heartbeat (model_error) and a stop as the last command
    from firmware_bridge.frames import parse

    import can

    frames = [parse(m) for m in can.CanutilsLogReader(str(tmp_path / "can.log"))]
    turn = [f for f in frames if type(f).__name__ == "TurnCommand"]
    beats = [f for f in frames if type(f).__name__ == "Heartbeat"]
    assert turn and turn[-1].direction == "stop"
    assert beats and beats[-1].state == "fault" and "model_error" in beats[-1].faults




@pytest.mark.parametrize("where, value", [("attention", np.inf), ("distance", np.inf), ("distance", -np.inf),
                                          ("attention", np.nan), ("distance", np.nan)])
def test_non_finite_model_outputs_decode_to_non_finite_not_to_a_drivable_direction(where, value):
    """A broken model's inf must reach the daemon's finiteness check (a stop), not be turned into
    probability 1 (sigmoid(inf)) or a 15 m / 0 m distance (np.clip(+-inf))."""
    import math

    from runtime.decode import decode
    from tests.model_factory import tiny_layout

    lay = tiny_layout(H, W)
    att = np.full((3, H // 16, W // 16), -5.0, np.float32)
    att[0, 5, 7] = 5.0  # straight exists, well inside the image
    dist = np.full((3, H // 16 - 13, W // 16 - 13), 7.0, np.float32)
    (att if where == "attention" else dist)[0, ...] = value
    straight = decode(att, dist, lay)[0]
    assert not (math.isfinite(straight.probability) and math.isfinite(straight.distance_m))
    if where == "attention":  # a logit that is not a number says nothing exists, for scoring too
        assert not straight.exists and math.isnan(straight.probability)
    else:
        assert math.isnan(straight.distance_m)


@pytest.mark.parametrize("head, value, why", [
    # stride 8 on a stride-16 graph: every centre on a grid twice too fine, half the frame unreached
    ("tracenet.head.attention", {"output": "attention", "stride": 8, "offset": 3.5}, "stride 8"),
    # a 160-px window on the graph's 224-px distance head: every distance column read off by 4 cells
    ("tracenet.head.distance", {"output": "distance", "stride": 16, "offset": 7.5, "window": [160, 160]},
     "window 160x160"),
])
def test_maps_that_do_not_fit_the_metadata_are_refused_at_start(tmp_path, head, value, why):
    path = save_model(tmp_path / "m.onnx", height=H, width=W, metadata={head: json.dumps(value)})
    with pytest.raises(ModelError, match=rf"maps of the wrong shape: .*{why}"):
        ModelSession(path)
