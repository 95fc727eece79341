"""int8: static QDQ quantisation with calibration frames from drive logs, and its accuracy gate.

ONNX Runtime's quantize_static, QDQ format, u8s8 (activations QUInt8 asymmetric, weights QInt8
symmetric per output channel): the combination ONNX Runtime's x86 kernels (VNNI) run fastest;
s8s8 was measured slower (issue 5).  The input stage of the graph (uint8 frame -> normalised
float, top pad; export/graph.py) stays in float: it is cheap, and quantising it would round the
normalised pixels twice.  The first FLOAT_CONVS convolutions stay in float too: on
EfficientNet-Lite that is the stem and the first MBConv block (3 -> 32 -> 32 dw -> 16 channels at
stride 2), where ONNX Runtime's int8 kernels are at their weakest (a 3-channel input, a
depthwise conv over the largest map) and its fp32 NCHWc kernels fuse conv + ReLU6: the robot's
int8 file runs 27 % faster that way (bench/bench_int8_head.py, docs/benchmarks.md).  The first
QuantizeLinear sits after them.

Calibration frames are read from the drives (runtime.drivelog.read_drive), spread evenly over
all their frames and brought to the declared input size by the robot's own default rule
(runtime.preprocess.robot_input: centre-crop to the input's aspect, then resize; the int8
gate's OnnxPredictor uses it too), then fed in the file's own input format.

The gate: direction-level accuracy (train.metrics.CompleteAffordanceScore, the shared decoder
runtime.decode.decode, truth.jsonl) of the fp32 and the int8 file on the evaluation drives,
both through the runtime's ModelSession; a drop of more than `max_drop` points refuses the file.
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager

import numpy as np

from runtime.errors import TraceNetError
from runtime.preprocess import robot_input

from .graph import STAGE_PREFIX

from .verify import feed, session


FLOAT_CONVS = 3  # stem + first block on Lite0 / MobileNetV2; measured, see the module note


class QuantizationRefused(TraceNetError):
    pass


def calibration_frames(drive_paths, n: int, hw) -> list:
    """n BGR frames at hw = (H, W), evenly spread over all frames of the drives."""
    from runtime.drivelog import read_drive

    drives = [read_drive(p) for p in drive_paths]
    index = [(d, i) for d in drives for i in range(len(d))]
    if not index:
        raise TraceNetError(f"--calib {' '.join(map(str, drive_paths))}: no frames to calibrate with")
    picks = np.unique(np.linspace(0, len(index) - 1, min(n, len(index))).round().astype(int))
    return [robot_input(index[k][0].image(index[k][1]), hw[1], hw[0]) for k in picks]


def _reader(input_name, layout, frames):
    from onnxruntime.quantization import CalibrationDataReader

    class FrameReader(CalibrationDataReader):
        def __init__(self):
            self._it = iter(frames)

        def get_next(self):
            img = next(self._it, None)
            return None if img is None else {input_name: feed(layout, img)}

    return FrameReader()


@contextmanager
def _quiet_root_logger():
    """quantize_static logs advice through the root logger; keep the export's output readable."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def quantize(fp32_path, int8_path, layout, frames, float_convs: int = FLOAT_CONVS) -> dict:
    """Write the u8s8 QDQ model of fp32_path to int8_path; returns what was done (provenance)."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    model = onnx.load(str(fp32_path))
    nodes = list(model.graph.node)  # topologically sorted (ONNX requires it)
    convs = [i for i, n in enumerate(nodes) if n.op_type == "Conv"]
    # the input stage and everything up to the FLOAT_CONVS-th convolution, activations included
    # (a quantised Clip between two float convs would add a Quantize / Dequantize pair)
    if float_convs:
        last = convs[min(float_convs, len(convs)) - 1]
        head = [n.name for n in nodes[:last + 1]]
    else:
        head = [n.name for n in nodes if n.name.startswith(STAGE_PREFIX)]
    with _quiet_root_logger():
        quantize_static(str(fp32_path), str(int8_path), _reader(model.graph.input[0].name, layout, frames),
                        quant_format=QuantFormat.QDQ, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, per_channel=True, nodes_to_exclude=head,
                        calibrate_method=CalibrationMethod.MinMax)
    return {"scheme": "QDQ u8s8 (activations QUInt8, weights QInt8 per channel)", "calibration": "MinMax",
            "calibration_frames": len(frames), "float_nodes": f"input stage and the first {float_convs} convolutions ({len(head)} nodes)"}


def direction_accuracy(path, drive_paths, threads: int = 1) -> dict:
    """Complete-affordance scores of an ONNX file over the drives (all frames)."""
    from runtime.decode import decode
    from runtime.drivelog import read_drive
    from train.evaluate import OnnxPredictor
    from train.metrics import CompleteAffordanceScore

    predictor = OnnxPredictor(str(path), threads, resize=True)  # existence only, both files on the same frames
    score = CompleteAffordanceScore(predictor.classes, predictor.stride)
    for p in drive_paths:
        drive = read_drive(p)
        if drive.truth is None:
            raise TraceNetError(f"{p}: no truth.jsonl to measure the int8 accuracy on")
        for i in range(len(drive)):
            att, dist, _, layout = predictor(drive.image(i))
            score.add(drive.truth[i], decode(att, dist, layout))
    return score.table()


def ms_per_frame(paths, layout, hw, threads: int = 1, repeats: int = 15) -> list:
    """Median ONNX Runtime milliseconds per frame at hw for each file, the files alternating
    frame by frame so that load from other processes falls on all of them alike."""
    sessions = [session(p, threads) for p in paths]
    frame = feed(layout, np.zeros((*hw, 3), np.uint8))
    names = [layout.attention.output, layout.distance.output]
    times = [[] for _ in sessions]
    for k in range(repeats + 1):
        for sess, ts in zip(sessions, times):
            t0 = time.perf_counter()
            sess.run(names, {sess.get_inputs()[0].name: frame})
            if k:  # the first run of each is the warm-up
                ts.append(time.perf_counter() - t0)
    return [1e3 * float(np.median(ts)) for ts in times]


def gate(fp32: dict, int8: dict, max_drop: float, where: str, max_distance_increase: float = 0.5) -> float:
    """Points of direction-level accuracy lost; QuantizationRefused past max_drop, or when the
    distance L1 (on correctly found directions) grows by more than max_distance_increase metres:
    the distance head is quantised too, and existence alone would pass one that clips."""
    a, b = 100 * fp32["direction_accuracy"], 100 * int8["direction_accuracy"]
    drop = a - b
    hint = "export fp32 instead or calibrate on frames more like the evaluation drive"
    if not np.isfinite(drop) or drop > max_drop:
        raise QuantizationRefused(f"int8 refused: direction-level accuracy on {where} drops {drop:.2f} points "
                                  f"(fp32 {a:.1f} % -> int8 {b:.1f} %, limit {max_drop:g}); {hint}")
    d32, d8 = fp32.get("distance_l1_m", float("nan")), int8.get("distance_l1_m", float("nan"))
    if np.isfinite(d32) and not (np.isfinite(d8) and d8 - d32 <= max_distance_increase):
        raise QuantizationRefused(f"int8 refused: distance L1 on {where} grows from {d32:.2f} m to {d8:.2f} m "
                                  f"(limit +{max_distance_increase:g} m); {hint}")
    return drop
