"""TraceNet -> one ONNX graph: (input stage) -> top pad -> backbone -> attention, distance.

Two parts, joined here:

* the network (backbone + attention + distance heads; the top-1 head is left out) exported by
  torch's TorchScript exporter (``torch.onnx.export(dynamo=False)``) on an input that is already
  padded.  The dynamo exporter needs onnxscript, which this project does not install, and for a
  plain CNN the TorchScript trace gives the same Conv/Clip/Add graph.  The network is traced
  once with dynamic batch, height and width.
* a small hand-built input stage in front, written with onnx.helper so it stays a handful of
  nodes and is right for every input height: the grid is anchored at the image bottom, so an
  input of height H gets (view - H) mod 16 rows on top (TraceNet._prepare).  A traced F.pad
  bakes in the pad of the tracing size (6 rows for H = 314: wrong at H = 224) and the exporter
  spells a dynamic one as ~20 shape nodes; here the row count is Shape, Sub, Mod and the rows
  are an Expand joined by Concat.  Everything before the first convolution (the uint8 frame's
  Transpose and Cast, mean / std, the per-frame photometric normalisation, the backbone's input
  adapter) is one per-channel x * A + C (see _input_stage); the BGR -> RGB channel reverse is
  folded into the first convolution's weights.  This is the preprocessing the runtime would
  otherwise do in numpy, and the robot normalises exactly as training did.

A clean-up pass then turns Constant nodes into initializers, removes the exporter's Identity
nodes (it deduplicates equal weights through them) and folds constant zero Pads into the Conv
that follows (fold_pads), so the file reads as the network it is.
"""
from __future__ import annotations

import copy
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
    """padded NCHW in the backbone's own input units -> (attention logits, distance metres):
    TraceNet.infer minus _prepare and minus the backbone's per-channel input adapter (if it has
    one), both of which the input stage does."""

    def __init__(self, net):
        super().__init__()
        self.net = copy.deepcopy(net)
        if input_adapter(net) is not None:
            self.net.backbone.input_adapter = nn.Identity()

    def forward(self, x):
        return self.net.infer_prepared(x)   # (with the context term and mirror averaging, if the net has them)


def input_adapter(model):
    """(scale, shift), each (3,) float32 RGB, of the backbone's first step z -> z * scale + shift
    (EfficientNet-Lite's ImageNet -> Lite normalisation), or None."""
    a = getattr(model.backbone, "input_adapter", None)
    if a is None:
        return None
    return (a.scale.detach().numpy().reshape(3).astype(np.float32),
            a.shift.detach().numpy().reshape(3).astype(np.float32))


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
    for k, pad in enumerate(g.node):   # by index: protobuf hands out a new wrapper (and id) per access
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
        removed.add(k)
    keep = [n for k, n in enumerate(g.node) if k not in removed]
    del g.node[:]
    g.node.extend(keep)
    return clean(model)  # drops the pads initializers now unused


def _input_stage(model, nhwc_uint8: bool, color: str, opset: int = DEFAULT_OPSET):
    """(nodes, initializers, graph input) from INPUT to PADDED.

    Everything between the input and the first convolution is one per-channel affine step,
    x * A + C: ImageNet normalisation, the per-frame photometric normalisation (A, C then depend
    on the frame's statistics) and the backbone's input adapter.  The frame passes through Cast,
    Mul, Add and the top rows' Concat: four full-frame ops, where running the model's steps one
    by one takes nine.  The stage keeps the input's channel order: for a BGR camera the first
    convolution takes its input channels reversed instead (reverse_first_conv_channels)."""
    cfg = model.cfg
    order = [2, 1, 0] if nhwc_uint8 and color == "BGR" else [0, 1, 2]  # the input's channels, in RGB terms
    per_channel = (1, 3, 1, 1)

    def channels(v):
        return np.asarray(v, np.float32)[order].reshape(per_channel)

    mean, std = channels(cfg.mean), channels(cfg.std)
    adapter = input_adapter(model)
    a_scale, a_shift = (channels(adapter[0]), channels(adapter[1])) if adapter else (np.ones_like(mean), np.zeros_like(mean))
    nodes, inits = [], []

    def const(name, value, dtype=np.float32):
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
        # normalised = (pixel / 255 - mean) / std = pixel * scale + bias
        scale, bias = 1.0 / (255.0 * std), -mean / std
    else:
        inp = helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["batch", 3, "height", "width"])
        h_axis, x = 2, INPUT
        scale, bias = np.ones_like(mean), np.zeros_like(mean)
    a, c = _photometric_affine(cfg.photometric_norm, x, scale, bias, mean, std, const, node, opset, nhwc_uint8)
    # then the adapter: (x * a + c) * a_scale + a_shift
    if isinstance(a, np.ndarray):
        a, c = const("gain", a * a_scale), const("offset", c * a_scale + a_shift)
    else:
        k = const("adapter_scale", a_scale)
        a = node("Mul", [a, k], "gain")
        c = node("Add", [node("Mul", [c, k], "offset_scaled"), const("adapter_shift", a_shift)], "offset")
    x = node("Add", [node("Mul", [x, a], "scaled"), c], "normalised")
    # the grid is anchored at the bottom: (view - H) mod 16 rows on top, holding what the model's
    # zero pad becomes after the adapter (a_shift); Mod of int64 takes the divisor's sign: 0..15
    shape = node("Shape", [x], "shape")
    h = node("Shape", [INPUT], "height", start=h_axis, end=h_axis + 1)
    short = node("Sub", [const("view", [cfg.view_size], np.int64), h], "view_minus_height")
    rows = node("Mod", [short, const("stride", [16], np.int64)], "pad_rows")
    n_c = node("Slice", [shape, const("zero", [0], np.int64), const("two", [2], np.int64)], "batch_channels")
    w = node("Slice", [shape, const("three", [3], np.int64), const("four", [4], np.int64)], "width")
    top_shape = node("Concat", [n_c, rows, w], "top_shape", axis=0)
    top = node("Expand", [const("top_value", a_shift), top_shape], "top_rows")
    nodes.append(helper.make_node("Concat", [top, x], [PADDED], name=STAGE_PREFIX + "pad_top", axis=2))
    return nodes, inits, inp


def _photometric_affine(mode, x, scale, bias, mean, std, const, node, opset: int, nhwc_uint8: bool):
    """(a, c) with train/model/photometric.PhotometricNorm(x * scale + bias) == x * a + c per
    channel: numpy arrays for "none", else (N, 3, 1, 1) tensors from the frame's own statistics
    (every other row and column, summed in float64 as torch does), taken before the top pad so
    the pad rows do not count."""
    if mode == "none":
        return scale, bias
    mu, sd = _frame_statistics_nodes(x, const, node, opset, nhwc_uint8, need_std=mode == "standardise")
    if mode == "standardise":
        # (x * scale + bias - mu_n) / max(sd_n, floor) with mu_n = mu * scale + bias, sd_n = sd * scale:
        # a = scale / max(sd * scale, floor), c = -mu * a
        k = const("scale", scale)
        sd_n = node("Max", [node("Mul", [sd, k], "frame_std_normalised"), const("min_std", MIN_STD / std)], "std_floor")
        a = node("Div", [k, sd_n], "photometric_gain")
        return a, node("Neg", [node("Mul", [mu, a], "mean_times_gain")], "photometric_offset")
    # grey world in 0..1 pixel units p = (x * scale + bias) * std + mean = x * ps + pb:
    # out = (p * g - mean) / std with g = mean / max(mean of p, floor): a = ps * g / std, c = (pb * g - mean) / std
    ps, pb = scale * std, bias * std + mean
    pm = node("Add", [node("Mul", [mu, const("p_scale", ps)], "mean_scaled"), const("p_bias", pb)], "pixel_mean")
    floor = node("Max", [pm, const("min_mean", np.full_like(mean, MIN_MEAN))], "mean_floor")
    g = node("Div", [const("mean", mean), floor], "grey_gains")
    a = node("Mul", [g, const("ps_over_std", ps / std)], "photometric_gain")
    c = node("Sub", [node("Mul", [g, const("pb_over_std", pb / std)], "gains_biased"), const("mean_over_std", mean / std)],
             "photometric_offset")
    return a, c


def _frame_statistics_nodes(x, const, node, opset: int, nhwc_uint8: bool, need_std: bool):
    """Per-channel mean (and std) of every other row and column, float64 sums, as (N, 3, 1, 1)
    float32 in x's units.  On the uint8 input they are read from the NHWC bytes (a Slice of
    bytes is the cheapest subsample) and the tiny result is transposed to channels-first."""
    hw = [1, 2] if nhwc_uint8 else [2, 3]
    axes, src = const("hw_axes", hw, np.int64), INPUT if nhwc_uint8 else x

    def spatial_mean(t, name):  # ReduceMean took its axes as an attribute before opset 18
        if opset >= 18:
            return node("ReduceMean", [t, axes], name, keepdims=1)
        return node("ReduceMean", [t], name, axes=hw, keepdims=1)

    step = const("every_other", [SUBSAMPLE, SUBSAMPLE], np.int64)
    sub = node("Slice", [src, const("zeros_hw", [0, 0], np.int64), const("ends_hw", [2 ** 62, 2 ** 62], np.int64),
                         axes, step], "subsample")             # (N, ceil(H/2), ceil(W/2), 3) or (N, 3, ...)
    x64 = node("Cast", [sub], "x_double", to=TensorProto.DOUBLE)
    mu64 = spatial_mean(x64, "frame_mean_double")                # (N, 1, 1, 3) or (N, 3, 1, 1)

    def to_float_nchw(t, name):
        t = node("Cast", [t], name + "_nhwc" if nhwc_uint8 else name, to=TensorProto.FLOAT)
        return node("Transpose", [t], name, perm=[0, 3, 1, 2]) if nhwc_uint8 else t

    mu = to_float_nchw(mu64, "frame_mean")
    if not need_std:
        return mu, None
    # var = E[x^2] - E[x]^2: in float64 on pixel values (sums of integers below 2^53: exact) the
    # cancellation costs ~1e-11, and it avoids a broadcast Sub over the subsample (0.5 ms here)
    sq64 = spatial_mean(node("Mul", [x64, x64], "squared_double"), "frame_mean_square_double")
    var64 = node("Sub", [sq64, node("Mul", [mu64, mu64], "mean_squared_double")], "frame_var_double")
    # exact for uint8 pixels, but on the NCHW-float input (already normalised, not integers) a flat
    # channel's var comes out a hair below 0, and Sqrt of it is NaN in every output: clamp at 0
    # (the std floor after it keeps the division finite)
    var64 = node("Max", [var64, const("zero_double", [0.0], np.float64)], "frame_var_clamped_double")
    return mu, to_float_nchw(node("Sqrt", [var64], "frame_std_double"), "frame_std")


def _channel_users(g, inits) -> list:
    """The nodes that read PADDED's channels: its users, looking through what only moves pixels
    or batch entries (the mirror average's width Slice and batch Concat) and past Shape."""
    found, frontier, seen = [], [PADDED], set()
    while frontier:
        name = frontier.pop()
        for k, n in enumerate(g.node):   # by index: protobuf hands out a new wrapper (and id) per access
            if name not in n.input or k in seen:
                continue
            seen.add(k)
            axes = inits.get(n.input[3]) if n.op_type == "Slice" and len(n.input) > 3 else None
            through = (n.op_type == "Concat" and next(a.i for a in n.attribute if a.name == "axis") == 0) or \
                (axes is not None and 1 not in numpy_helper.to_array(axes).tolist() and n.input[0] == name)
            if through:
                frontier.append(n.output[0])
            elif n.op_type != "Shape":
                found.append(n)
    return found


def reverse_first_conv_channels(model) -> None:
    """The network's first Conv takes its input channels in reverse order (BGR input, weights
    trained on RGB): conv(reverse(x), W) == conv(x, W[:, ::-1]).  In place."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    users = _channel_users(g, inits)
    if len(users) != 1 or users[0].op_type != "Conv" or users[0].input[1] not in inits \
            or sum(users[0].input[1] in n.input for n in g.node) != 1:
        raise TraceNetError("cannot fold the BGR -> RGB channel order into the first convolution "
                            f"(the network's input feeds {[n.op_type for n in users]}); export with --color RGB")
    w = inits[users[0].input[1]]
    w.CopyFrom(numpy_helper.from_array(np.ascontiguousarray(numpy_helper.to_array(w)[:, ::-1]), w.name))


def build_graph(model, opset: int = DEFAULT_OPSET, nhwc_uint8: bool = True, color: str = "BGR"):
    """The full inference graph (onnx.ModelProto, no metadata yet), checked by onnx.checker."""
    if int(opset) not in OPSETS:
        raise TraceNetError(f"--opset {opset}: choose {OPSETS.start}..{OPSETS.stop - 1}")
    if color not in ("RGB", "BGR"):
        raise TraceNetError(f"colour order {color!r}: choose RGB or BGR")
    if not nhwc_uint8 and color != "RGB":
        raise TraceNetError("the NCHW-float input is normalised RGB; BGR needs --nhwc-uint8")
    net = fold_pads(clean(export_network(model, opset)))
    if nhwc_uint8 and color == "BGR":
        reverse_first_conv_channels(net)
    nodes, inits, inp = _input_stage(model, nhwc_uint8, color, int(opset))
    g = net.graph
    graph = helper.make_graph(nodes + list(g.node), "tracenet", [inp], list(g.output),
                              inits + list(g.initializer))
    out = helper.make_model(graph, opset_imports=list(net.opset_import), producer_name="tracenet",
                            ir_version=net.ir_version)
    onnx.checker.check_model(out, full_check=True)
    return out
