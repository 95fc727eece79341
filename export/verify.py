"""The checks every export runs on the file it is about to deliver (export/onnx_export.py).

1. ONNX Runtime against torch (``TraceNet.infer`` on the training preprocessing,
   train.dataset.to_tensor) on the same uint8 frames at one view (224x224), the declared input
   size and an odd size (check_sizes): same output shapes, max |difference| <= 1e-4 in fp32.  The odd size has a
   height that needs top padding and a width that is not a multiple of 16, so a pad or a crop
   frozen at the tracing size shows up here.
2. Sliding-window equivalence, on the ONNX file alone: the full frame's outputs at a cell equal
   the outputs of a crop that lies on the same grid (top-left (16 j0, 16 i0 - pad), sharing the
   frame's bottom and right edges) at the matching cell, for cells whose receptive field lies
   inside the crop (``margin`` cells from its top and left edges, measured from the backbone's
   gradient support).  It holds for the attention maps at the declared size; the distance head
   needs 14 more rows of cells than the margin, so where the declared frame is too low for that,
   a taller frame is checked as well.
   A model with per-frame photometric normalisation normalises a crop with the crop's own
   statistics, so there the crop's side is torch with the full frame's statistics (what a
   training view gets): the check is that the file's full-frame output is the sliding window of
   the views the model was trained on.  For an int8 file that reference is not exact, and the
   check is left to the fp32 file.

Every failure raises ExportCheckError with one line naming the check, the size and the numbers.
"""
from __future__ import annotations

import math

import numpy as np

from runtime.errors import TraceNetError

ODD_SIZE = (250, 410)   # pad 6 rows, 26 columns of which the last is partial
ATOL_FP32 = 1e-4


def check_sizes(view: int, input_hw) -> list:
    """The frame sizes every export is checked at: one view, the declared input, and an odd
    size that needs top padding and ends in a partial column (ODD_SIZE for 224-pixel views;
    as much larger for larger views)."""
    odd = (ODD_SIZE[0] + view - 224, ODD_SIZE[1] + view - 224)
    return [(view, view), tuple(input_hw), odd]


class ExportCheckError(TraceNetError):
    pass


def session(path_or_bytes, threads: int = 0):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3  # the quantised graph's unused-initializer notes are not news
    src = path_or_bytes if isinstance(path_or_bytes, bytes) else str(path_or_bytes)
    return ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])


def feed(layout, image_bgr: np.ndarray) -> np.ndarray:
    """The ONNX input for one BGR uint8 frame, as the runtime builds it (runtime/inference.py)."""
    spec = layout.input
    img = image_bgr[:, :, ::-1] if spec.color == "RGB" else image_bgr
    if spec.layout == "NHWC-uint8":
        return np.ascontiguousarray(img)[None]
    x = (img.astype(np.float32) / 255.0 - np.asarray(spec.mean, np.float32)) / np.asarray(spec.std, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))[None]


def run_onnx(sess, layout, image_bgr):
    name = sess.get_inputs()[0].name
    return sess.run([layout.attention.output, layout.distance.output], {name: feed(layout, image_bgr)})


def run_torch(model, image_bgr, stats_of=None):
    """TraceNet.infer on the training preprocessing; stats_of: the frame whose photometric
    statistics to use (default: image_bgr's own, as on a full frame)."""
    import torch

    from train.dataset import to_tensor
    from train.model.photometric import frame_statistics

    stats = None
    if stats_of is not None:
        stats = torch.from_numpy(frame_statistics(stats_of, model.cfg.mean, model.cfg.std))[None]
    with torch.no_grad():
        att, dist = model.infer(to_tensor([image_bgr], model.cfg.mean, model.cfg.std), stats)
    return att.numpy(), dist.numpy()


def per_frame_statistics(model) -> bool:
    return model.cfg.photometric_norm != "none"


def probe_frame(hw, seed: int = 0) -> np.ndarray:
    """A BGR frame with structure at every scale (smooth gradients + noise), values 0..255."""
    rng = np.random.default_rng(seed)
    h, w = hw
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = 128 + 60 * np.sin(xx[..., None] / (17.0 + 7 * np.arange(3))) * np.cos(yy[..., None] / 23.0)
    return np.clip(base + rng.normal(0, 40, (h, w, 3)), 0, 255).astype(np.uint8)


def check_against_torch(sess, layout, model, sizes, atol=ATOL_FP32) -> dict:
    """{"HxW": max |diff|} over both outputs; ExportCheckError past atol or on a shape mismatch."""
    worst = {}
    for hw in sizes:
        img = probe_frame(hw, seed=hw[0] * 7 + hw[1])
        ours, ref = run_onnx(sess, layout, img), run_torch(model, img)
        diffs = []
        for name, o, r in zip(("attention", "distance"), ours, ref):
            if o.shape != r.shape:
                raise ExportCheckError(f"ONNX Runtime gives {name} {o.shape} at {hw[0]}x{hw[1]}, torch {r.shape}")
            diffs.append(float(np.abs(o - r).max()))
            if not diffs[-1] <= atol:  # also catches NaN
                raise ExportCheckError(f"ONNX Runtime differs from torch at {hw[0]}x{hw[1]}: max |diff| of {name} "
                                       f"{diffs[-1]:.3g} > {atol:g}")
        worst[f"{hw[0]}x{hw[1]}"] = max(diffs)
    return worst


def check_outputs_sane(sess, layout, model, sizes) -> None:
    """For a quantised file: the torch shapes and finite values at every size."""
    for hw in sizes:
        att, dist = run_onnx(sess, layout, probe_frame(hw, seed=1))
        (ah, aw), (dh, dw) = model.output_hw(hw)
        if att.shape[2:] != (ah, aw) or dist.shape[2:] != (dh, dw):
            raise ExportCheckError(f"output shapes {att.shape} / {dist.shape} at {hw[0]}x{hw[1]}, expected "
                                   f"(.., {ah}, {aw}) / (.., {dh}, {dw})")
        if not (np.isfinite(att).all() and np.isfinite(dist).all()):
            raise ExportCheckError(f"non-finite outputs at {hw[0]}x{hw[1]}")


def receptive_margin(model) -> int:
    """Cells a crop's interior cell must keep from the crop's top / left edge so that its
    receptive field (the gradient support of one backbone cell) lies inside the crop.

    Only the reach up and to the left matters, so the probe is the bottom-right cell of a small
    input (its field may be cut at the bottom and right): 4x cheaper than a centred cell."""
    import torch

    bb, stride = model.backbone, model.stride
    g = torch.Generator().manual_seed(0)
    for size in (256, 512, 1024):
        support = torch.zeros(size, size)
        for _ in range(2):
            x = torch.randn(1, 3, size, size, generator=g).requires_grad_(True)
            f = bb(x)
            i, j = f.shape[-2] - 1, f.shape[-1] - 1
            (grad,) = torch.autograd.grad(f[0, :, i, j].sum(), x)
            support += grad.abs().sum(dim=(0, 1))
        rows = torch.nonzero(support.sum(dim=1) > 0).flatten()
        cols = torch.nonzero(support.sum(dim=0) > 0).flatten()
        if len(rows) and rows[0] > 0 and cols[0] > 0:
            reach = max(stride * i + bb.offset - float(rows[0]), stride * j + bb.offset - float(cols[0]))
            return math.ceil((reach - bb.offset) / stride) + 1
    raise ExportCheckError(f"the receptive field of the {model.cfg.backbone} backbone exceeds 1024 pixels")


def _crop_compare(sess, layout, model, hw, margin, atol, seed):
    """(attention cells compared, distance cells compared, max |diff|) for one frame size."""
    pad, s = model.pad_top(hw[0]), model.stride
    i0, j0 = 1, 1
    y0, x0 = s * i0 - pad, s * j0
    img = probe_frame(hw, seed)
    full = run_onnx(sess, layout, img)
    part = np.ascontiguousarray(img[y0:, x0:])
    crop = run_torch(model, part, stats_of=img) if per_frame_statistics(model) else run_onnx(sess, layout, part)
    counts, worst = [], 0.0
    for name, f, c in zip(("attention", "distance"), full, crop):
        if c.shape[2:] != (f.shape[2] - i0, f.shape[3] - j0):
            raise ExportCheckError(f"sliding window at {hw[0]}x{hw[1]}: the crop at ({x0}, {y0}) gives {name} "
                                   f"{c.shape}, the full frame {f.shape}: the grid is not anchored at the bottom")
        ci, fi = c[:, :, margin:, margin:], f[:, :, i0 + margin:, j0 + margin:]
        counts.append(ci.shape[2] * ci.shape[3])
        if ci.size:
            diff = ci - fi
            if name == "attention" and (model.context is not None or model.mirror_average
                                        or model.centre is not None):
                # the per-image context term (heads.ContextHead), the mirror average's shift and
                # the centre head's (centre_fuse) are one constant per class and input: the maps
                # must agree up to it
                diff = diff - diff.mean(axis=(2, 3), keepdims=True)
            d = float(np.abs(diff).max())
            worst = max(worst, d)
            if not d <= atol:
                raise ExportCheckError(f"sliding window at {hw[0]}x{hw[1]}: {name} of the crop at ({x0}, {y0}) differs "
                                       f"from the full frame by {d:.3g} > {atol:g} ({margin} cells from its edges)")
    return counts[0], counts[1], worst


def check_sliding_window(sess, layout, model, input_hw, margin: int, atol=ATOL_FP32) -> dict:
    """Run the crop-vs-full comparison at the declared size and, where that leaves no distance
    cell to compare, on a frame tall enough for one.  Returns what was compared."""
    s, view_cells = model.stride, model.view_cells
    pad = model.pad_top(input_hw[0])
    if abs((layout.attention.offset - layout.attention.row_offset) - pad) > 1e-9:
        raise ExportCheckError(f"metadata offset_y {layout.attention.row_offset} does not match the "
                               f"{pad}-row top pad at height {input_hw[0]}")
    done, att_cells, dist_cells = [], 0, 0
    h, w = input_hw
    if h - (s - pad) >= model.cfg.view_size and w - s >= model.cfg.view_size:
        a, d, worst = _crop_compare(sess, layout, model, input_hw, margin, atol, seed=3)
        att_cells, dist_cells = att_cells + a, dist_cells + d
        done.append({"size": f"{h}x{w}", "attention_cells": a, "distance_cells": d, "max_diff": worst})
    if dist_cells == 0 or att_cells == 0:
        tall = (s * (1 + margin + view_cells), max(w, s * (1 + margin + view_cells + 2)))
        a, d, worst = _crop_compare(sess, layout, model, tall, margin, atol, seed=4)
        att_cells, dist_cells = att_cells + a, dist_cells + d
        done.append({"size": f"{tall[0]}x{tall[1]}", "attention_cells": a, "distance_cells": d, "max_diff": worst})
    if att_cells == 0 or dist_cells == 0:
        raise ExportCheckError(f"sliding window: no cell {margin} cells inside the crop to compare")
    return {"margin_cells": margin, "frames": done}
