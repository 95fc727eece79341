"""`tracenet export --int8`: QDQ u8s8 calibrated on drive frames, the accuracy gate, refusal."""
from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from export.onnx_export import export_checkpoint
from export.graph import STAGE_PREFIX
from export.quantize import FLOAT_CONVS, QuantizationRefused, gate
from export.verify import probe_frame
from runtime.errors import TraceNetError
from runtime.inference import ModelSession
from runtime.layout import parse_layout
from tests.drive_factory import make_drive
from tests.model_factory import write_painted_drive
from tests.test_export import tiny_checkpoint
from train.evaluate import evaluate

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
PAINTED = [{"straight": (314, 250)}, {"left": (100, 200), "straight": (300, 250)}, {"right": (500, 220)}, {}] * 2


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("int8")
    ckpt = tiny_checkpoint(root / "tiny.pt")
    drive = write_painted_drive(root / "drive", PAINTED)
    out = root / "model-int8.onnx"
    report = export_checkpoint(ckpt, out, (314, 628), int8=True, calib=[drive], eval_drives=[drive],
                               calib_frames=6, log=lambda line: None)
    return root, ckpt, drive, out, report


def test_int8_file_is_qdq_with_the_input_stage_in_float(setup):
    *_, out, _ = setup
    model = onnx.load(str(out))
    ops = Counter(n.op_type for n in model.graph.node)
    assert ops["QuantizeLinear"] > 10 and ops["DequantizeLinear"] > ops["QuantizeLinear"]
    # the input stage and the first FLOAT_CONVS convolutions stay float (fp32 kernels are faster
    # there): their weights are float initializers, every later convolution's are dequantised int8
    producer = {o: n for n in model.graph.node for o in n.output}
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    weight_from = [producer[c.input[1]].op_type if c.input[1] in producer else "float" for c in convs]
    assert weight_from[:FLOAT_CONVS] == ["float"] * FLOAT_CONVS
    assert set(weight_from[FLOAT_CONVS:]) == {"DequantizeLinear"}
    assert not any(producer[i].op_type == "DequantizeLinear" for n in model.graph.node
                   if n.name.startswith(STAGE_PREFIX) for i in n.input if i in producer)
    weights = {t.name: t for t in model.graph.initializer}
    conv_w = [weights[n.input[0]] for n in model.graph.node
              if n.op_type == "DequantizeLinear" and n.input[0] in weights and weights[n.input[0]].dims]
    assert {t.data_type for t in conv_w} >= {onnx.TensorProto.INT8}
    zero_points = [t for t in model.graph.initializer if t.name.endswith("_zero_point")]
    assert any(t.data_type == onnx.TensorProto.UINT8 for t in zero_points)  # activations u8


def test_int8_reports_accuracy_and_speed_and_records_them(setup, tmp_path):
    root, _, drive, out, report = setup
    r = report["int8"]
    assert r["eval_frames"] == len(PAINTED) and r["eval_drives"] == ["drive"]
    assert r["fp32_ms"] > 0 and r["int8_ms"] > 0 and r["speedup"] == pytest.approx(r["fp32_ms"] / r["int8_ms"])
    # the gate's fp32 side is what `tracenet evaluate` says about a plain export of the same
    # checkpoint, and the drop is the difference of the two, in points
    fp32 = tmp_path / "fp32.onnx"
    export_checkpoint(setup[1], fp32, (314, 628), log=lambda line: None)
    acc32 = evaluate(fp32, [drive], tmp_path / "eval32", pictures=0, progress=False)["drive"]["complete"]
    assert r["fp32_direction_accuracy"] == pytest.approx(acc32["direction_accuracy"])
    assert r["accuracy_drop_points"] == pytest.approx(100 * (r["fp32_direction_accuracy"] - r["int8_direction_accuracy"]))
    # the gate's number is what `tracenet evaluate` says about the delivered file
    scored = evaluate(out, [drive], tmp_path / "eval", pictures=0, progress=False)
    assert scored["drive"]["complete"]["direction_accuracy"] == pytest.approx(r["int8_direction_accuracy"])
    # the table by distance to where the truth switches covers every scored entry
    switch = scored["drive"]["complete"]["by_truth_switch"]
    assert switch[0]["accuracy_from_here_on"] == pytest.approx(scored["drive"]["complete"]["direction_accuracy"])
    assert "where the truth switches" in (tmp_path / "eval" / "evaluation.md").read_text()
    prov = parse_layout({p.key: p.value for p in onnx.load(str(out)).metadata_props}).provenance
    assert prov["precision"] == "int8" and prov["quantization"]["calibration_frames"] == 6
    assert prov["quantization"]["eval"]["int8_direction_accuracy"] == pytest.approx(r["int8_direction_accuracy"])


def test_int8_doc_string_says_int8_once(setup):
    *_, out, _ = setup
    doc = onnx.load(str(out)).doc_string
    assert doc.startswith("TraceNet ") and doc.count("(int8 QDQ)") == 1, doc


def test_int8_runs_in_the_runtime_close_to_fp32(setup, tmp_path):
    _, ckpt, _, out, _ = setup
    fp32 = tmp_path / "fp32.onnx"
    export_checkpoint(ckpt, fp32, (314, 628), log=lambda line: None)
    q, f = ModelSession(out, warmup_runs=1), ModelSession(fp32, warmup_runs=1)
    img = probe_frame((314, 628), seed=11)
    (qa, qd), (fa, fd) = q.run(img), f.run(img)
    assert qa.shape == fa.shape and qd.shape == fd.shape
    # int8 is not exact, but it is the same function: well correlated, errors small against the range
    assert np.corrcoef(qa.ravel(), fa.ravel())[0, 1] > 0.9
    assert np.abs(qd - fd).max() < 0.2 * np.abs(fd).max()


def test_gate_refuses_a_drop_of_more_than_one_point():
    assert gate({"direction_accuracy": 0.850}, {"direction_accuracy": 0.841}, 1.0, "d") == pytest.approx(0.9)
    with pytest.raises(QuantizationRefused, match="drops 1.10 points"):
        gate({"direction_accuracy": 0.850}, {"direction_accuracy": 0.839}, 1.0, "d")
    with pytest.raises(QuantizationRefused):
        gate({"direction_accuracy": float("nan")}, {"direction_accuracy": 0.9}, 1.0, "d")


def test_gate_refuses_a_distance_head_that_quantisation_broke():
    """Existence alone passed an int8 file whose distance head clipped every distance: the L1 on
    correctly found directions may grow by at most max_distance_increase metres."""
    fp32 = {"direction_accuracy": 0.85, "distance_l1_m": 1.40}
    assert gate(fp32, {"direction_accuracy": 0.85, "distance_l1_m": 1.85}, 1.0, "d", 0.5) == pytest.approx(0.0)
    with pytest.raises(QuantizationRefused, match=r"distance L1 on d grows from 1.40 m to 4.20 m \(limit \+0.5 m\)"):
        gate(fp32, {"direction_accuracy": 0.85, "distance_l1_m": 4.2}, 1.0, "d", 0.5)
    with pytest.raises(QuantizationRefused, match="distance L1"):
        gate(fp32, {"direction_accuracy": 0.85, "distance_l1_m": float("nan")}, 1.0, "d")
    # no correctly found direction in fp32 either: nothing to compare the distances on
    assert gate({"direction_accuracy": 0.5, "distance_l1_m": float("nan")},
                {"direction_accuracy": 0.5, "distance_l1_m": float("nan")}, 1.0, "d") == 0.0


def test_int8_needs_an_evaluation_drive_with_truth(setup, tmp_path):
    _, ckpt, _, _, _ = setup
    bare = make_drive(tmp_path / "bare", camera=None, truth=False)
    with pytest.raises(TraceNetError, match="--eval-drive"):
        export_checkpoint(ckpt, tmp_path / "m.onnx", int8=True, calib=[bare], log=lambda line: None)
    with pytest.raises(TraceNetError, match="--calib"):
        export_checkpoint(ckpt, tmp_path / "m.onnx", int8=True, log=lambda line: None)
    assert not (tmp_path / "m.onnx").exists()


def test_cli_refusal_is_one_line_and_writes_nothing(setup, tmp_path):
    """--max-drop -1 demands int8 gain a point, which it cannot: the real refusal path."""
    _, ckpt, drive, _, _ = setup
    out = tmp_path / "model.onnx"
    out.write_bytes(b"the previous model")
    proc = subprocess.run([sys.executable, "-m", "tracenet.cli", "export", str(ckpt), "--out", str(out), "--int8",
                           "--calib", str(drive), "--calib-frames", "4", "--max-drop", "-1"], cwd=REPO,
                          env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.startswith("error: int8 refused") and proc.stderr.count("\n") == 1, proc.stderr
    assert "direction accuracy" in proc.stdout  # the numbers were reported before the refusal
    assert out.read_bytes() == b"the previous model" and len(list(tmp_path.iterdir())) == 1


def test_float_convs_zero_quantises_every_convolution(setup, tmp_path):
    _, ckpt, drive, _, _ = setup
    from export import quantize

    fp32 = tmp_path / "fp32.onnx"
    export_checkpoint(ckpt, fp32, (314, 628), log=lambda line: None)
    lay = parse_layout({p.key: p.value for p in onnx.load(str(fp32)).metadata_props})
    frames = [probe_frame((314, 628), seed=i) for i in range(2)]
    for k, floats in ((0, 0), (FLOAT_CONVS, FLOAT_CONVS)):
        out = tmp_path / f"int8-{k}.onnx"
        info = quantize.quantize(fp32, out, lay, frames, float_convs=k)
        model = onnx.load(str(out))
        producer = {o: n for n in model.graph.node for o in n.output}
        convs = [n for n in model.graph.node if n.op_type == "Conv"]
        assert sum(c.input[1] not in producer for c in convs) == floats, info


def test_calibration_drives_of_another_aspect_ratio_are_refused(tmp_path):
    """Calibration and the accuracy gate resize whole frames; the robot crops a frame of another
    aspect ratio first, so a 4:3 drive would calibrate on a geometry it never sees: refused before
    any work, naming the drive."""
    ckpt = tiny_checkpoint(tmp_path / "t.pt")
    wide = write_painted_drive(tmp_path / "ok", PAINTED[:2])
    square = write_painted_drive(tmp_path / "sq", PAINTED[:2], width=320, height=240)
    for calib, ev in (([square], [wide]), ([wide], [square])):
        with pytest.raises(TraceNetError, match=r"sq: 320x240 frames, another aspect ratio than the input 628x314"):
            export_checkpoint(ckpt, tmp_path / "m.onnx", (314, 628), int8=True, calib=calib, eval_drives=ev,
                              calib_frames=2, log=lambda line: None)
    assert not (tmp_path / "m.onnx").exists()


def test_cli_refuses_a_negative_distance_limit(tmp_path, capsys):
    from tracenet.cli import main

    ckpt = tiny_checkpoint(tmp_path / "t.pt")
    assert main(["export", str(ckpt), "--out", str(tmp_path / "m.onnx"), "--int8", "--max-distance-increase", "-1"]) == 1
    assert capsys.readouterr().err.startswith("error: --max-distance-increase must be 0 or more metres, got -1")


def test_calibration_and_the_gate_see_frames_as_the_robot_does(tmp_path):
    """A drive 0.6 % wider than the input (inside the 1 % aspect check): its calibration frames
    and the gate's / teacher's predictor input are the robot's default centre crop, not a squeeze."""
    import cv2

    from export.quantize import calibration_frames
    from tests.model_factory import save_model
    from train.evaluate import OnnxPredictor

    drive = write_painted_drive(tmp_path / "wide", [{"left": (100, 200)}, {"right": (520, 200)}], width=632, height=314)
    frames = calibration_frames([drive], 2, (314, 628))
    first = cv2.imread(str(sorted((drive / "images").iterdir())[0]))
    assert first.shape == (314, 632, 3) and len(frames) == 2
    np.testing.assert_array_equal(frames[0], first[:, 2:630])
    model = save_model(tmp_path / "m.onnx")
    att, dist, _, _ = OnnxPredictor(model, 1, resize=True)(first)
    want_att, want_dist = ModelSession(model, threads=1, warmup_runs=0).run(np.ascontiguousarray(first[:, 2:630]))
    np.testing.assert_array_equal(att, want_att[0])
    np.testing.assert_array_equal(dist, want_dist[0])
