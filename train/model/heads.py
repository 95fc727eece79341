"""TraceNet's three heads on the stride-16 backbone features (N, C, h, w).

attention  1x1 convs -> (N, K, h, w) logits; global max pooling of each map gives the class
           logit (Oquab et al. 2015), done by TraceNet.forward / the losses, not here, so the
           exported graph carries the maps only.  1x1 convs keep the backbone's cell centres.
           Optional (cfg.row_position): its first layer also gets, per hidden unit, a learnt
           multiple of the cell's height above the FRAME's bottom edge.  With the camera fixed
           over flat ground a row is a distance, and the truth's line is drawn at 15 m: a
           convolution alone cannot tell a branch at 14 m from one at 17 m, which look alike
           but sit a few rows apart.  Measured from the bottom, the value is the same for a
           view that reaches the bottom (the standard view, the sliding-window crops of the
           export check) as for the full frame; a view that does not gets its lift
           (TraceNet.forward).  Zero-initialised: training starts from the paper's head.
distance   1x1 conv C -> R, then ONE valid conv whose kernel is the view in cells (224/16 = 14),
           then 1x1 -> K and softplus (metres >= 0, gradient never dies at the turning classes'
           target 0).  On a view it gives (N, K, 1, 1); on a bigger image (N, K, h-13, w-13),
           where cell (i, j) is the value for the view whose top-left pixel is (16j, 16i).
           A kernel instead of pooling because distance is read from WHERE in the view the
           attention centre sits (the paper: the row is a direct measure of the distance).
top1       global average pool -> Linear -> (N, K) logits; training only (it mixes positions).
context    optional (cfg.global_context): global average pool -> 1x1 conv -> (N, K, 1, 1), added to
           every cell of the attention maps.  A cell sees ~200 px; whether a road beside the
           robot is a branch or the far side of the junction it is turning in is said by the
           whole image (docs/model.md).  Zero-initialised: training starts from the paper's
           heads.  It makes the maps depend on the whole input, so a crop's maps differ from the
           full image's by one constant per class (tests/test_model.py).
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def _gaussian_init(module: nn.Module, std: float = 0.01):
    """The paper: multi-task layers randomly initialised with a Gaussian."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            nn.init.normal_(m.weight, 0.0, std)
            nn.init.zeros_(m.bias)


# Pixels per unit of the row term: one cell, so a 314-row frame spans 0..19 units.  Adam moves a
# weight by about the learning rate per step; at 256 px per unit the term stayed under 0.1
# logit across the whole frame after 500 steps (measured), too small to draw any line.
ROW_SCALE = 16.0


class AttentionHead(nn.Module):
    def __init__(self, c_in: int, k: int, hidden: int, row_position: bool = False):
        super().__init__()
        layers = [nn.Conv2d(c_in, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, k, 1)] if hidden \
            else [nn.Conv2d(c_in, k, 1)]
        self.net = nn.Sequential(*layers)
        _gaussian_init(self)
        self.row_weight = nn.Parameter(torch.zeros(hidden or k)) if row_position else None

    def forward(self, f, rows=None):
        """f (N, C, h, w); rows: (1 or N, 1, h, 1) each cell's height above the frame bottom in
        ROW_SCALE units (TraceNet.cell_rows), used when the head has a row term -> (N, K, h, w)."""
        if self.row_weight is None:
            return self.net(f)
        x = self.net[0](f) + self.row_weight.view(1, -1, 1, 1) * rows   # (N, hidden, h, w)
        return self.net[1:](x)


class DistanceHead(nn.Module):
    def __init__(self, c_in: int, k: int, view_cells: int, reduce: int, hidden: int, init_m: float):
        super().__init__()
        self.view_cells = view_cells
        self.net = nn.Sequential(
            nn.Conv2d(c_in, reduce, 1), nn.ReLU(inplace=True),
            nn.Conv2d(reduce, hidden, view_cells), nn.ReLU(inplace=True),  # valid: one output per view
            nn.Conv2d(hidden, k, 1))
        _gaussian_init(self)
        # Start near the middle of the range: softplus(b) = init_m.
        nn.init.constant_(self.net[-1].bias, init_m + math.log(-math.expm1(-init_m)))

    def forward(self, f):  # (N, C, h, w) -> (N, K, h - n + 1, w - n + 1), n = view_cells
        return F.softplus(self.net(f))


class Top1Head(nn.Module):
    def __init__(self, c_in: int, k: int, hidden: int):
        super().__init__()
        layers = [nn.Linear(c_in, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, k)] if hidden \
            else [nn.Linear(c_in, k)]
        self.net = nn.Sequential(*layers)
        _gaussian_init(self)

    def forward(self, f):  # (N, C, h, w) -> mean over cells (N, C) -> (N, K)
        return self.net(torch.flatten(F.adaptive_avg_pool2d(f, 1), 1))


class ContextHead(nn.Module):
    def __init__(self, c_in: int, k: int):
        super().__init__()
        self.net = nn.Conv2d(c_in, k, 1)
        nn.init.zeros_(self.net.weight)
        nn.init.zeros_(self.net.bias)

    def forward(self, f):  # (N, C, h, w) -> mean over cells (N, C, 1, 1) -> (N, K, 1, 1)
        # a mean over the axes, not adaptive pooling: that would be traced as an AveragePool
        # with the tracing size's kernel, wrong on every other input size (the export check)
        return self.net(f.mean(dim=(2, 3), keepdim=True))
