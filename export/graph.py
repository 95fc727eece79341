"""TraceNet -> one ONNX graph: (input stage) -> top pad -> backbone -> attention, distance.

Two parts, joined here:

* the network (backbone + attention + distance heads; the top-1 head is left out) exported by
  torch's TorchScript exporter (``torch.onnx.export(dynamo=False)``) on an input that is already
  padded.  The dynamo exporter needs onnxscript, which this project does not install, and for a
  plain CNN the TorchScript trace gives the same Conv/Clip/Add graph.  The network is traced
  once with dynamic batch, height and width.
* a small hand-built input stage in front, written with onnx.helper so it stays a handful of
  nodes and is right for every input height: the grid is anchored at the image bottom, so an
  input of height H gets pad = (view - H) mod 16 rows of zeros on top (TraceNet._prepare).  A
  traced F.pad bakes in the pad of the tracing size (6 rows for H = 314: wrong at H = 224) and
  the exporter spells a dynamic one as ~20 shape nodes; here it is Shape, Sub, Mod, Concat, Pad.
  With ``nhwc_uint8`` the stage also takes the camera's uint8 H x W x 3 frame in its own colour
  order and does Transpose, Cast, channel reverse (BGR -> RGB), Mul, Add: the preprocessing the
  runtime would otherwise do in numpy.  A model with per-frame photometric normalisation gets
  it here too, after the mean / std and before the pad (statistics by ReduceMean in float64,
  then Sub, Max, Div for ``standardise``), so the robot normalises exactly as training did.

A clean-up pass then turns Constant nodes into initializers, removes the exporter's Identity
nodes (it deduplicates equal weights through them) and folds constant zero Pads into the Conv
that follows (fold_pads), so the file reads as the network it is.
"""
from __future__ import annotations

import io
import warnings

import numpy as np
import onnx
import torch
import torch.nn as nn
from onnx import TensorProto, helper, numpy_helper

from runtime.errors import TraceNetError
from train.model.photometric import MIN_MEAN, MIN_STD, SUBSAMPLE

INPUT = "image"
PADDED = "padded"          # the network's input inside the joined graph
OUTPUTS = ("attention", "distance")
STAGE_PREFIX = "input/"    # names of the input-stage nodes (quantisation leaves them in float)
DEFAULT_OPSET = 18
OPSETS = range(17, 21)     # what torch 2.13's TorchScript exporter writes and ORT >= 1.17 reads


class Network(nn.Module):
    """padded normalised NCHW -> (attention logits, distance metres): TraceNet.infer minus _prepare."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, x):
        f = self.net.backbone(x)
        return self.net.attention(f), self.net.distance(f)


def export_network(model, opset: int = DEFAULT_OPSET, trace_hw=(320, 640)):
    """The traced network as an onnx.ModelProto; input PADDED (N, 3, H, W) float, dynamic."""
    net = Network(model).eval()  # a fresh wrapper is in training mode; export would restore that
    x = torch.zeros(1, 3, *trace_hw)
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer notes
        torch.onnx.export(
            net, (x,), buf, dynamo=False, opset_version=int(opset), do_constant_folding=True,
            input_names=[PADDED], output_names=list(OUTPUTS),
            dynamic_axes={PADDED: {0: "batch", 2: "padded_height", 3: "width"},
                          OUTPUTS[0]: {0: "batch", 2: "attention_height", 3: "attention_width"},
                          OUTPUTS[1]: {0: "batch", 2: "distance_height", 3: "distance_width"}})
    model.eval()
    return onnx.load_from_string(buf.getvalue())


def clean(model):
    """Constant nodes -> initializers, Identity nodes bypassed, unused initializers dropped."""
    g = model.graph
    outputs = {o.name for o in g.output}
    rename, keep = {}, []
    for node in g.node:
        node.input[:] = [rename.get(i, i) for i in node.input]
        if node.op_type == "Constant" and len(node.attribute) == 1 and node.attribute[0].name == "value":
            t = numpy_helper.to_array(node.attribute[0].t)
            g.initializer.append(numpy_helper.from_array(t, node.output[0]))
        elif node.op_type == "Identity" and node.output[0] not in outputs:
            rename[node.output[0]] = node.input[0]
        else:
            keep.append(node)
    del g.node[:]
    g.node.extend(keep)
    used = {i for n in g.node for i in n.input} | outputs
    inits = [t for t in g.initializer if t.name in used]
    del g.initializer[:]
    g.initializer.extend(inits)
    return model


def fold_pads(model):
    """Pad (zeros, spatial, constant pads) -> Conv becomes one Conv with those pads added.

    EfficientNet-Lite's TF-style static padding exports as Pad before each stride-2 Conv.  ONNX
    Runtime fuses that pair in fp32, but after QDQ quantisation the Pad sits between a
    DequantizeLinear and a QuantizeLinear and runs in float on every frame; a Conv's own
    (asymmetric) pads do not.  The input stage's top pad has computed pads and is left alone."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    consumers = {}
    for n in g.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    outputs = {o.name for o in g.output}
    removed = set()
    for pad in g.node:
        if pad.op_type != "Pad" or pad.input[1] not in inits or pad.output[0] in outputs:
            continue
        mode = next((a.s for a in pad.attribute if a.name == "mode"), b"constant")
        value = inits.get(pad.input[2]) if len(pad.input) > 2 and pad.input[2] else None
        if mode != b"constant" or (value is not None and numpy_helper.to_array(value).any()) \
                or (len(pad.input) > 3 and pad.input[3]):
            continue
        pads = numpy_helper.to_array(inits[pad.input[1]]).tolist()  # [n, c, h, w begins, n, c, h, w ends]
        users = consumers.get(pad.output[0], [])
        if len(pads) != 8 or pads[0] or pads[1] or pads[4] or pads[5] or min(pads) < 0 \
                or len(users) != 1 or users[0].op_type != "Conv":
            continue
        conv = users[0]
        attrs = {a.name: a for a in conv.attribute}
        if "auto_pad" in attrs and attrs["auto_pad"].s not in (b"", b"NOTSET"):
            continue
        old = list(attrs["pads"].ints) if "pads" in attrs else [0, 0, 0, 0]
        new = [old[0] + pads[2], old[1] + pads[3], old[2] + pads[6], old[3] + pads[7]]
        if "pads" in attrs:
            conv.attribute.remove(attrs["pads"])
        conv.attribute.append(helper.make_attribute("pads", new))
        conv.input[0] = pad.input[0]
        removed.add(id(pad))
    keep = [n for n in g.node if id(n) not in removed]
    del g.node[:]
    g.node.extend(keep)
    return clean(model)  # drops the pads initializers now unused


def _input_stage(cfg, nhwc_uint8: bool, color: str, opset: int = DEFAULT_OPSET):
    """(nodes, initializers, graph input) from INPUT to PADDED."""
    stride = 16
    mean, std = np.asarray(cfg.mean, np.float32), np.asarray(cfg.std, np.float32)
    nodes, inits = [], []

    def const(name, value, dtype):
        inits.append(numpy_helper.from_array(np.asarray(value, dtype), STAGE_PREFIX + name))
        return STAGE_PREFIX + name

    def node(op, inputs, name, **attrs):
        nodes.append(helper.make_node(op, inputs, [STAGE_PREFIX + name], name=STAGE_PREFIX + name, **attrs))
        return STAGE_PREFIX + name

    if nhwc_uint8:
        inp = helper.make_tensor_value_info(INPUT, TensorProto.UINT8, ["batch", "height", "width", 3])
        h_axis = 1
        x = node("Transpose", [INPUT], "nchw_uint8", perm=[0, 3, 1, 2])  # on bytes: 4x less to move
        x = node("Cast", [x], "nchw", to=TensorProto.FLOAT)
        if color == "BGR":  # the network was trained on RGB
            x = node("Gather", [x, const("bgr_to_rgb", [2, 1, 0], np.int64)], "rgb", axis=1)
        # (pixel / 255 - mean) / std == pixel * scale + bias
        x = node("Mul", [x, const("scale", (1.0 / (255.0 * std)).reshape(1, 3, 1, 1), np.float32)], "scaled")
        x = node("Add", [x, const("bias", (-mean / std).reshape(1, 3, 1, 1), np.float32)], "normalised")
    else:
        inp = helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["batch", 3, "height", "width"])
        h_axis, x = 2, INPUT
    x = _photometric_nodes(cfg, x, const, node, opset)
    # pad = (view - H) mod 16 zero rows on top; Mod of int64 takes the divisor's sign, so 0..15
    h = node("Shape", [INPUT], "height", start=h_axis, end=h_axis + 1)
    short = node("Sub", [const("view", [cfg.view_size], np.int64), h], "view_minus_height")
    pad = node("Mod", [short, const("stride", [stride], np.int64)], "pad_rows")
    pads = node("Concat", [const("zeros2", [0, 0], np.int64), pad, const("zeros5", [0] * 5, np.int64)],
                "pads", axis=0)
    nodes.append(helper.make_node("Pad", [x, pads], [PADDED], name=STAGE_PREFIX + "pad_top", mode="constant"))
    return nodes, inits, inp


def _photometric_nodes(cfg, x, const, node, opset: int) -> str:
    """train/model/photometric.PhotometricNorm on the frame's own statistics, before the top pad
    (so the pad rows do not count).  The statistics are those of every other row and column
    (Slice), summed in float64 (ReduceMean; ORT has no double GlobalAveragePool) and rounded to
    float32 as torch does, so both feed the network the same pixels; the per-pixel ops are
    float32 in the torch order."""
    mode = cfg.photometric_norm
    if mode == "none":
        return x
    mean = np.asarray(cfg.mean, np.float32).reshape(1, 3, 1, 1)
    std = np.asarray(cfg.std, np.float32).reshape(1, 3, 1, 1)
    axes = const("hw_axes", [2, 3], np.int64)

    def spatial_mean(t, name):  # ReduceMean took its axes as an attribute before opset 18
        if opset >= 18:
            return node("ReduceMean", [t, axes], name, keepdims=1)
        return node("ReduceMean", [t], name, axes=[2, 3], keepdims=1)

    step = const("every_other", [SUBSAMPLE, SUBSAMPLE], np.int64)
    sub = node("Slice", [x, const("zeros_hw", [0, 0], np.int64), const("ends_hw", [2 ** 62, 2 ** 62], np.int64),
                         axes, step], "subsample")                      # (N, 3, ceil(H/2), ceil(W/2))
    x64 = node("Cast", [sub], "x_double", to=TensorProto.DOUBLE)
    mu64 = spatial_mean(x64, "frame_mean_double")                        # (N, 3, 1, 1)
    mu = node("Cast", [mu64], "frame_mean", to=TensorProto.FLOAT)
    if mode == "standardise":
        d64 = node("Sub", [x64, mu64], "centred_double")
        var64 = spatial_mean(node("Mul", [d64, d64], "squared_double"), "frame_var_double")
        sd = node("Cast", [node("Sqrt", [var64], "frame_std_double")], "frame_std", to=TensorProto.FLOAT)
        sd = node("Max", [sd, const("min_std", MIN_STD / std, np.float32)], "std_floor")
        return node("Div", [node("Sub", [x, mu], "centred"), sd], "photometric")
    # grey world: pixel = x * std + mean; out = (pixel * mean / max(pixel mean, floor) - mean) / std
    m, sdv = const("mean", mean, np.float32), const("std", std, np.float32)
    pm = node("Max", [node("Add", [node("Mul", [mu, sdv], "mean_scaled"), m], "pixel_mean"),
                      const("min_mean", np.full((1, 3, 1, 1), MIN_MEAN, np.float32), np.float32)], "mean_floor")
    pixel = node("Add", [node("Mul", [x, sdv], "x_scaled"), m], "pixels")
    balanced = node("Mul", [pixel, node("Div", [m, pm], "gains")], "balanced_pixels")
    return node("Div", [node("Sub", [balanced, m], "balanced_centred"), sdv], "photometric")


def build_graph(model, opset: int = DEFAULT_OPSET, nhwc_uint8: bool = True, color: str = "BGR"):
    """The full inference graph (onnx.ModelProto, no metadata yet), checked by onnx.checker."""
    if int(opset) not in OPSETS:
        raise TraceNetError(f"--opset {opset}: choose {OPSETS.start}..{OPSETS.stop - 1}")
    if color not in ("RGB", "BGR"):
        raise TraceNetError(f"colour order {color!r}: choose RGB or BGR")
    if not nhwc_uint8 and color != "RGB":
        raise TraceNetError("the NCHW-float input is normalised RGB; BGR needs --nhwc-uint8")
    net = fold_pads(clean(export_network(model, opset)))
    nodes, inits, inp = _input_stage(model.cfg, nhwc_uint8, color, int(opset))
    g = net.graph
    graph = helper.make_graph(nodes + list(g.node), "tracenet", [inp], list(g.output),
                              inits + list(g.initializer))
    out = helper.make_model(graph, opset_imports=list(net.opset_import), producer_name="tracenet",
                            ir_version=net.ir_version)
    onnx.checker.check_model(out, full_check=True)
    return out
