"""The Path Sampler: informative local views of a partially labelled frame (paper 3.2.2).

A frame's weak label is one assigned class c (the demonstrated action), its attention centre
(u, v) in pixels and its distance.  Around (u, v) sits the safe zone (90 x 160, h x w; clamped
into the image when it would leave it).  Views are square crops of `size` pixels (224):

    S  standard  horizontally centred on u (clamped into the image), bottom = image bottom
    P  positive  random, contains the safe zone
    N  negative  random, avoids the safe zone (None when no such crop fits in the image)

and carry exactly the supervision the paper gives each kind (absent classes: unknown, 0):

            ml[c]   ml[other]   dist[c]        top1
    S        +1        0        supervised      c
    P        +1        0        -               c
    N        -1        0        -               -1 (none)

(`targets["cls"]` keeps c for the zone mask and the centre; the sampler, train/dataset.py, sets
top1 to -1 where a view holds two known positives, and an S view below c's zone says nothing
of c.)

Optional (TrainConfig.zone_negatives): S and P views also say where the assigned class is NOT.
The cells of the view whose centres lie outside the safe zone (grown by a margin) are the
region "away from the assigned attention centre" that the paper's negative views take whole;
`outside_zone_cells` marks them, and the loss gives the max over them a partial negative for
the assigned class only (other classes stay unknown).  At test time the max runs over the whole
image, so the map must be low everywhere but at the turn: these cells teach that where the
paper's crops cannot reach (below and beside a zone near the image centre).

Everything here is numpy on pixel coordinates (x right, y down, (0, 0) the top-left pixel);
the training loop crops / resizes with `crop`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from train.model.config import CLASSES, mirror_classes

MIRROR = mirror_classes(CLASSES)  # (0, 2, 1)
KINDS = ("S", "P", "N")


@dataclass(frozen=True)
class PartialLabel:
    cls: int            # index into CLASSES of the assigned (demonstrated) class
    u: float            # attention centre, pixels
    v: float
    distance_m: float   # distance target for the assigned class (turning classes: 0 in the paper)

    @classmethod
    def from_direction(cls, direction: str, u: float, v: float, distance_m: float) -> "PartialLabel":
        try:
            return cls(CLASSES.index(direction), float(u), float(v), float(distance_m))
        except ValueError:
            raise ValueError(f"unknown direction {direction!r}; expected one of {', '.join(CLASSES)}") from None


@dataclass(frozen=True)
class View:
    kind: str           # "S" | "P" | "N"; "A": from an absences-only frame (train/dataset.py)
    x0: int             # top-left pixel of the crop
    y0: int
    size: int
    targets: dict = field(default_factory=dict, compare=False)

    @property
    def box(self) -> tuple:
        """(x0, y0, x1, y1), x1 / y1 exclusive."""
        return (self.x0, self.y0, self.x0 + self.size, self.y0 + self.size)


def centred_start(centre: float, length: int, extent: int) -> int:
    """First pixel of a run of `length` pixels centred on `centre`, kept inside [0, extent).

    Pixel centres are at integers (as u = W - 1 - u mirrors them), so the run's exact start is
    centre - (length - 1) / 2.  A tie rounds away from the middle of the extent: the run of a
    mirrored centre is then exactly the mirrored run (a plain round() was a pixel off on half of
    them), except for a centred run when extent - length is odd, which no integer run can be."""
    x = centre - (length - 1) / 2
    x0 = np.floor(x + 0.5) if x >= (extent - length) / 2 else np.ceil(x - 0.5)
    return int(np.clip(x0, 0, extent - length))


def zone_box(image_hw, u: float, v: float, zone_hw=(90, 160)) -> tuple:
    """(x0, y0, x1, y1) of the zone centred on (u, v), shifted to lie inside the image (a centre
    near the border would otherwise give a zone no view can hold)."""
    h, w = image_hw
    zh, zw = zone_hw
    zx0, zy0 = centred_start(u, zw, w), centred_start(v, zh, h)
    return (zx0, zy0, zx0 + zw, zy0 + zh)


def safe_zone(image_hw, label: PartialLabel, zone_hw=(90, 160)) -> tuple:
    """The safe zone of a label's attention centre (zone_box)."""
    return zone_box(image_hw, label.u, label.v, zone_hw)


def targets_for(kind: str, label: PartialLabel, k: int = len(CLASSES)) -> dict:
    """The supervision a view of this kind carries (see the table in the module docstring)."""
    ml = np.zeros(k, np.float32)
    dist = np.zeros(k, np.float32)
    dist_mask = np.zeros(k, np.float32)
    top1 = -1
    if kind in ("S", "P"):
        ml[label.cls] = 1.0
        top1 = label.cls
    elif kind == "N":
        ml[label.cls] = -1.0  # partial negative: only the assigned class is known to be absent here
    else:
        raise ValueError(f"unknown view kind {kind!r}; expected one of {KINDS}")
    if kind == "S":  # the only view with a fixed reference to the ground: distance
        dist[label.cls] = label.distance_m
        dist_mask[label.cls] = 1.0
    return {"ml": ml, "dist": dist, "dist_mask": dist_mask, "top1": top1, "cls": top1}


def outside_zone_cells(zone_xyxy, view_size: int, stride: int, offset_xy, margin: float) -> np.ndarray:
    """(n, n) bool, n = view_size // stride: cells of a view whose centre lies outside the zone.

    zone_xyxy: the safe zone in the view's pixels (may reach outside the view); offset_xy: pixel
    centre of cell (0, 0) (the model's attention offset / row offset for a view); margin: pixels
    the zone grows by on every side, so cells that straddle its edge stay unknown."""
    n = view_size // stride
    cx = offset_xy[0] + stride * np.arange(n)                      # (n,) column centres
    cy = offset_xy[1] + stride * np.arange(n)                      # (n,) row centres
    x0, y0, x1, y1 = zone_xyxy
    inside_x = (cx >= x0 - margin) & (cx <= x1 + margin)
    inside_y = (cy >= y0 - margin) & (cy <= y1 + margin)
    return ~(inside_y[:, None] & inside_x[None, :])                # (n, n) rows x cols


def standard_view(image_hw, label: PartialLabel, size: int = 224) -> tuple:
    """(x0, y0) of the view centred on the label's u and reaching the image bottom."""
    h, w = image_hw
    return centred_start(label.u, size, w), h - size


def positive_view(image_hw, label: PartialLabel, rng, size=224, zone_hw=(90, 160)) -> tuple:
    h, w = image_hw
    zx0, zy0, zx1, zy1 = safe_zone(image_hw, label, zone_hw)
    # x0 <= zx0 and x0 + size >= zx1, inside the image (non-empty: size > zone, zone inside image)
    x0 = rng.integers(max(0, zx1 - size), min(zx0, w - size) + 1)
    y0 = rng.integers(max(0, zy1 - size), min(zy0, h - size) + 1)
    return int(x0), int(y0)


def negative_view(image_hw, label: PartialLabel, rng, size=224, zone_hw=(90, 160)):
    """A crop disjoint from the safe zone, or None if none fits.

    The top-left corners of the crops that avoid the zone (left of, right of, above, below it)
    are split into four disjoint rectangles: left, right, and above / below in the columns
    between them (a corner both left of and above the zone is counted once); one is drawn
    with probability proportional to its number of corners, then a corner uniformly inside
    it, so every such corner is equally likely."""
    h, w = image_hw
    zx0, zy0, zx1, zy1 = safe_zone(image_hw, label, zone_hw)
    ax, ay = (0, w - size), (0, h - size)  # all corners inside the image, inclusive
    left = (ax[0], min(ax[1], zx0 - size))              # x0 + size <= zx0
    right = (max(ax[0], zx1), ax[1])                    # x0 >= zx1
    between = (max(ax[0], left[1] + 1), min(ax[1], right[0] - 1))   # neither left nor right
    regions = [(left, ay), (right, ay),
               (between, (ay[0], min(ay[1], zy0 - size))),   # above: y0 + size <= zy0
               (between, (max(ay[0], zy1), ay[1]))]          # below: y0 >= zy1
    counts = np.array([max(0, x[1] - x[0] + 1) * max(0, y[1] - y[0] + 1) for x, y in regions], float)
    if counts.sum() == 0:
        return None
    (x_lo, x_hi), (y_lo, y_hi) = regions[rng.choice(4, p=counts / counts.sum())]
    return int(rng.integers(x_lo, x_hi + 1)), int(rng.integers(y_lo, y_hi + 1))


def sample_views(image_hw, label: PartialLabel, rng, kinds=KINDS, size: int = 224,
                 zone_hw=(90, 160), k: int = len(CLASSES)) -> list:
    """One view per entry of `kinds` (so equal proportions by default); impossible negatives
    are left out.  rng: a numpy Generator."""
    h, w = image_hw
    if h < size or w < size:
        raise ValueError(f"image {w}x{h} is smaller than the {size}-pixel view")
    views = []
    for kind in kinds:
        if kind == "S":
            xy = standard_view(image_hw, label, size)
        elif kind == "P":
            xy = positive_view(image_hw, label, rng, size, zone_hw)
        elif kind == "N":
            xy = negative_view(image_hw, label, rng, size, zone_hw)
        else:
            raise ValueError(f"unknown view kind {kind!r}; expected one of {KINDS}")
        if xy is not None:
            views.append(View(kind, xy[0], xy[1], size, targets_for(kind, label, k)))
    return views


def crop(image: np.ndarray, view: View) -> np.ndarray:
    """The view's pixels of an (H, W, ...) image (a view, not a copy)."""
    x0, y0, x1, y1 = view.box
    return image[y0:y1, x0:x1]


def stack_targets(views, outside=None) -> dict:
    """Batch the targets of views: ml / dist / dist_mask (N, K) float32, top1 (N,) int64; with
    `outside` (one (n, n) bool mask or None per view) also out_mask (N, n, n) float32 and
    out_cls (N,) int64: the class the masked cells are negative for, -1 for none."""
    t = {"ml": np.stack([v.targets["ml"] for v in views]),
         "dist": np.stack([v.targets["dist"] for v in views]),
         "dist_mask": np.stack([v.targets["dist_mask"] for v in views]),
         "top1": np.array([v.targets["top1"] for v in views], np.int64)}
    if outside is not None:
        n = next((m.shape[0] for m in outside if m is not None), 1)
        t["out_mask"] = np.stack([np.zeros((n, n), np.float32) if m is None else m.astype(np.float32)
                                  for m in outside])
        # the view's assigned class ("cls": S / P views always have one), not the argmax of ml
        # (an oracle view or one with extras can carry several positives) nor top1 (then -1)
        t["out_cls"] = np.array([-1 if m is None or not m.any() else int(v.targets["cls"])
                                 for v, m in zip(views, outside)], np.int64)
    return t


# --- augmentation and imbalance ---------------------------------------------------------

def mirror_class(c: int) -> int:
    return MIRROR[c]


def mirror_label(label: PartialLabel, width: int) -> PartialLabel:
    """The label of the horizontally mirrored frame: left <-> right, u -> W - 1 - u."""
    return PartialLabel(mirror_class(label.cls), width - 1 - label.u, label.v, label.distance_m)


def mirror_image(image: np.ndarray) -> np.ndarray:
    """(H, W, ...) -> the frame seen in a mirror (contiguous copy)."""
    return np.ascontiguousarray(image[:, ::-1])


def downsample_straight(classes, keep: float = 1 / 6, seed: int = 0) -> np.ndarray:
    """Indices of the frames to train on: every turning frame and round(keep * n) of the n
    straight frames, drawn without replacement with a seeded generator; sorted."""
    classes = np.asarray(classes)
    straight = np.flatnonzero(classes == CLASSES.index("straight"))
    n_keep = int(round(keep * len(straight)))
    kept = np.random.default_rng(seed).choice(straight, size=n_keep, replace=False)
    return np.sort(np.concatenate([np.flatnonzero(classes != CLASSES.index("straight")), kept]))
