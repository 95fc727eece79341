"""Tiny real ONNX models that follow the runtime/layout.py contract, for runtime tests and benches.

The graph is a "colour detector" with the exporter's output geometry, so a test can decide what
the model sees by painting the frame:

    attention (1, 3, H/16, W/16) = gain * avgpool16(normalised image) + bias   (1x1 conv, diagonal)
    distance  (1, 3, H/16-13, W/16-13) = constant per class       (mean over 224-px windows -> 1x1 conv)

Channel c of the normalised RGB image drives class c (straight <- R, left <- G, right <- B), so a
bright red patch makes "straight" exist with its attention centre on the patch.  `paint_frame`
builds such BGR frames.  The NHWC-uint8 variant folds the preprocessing (cast, colour order,
normalisation, transpose) into the graph, as the exporter may.  `heavy=True` appends a stack of
3x3 convolutions to the attention path, to give a benchmark a realistic compute load.

onnx is a workstation dependency: only tests and benches import this module.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from runtime.layout import AttentionHead, DistanceHead, InputSpec, ModelLayout

CLASSES = ("straight", "left", "right")
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
STRIDE = 16
WINDOW = (224, 224)


def tiny_layout(height=314, width=628, layout="NCHW-float", color="RGB", threshold=0.9) -> ModelLayout:
    return ModelLayout(
        CLASSES, InputSpec(height, width, color, layout, MEAN, STD),
        AttentionHead("attention", STRIDE, STRIDE / 2 - 0.5),
        DistanceHead("distance", STRIDE, STRIDE / 2 - 0.5, WINDOW),
        threshold, 15.0, {"backbone": "tests.model_factory", "checkpoint_sha256": "0" * 64})


def _const(name, array):
    return numpy_helper.from_array(np.asarray(array, dtype=np.float32), name)


def build_model(height=314, width=628, layout="NCHW-float", color="RGB", gain=4.0, bias=0.0,
                distances=(12.0, 6.0, 8.0), heavy=False, fail_on_white=False, metadata=None) -> onnx.ModelProto:
    """A TraceNet-shaped ONNX model.  metadata overrides/extends the layout's metadata_props
    (pass a key with value None to delete it).  fail_on_white: ONNX Runtime raises on any frame
    with a white pixel (a Reshape whose shape depends on the image), for inference-fault tests."""
    lay = tiny_layout(height, width, layout, color)
    nodes, inits = [], []
    if layout == "NHWC-uint8":
        inp = helper.make_tensor_value_info("image", TensorProto.UINT8, [1, "height", "width", 3])
        # the folded preprocessing: uint8 HWC in the model's colour order -> normalised NCHW RGB
        mean = np.array(MEAN, np.float32) * 255.0
        std = np.array(STD, np.float32) * 255.0
        if color == "BGR":
            mean, std = mean[::-1], std[::-1]
        inits += [_const("pre_mean", mean.reshape(1, 3, 1, 1)), _const("pre_std", std.reshape(1, 3, 1, 1))]
        nodes += [helper.make_node("Cast", ["image"], ["image_f"], to=TensorProto.FLOAT),
                  helper.make_node("Transpose", ["image_f"], ["image_chw"], perm=[0, 3, 1, 2]),
                  helper.make_node("Sub", ["image_chw", "pre_mean"], ["centred"]),
                  helper.make_node("Div", ["centred", "pre_std"], ["normalised_raw"])]
        if color == "BGR":  # reverse the channels so channel 0 is red, as in the float variant
            inits.append(numpy_helper.from_array(np.array([2, 1, 0], np.int64), "bgr_to_rgb"))
            nodes.append(helper.make_node("Gather", ["normalised_raw", "bgr_to_rgb"], ["normalised"], axis=1))
        else:
            nodes.append(helper.make_node("Identity", ["normalised_raw"], ["normalised"]))
    else:
        inp = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "height", "width"])
        if color == "BGR":
            inits.append(numpy_helper.from_array(np.array([2, 1, 0], np.int64), "bgr_to_rgb"))
            nodes.append(helper.make_node("Gather", ["image", "bgr_to_rgb"], ["normalised"], axis=1))
        else:
            nodes.append(helper.make_node("Identity", ["image"], ["normalised"]))

    nodes.append(helper.make_node("AveragePool", ["normalised"], ["pooled"], kernel_shape=[STRIDE, STRIDE],
                                  strides=[STRIDE, STRIDE]))
    src = "pooled"
    if heavy:  # ~0.5 GMAC at 628x314: a full-resolution stem and a few stride-2 blocks
        src = _heavy_branch(nodes, inits, "normalised", "pooled")
    inits += [_const("att_w", np.eye(3).reshape(3, 3, 1, 1) * gain), _const("att_b", np.full(3, bias))]
    if fail_on_white:
        nodes.append(helper.make_node("Conv", [src, "att_w", "att_b"], ["attention_raw"]))
        _add_white_trap(nodes, inits, "normalised", "attention_raw", "attention")
    else:
        nodes.append(helper.make_node("Conv", [src, "att_w", "att_b"], ["attention"]))
    # the mean over each 224-px window on the 16-px grid = the mean of 14x14 pooled cells (cheap)
    nodes.append(helper.make_node("AveragePool", ["pooled"], ["wide"],
                                  kernel_shape=[WINDOW[0] // STRIDE, WINDOW[1] // STRIDE], strides=[1, 1]))
    inits += [_const("dist_w", np.zeros((3, 3, 1, 1))), _const("dist_b", np.asarray(distances))]
    nodes.append(helper.make_node("Conv", ["wide", "dist_w", "dist_b"], ["distance"]))

    outs = [helper.make_tensor_value_info("attention", TensorProto.FLOAT, [1, 3, "ah", "aw"]),
            helper.make_tensor_value_info("distance", TensorProto.FLOAT, [1, 3, "dh", "dw"])]
    graph = helper.make_graph(nodes, "tracenet_tiny", [inp], outs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="tests.model_factory")
    model.ir_version = 8
    meta = lay.to_metadata()
    for k, v in (metadata or {}).items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    return model


def _heavy_branch(nodes, inits, image, pooled) -> str:
    """Convs over the full image down to stride 16, added to the pooled colours (zero weights at the
    end keep the colour detector's output exact, but ONNX Runtime still does all the work)."""
    rng = np.random.default_rng(0)
    chans, x = [3, 16, 32, 64, 128], image
    for i in range(4):
        cin, cout = chans[i], chans[i + 1]
        w = rng.normal(0, (2.0 / (9 * cin)) ** 0.5, (cout, cin, 3, 3))
        inits += [_const(f"h{i}_w", w), _const(f"h{i}_b", np.zeros(cout))]
        nodes.append(helper.make_node("Conv", [x, f"h{i}_w", f"h{i}_b"], [f"h{i}_c"], pads=[1, 1, 1, 1],
                                      strides=[2, 2]))
        nodes.append(helper.make_node("Relu", [f"h{i}_c"], [f"h{i}"]))
        if i == 0:  # no second conv at full resolution: it would dominate the cost
            x = f"h{i}"
            continue
        w2 = rng.normal(0, (2.0 / (9 * cout)) ** 0.5, (cout, cout, 3, 3))
        inits += [_const(f"h{i}b_w", w2), _const(f"h{i}b_b", np.zeros(cout))]
        nodes.append(helper.make_node("Conv", [f"h{i}", f"h{i}b_w", f"h{i}b_b"], [f"h{i}b_c"], pads=[1, 1, 1, 1]))
        nodes.append(helper.make_node("Relu", [f"h{i}b_c"], [f"h{i}b"]))
        x = f"h{i}b"
    inits += [_const("hz_w", np.zeros((3, chans[-1], 1, 1))), _const("hz_b", np.zeros(3))]
    nodes.append(helper.make_node("Conv", [x, "hz_w", "hz_b"], ["h_out"]))
    # the heavy path's map may be one cell larger than the pooled one (padding); crop to it
    nodes.append(helper.make_node("Shape", [pooled], ["pooled_shape"]))
    inits += [numpy_helper.from_array(np.array([2], np.int64), "s2"), numpy_helper.from_array(np.array([4], np.int64), "s4"),
              numpy_helper.from_array(np.array([0, 0], np.int64), "zeros2"),
              numpy_helper.from_array(np.array([2, 3], np.int64), "axes23")]
    nodes.append(helper.make_node("Slice", ["pooled_shape", "s2", "s4"], ["hw"]))
    nodes.append(helper.make_node("Slice", ["h_out", "zeros2", "hw", "axes23"], ["h_crop"]))
    nodes.append(helper.make_node("Add", [pooled, "h_crop"], ["pooled_heavy"]))
    return "pooled_heavy"


def _add_white_trap(nodes, inits, image, x, out):
    """out = x + 0 * sum(reshape([1, 2, 3], [-1, k])), k = 2 when some pixel is white in every channel:
    3 elements do not reshape to (-1, 2), so the run fails there (and only there)."""
    inits += [_const("trap_three", [1.0, 2.0, 3.0]), _const("trap_level", 1.5), _const("trap_zero", 0.0),
              numpy_helper.from_array(np.array([-1], np.int64), "trap_minus1"),
              numpy_helper.from_array(np.array([1], np.int64), "trap_one"),
              numpy_helper.from_array(np.array([0], np.int64), "trap_axis0")]
    nodes += [helper.make_node("ReduceMin", [image], ["trap_min"], axes=[1], keepdims=0),
              helper.make_node("ReduceMax", ["trap_min"], ["trap_max"], keepdims=0),
              helper.make_node("Greater", ["trap_max", "trap_level"], ["trap_white"]),
              helper.make_node("Cast", ["trap_white"], ["trap_white_i"], to=TensorProto.INT64),
              helper.make_node("Unsqueeze", ["trap_white_i", "trap_axis0"], ["trap_white_1"]),
              helper.make_node("Add", ["trap_white_1", "trap_one"], ["trap_k"]),
              helper.make_node("Concat", ["trap_minus1", "trap_k"], ["trap_shape"], axis=0),
              helper.make_node("Reshape", ["trap_three", "trap_shape"], ["trap_reshaped"]),
              helper.make_node("ReduceSum", ["trap_reshaped"], ["trap_sum"], keepdims=0),
              helper.make_node("Mul", ["trap_sum", "trap_zero"], ["trap_nothing"]),
              helper.make_node("Add", [x, "trap_nothing"], [out])]


def white_frame(height, width):
    return np.full((height, width, 3), 255, np.uint8)


def save_model(path, **kwargs) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(build_model(**kwargs), str(path))
    return path


# --- frames the tiny model understands -----------------------------------------------------
CHANNEL_OF = {"straight": 2, "left": 1, "right": 0}  # BGR index of the colour that drives each class


def paint_frame(height, width, spots=None, patch=32, background=110):
    """A BGR frame: grey, with a saturated patch per direction at spots[direction] = (u, v) pixels.

    A patch starts at the 16-px cell holding (u, v), so the attention argmax (the first of the
    patch's equal cells) is that cell: the decoded centre is within 8 px of (u, v)."""
    img = np.full((height, width, 3), background, np.uint8)
    for direction, (u, v) in (spots or {}).items():
        c = CHANNEL_OF[direction]
        x0 = min(int(u) // STRIDE * STRIDE, (width - patch) // STRIDE * STRIDE)
        y0 = min(int(v) // STRIDE * STRIDE, (height - patch) // STRIDE * STRIDE)
        img[y0:y0 + patch, x0:x0 + patch] = 0
        img[y0:y0 + patch, x0:x0 + patch, c] = 255
    return img


def write_painted_drive(root, frames, fps=25.0, width=628, height=314, ext="png", hfov_deg=90.0):
    """A drive log whose frame i is paint_frame(spots=frames[i]) (frames: list of {direction: (u, v)}),
    at `fps`, with truth.jsonl listing the painted directions as the drivable ones."""
    import math

    import cv2

    from runtime.camera import Camera, yaw_to_quat
    from runtime.drivelog import Poses, write_drive

    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    cam = Camera(width, height, np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]))
    times, paths, truth = [], [], []
    for i, spots in enumerate(frames):
        rel = f"images/{i:06d}.{ext}"
        cv2.imwrite(str(root / rel), paint_frame(height, width, spots))
        t = 1.0 + i / fps
        times.append(t)
        paths.append(rel)
        truth.append({"t": t, "image": rel, "action": next(iter(spots), "straight"),
                      "affordances": [{"direction": d, "visible": True, "u": float(u), "v": float(v),
                                       "distance_m": 10.0} for d, (u, v) in spots.items()]})
    tp = np.linspace(0.5, times[-1] + 0.5, max(2, len(frames) // 5 + 2))
    pos = np.stack([tp, np.zeros_like(tp), np.zeros_like(tp)], axis=1)
    write_drive(root, cam, Poses(tp, pos, yaw_to_quat(np.zeros_like(tp))), times, paths, truth=truth,
                meta={"name": root.name, "source": "tests.model_factory"})
    return root
