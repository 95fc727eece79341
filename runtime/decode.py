"""The one affordance decoder: attention logits + distance maps -> complete affordances.

Both evaluation (train/evaluate) and the robot's runtime call `decode`, so what is scored
is exactly what is driven.  Per class k: probability = sigmoid(max over the attention map)
(global max pooling, as in training); the class exists if probability >= threshold; the
attention centre is the argmax cell; the distance is read from the distance map at the
column of the standard view centred on that attention centre (last row: the view reaches
the image bottom).  A non-finite max logit or distance decodes to NaN (the class does not exist),
so that the runtime stops on it instead of driving on sigmoid(inf) = 1 or a clipped inf.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import ModelLayout


@dataclass(frozen=True)
class Affordance:
    direction: str
    exists: bool
    probability: float
    u: float  # attention centre, pixels of the model's input image
    v: float
    cell: tuple  # (row, col) of the attention argmax
    distance_m: float


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _probability(logit) -> float:
    """sigmoid of the max logit; NaN for a non-finite one: sigmoid(inf) = 1 would make a broken
    model's output a certain direction, and NaN is what the daemon's finiteness check stops on
    (NaN >= threshold is False, so it never exists either)."""
    return float(_sigmoid(logit)) if np.isfinite(logit) else float("nan")


def _distance(raw, max_distance_m: float) -> float:
    """The distance clipped to [0, max]; NaN for a non-finite one, which clipping would turn
    into a plausible 0 m or max_distance_m."""
    return float(np.clip(raw, 0.0, max_distance_m)) if np.isfinite(raw) else float("nan")


def distance_column(u: float, layout: ModelLayout, n_cols: int) -> int:
    """Column of the distance map for a standard view horizontally centred at pixel u.

    The view is kept inside the image, as the training sampler keeps it (a centre near the right
    edge gives the view at width - window): the last column whose view fits, not the one past it
    (at 628 px column 26's view would hang 12 px off the image; the sampler's is 4 px from 25's)."""
    d = layout.distance
    last = min(n_cols - 1, int((layout.input.width - d.window[1]) // d.stride))
    # window / 2, not (window - 1) / 2 (the window's pixel-centre middle, 16 j + 111.5), on
    # purpose: a decoded centre 16 k + 7.5 lies exactly between two windows' middles, and the
    # half pixel breaks that tie the same way (to the left one) for every column
    return int(np.clip(np.round((u - d.window[1] / 2.0) / d.stride), 0, max(last, 0)))


def decode(attention: np.ndarray, distance: np.ndarray, layout: ModelLayout, threshold: float | None = None):
    """Decode one image.

    attention: (K, H, W) logits; distance: (K, Hd, Wd) metres (a batch axis of 1 is dropped).
    Returns a list of K Affordance, in layout.classes order.
    """
    attention = np.asarray(attention, dtype=np.float32)
    distance = np.asarray(distance, dtype=np.float32)
    if attention.ndim == 4:
        attention = attention[0]
    if distance.ndim == 4:
        distance = distance[0]
    k = len(layout.classes)
    if attention.shape[0] != k or distance.shape[0] != k:
        raise ValueError(f"model outputs have {attention.shape[0]}/{distance.shape[0]} channels, "
                         f"metadata lists {k} classes")
    thr = layout.threshold if threshold is None else threshold
    a, out = layout.attention, []
    flat = attention.reshape(k, -1)  # (K, H*W)
    best = flat.argmax(axis=1)
    for c, name in enumerate(layout.classes):
        i, j = divmod(int(best[c]), attention.shape[2])
        p = _probability(flat[c, best[c]])
        u, v = j * a.stride + a.offset, i * a.stride + a.row_offset
        col = distance_column(u, layout, distance.shape[2])
        dist = _distance(distance[c, -1, col], layout.max_distance_m)
        out.append(Affordance(name, p >= thr, p, float(u), float(v), (i, j), dist))
    return out
