"""Spatial synchronisation of several drives onto one reference, by position and heading.

The reference is a set of nodes about `ref_ds` metres apart, each with a position and a heading,
grown drive by drive: every `ref_ds` metres a track sample looks for a node close along the
node's heading (|along| <= 0.75 ref_ds), close across it (|across| <= `across_m`) and facing the
same way (heading within `heading_deg`); it joins the nearest such node, or else founds a new
one.  So drives in opposite directions never share a node, drives may start, end and diverge
anywhere, and parts of the route that only one drive covers still get nodes.  New nodes that
follow each other form a chain; the chains are the sequences that the HMM segments.

Matching runs in chunks of `chunk` samples, vectorised against the nodes that existed before
the chunk (a chunk spans `chunk * ref_ds` metres; a drive would have to loop back onto its own
road, same way round, within that distance to miss itself).

Every track sample takes the node of its nearest matching sample; a node's feature is the
median (the robust statistic) over all track samples of all drives that took it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SyncParams:
    ref_ds: float = 0.5
    across_m: float = 1.0
    heading_deg: float = 30.0
    chunk: int = 64


@dataclass
class Reference:
    xy: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,)
    chain: np.ndarray  # (N,) chain id of each node
    feature: np.ndarray  # (N,) median feature over the track samples assigned to the node
    count: np.ndarray  # (N,) number of track samples assigned
    drives: np.ndarray  # (N,) number of distinct drives that visited the node
    across: np.ndarray  # (N,) mean lateral offset (left positive) of the samples assigned to the node

    def __len__(self):
        return len(self.xy)

    def chains(self):
        """Node indices of each chain, in order along the chain."""
        order = np.argsort(self.chain, kind="stable")
        bounds = np.nonzero(np.diff(self.chain[order]))[0] + 1
        return np.split(order, bounds)


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def synchronise(tracks, params: SyncParams = SyncParams()):
    """Build the reference from tracks; returns (Reference, node index per sample of each track)."""
    if not tracks:
        raise ValueError("nothing to synchronise: no usable track")
    step = max(1, int(round(params.ref_ds / np.median([np.median(np.diff(tr.s)) for tr in tracks if len(tr) > 1]))))
    cap = 1024
    xy = np.empty((cap, 2))
    hd = np.empty(cap)
    chain = np.empty(cap, dtype=np.int64)
    n_nodes, n_chains = 0, 0
    cos_gate = np.cos(np.radians(params.heading_deg))
    along_gate = 0.75 * params.ref_ds
    sample_nodes = []
    for tr in tracks:
        idx = np.arange(0, len(tr), step)
        sxy, shd = tr.p[idx, :2], tr.heading[idx]
        node_of = np.empty(len(idx), dtype=np.int64)
        prev_new = False
        for c0 in range(0, len(idx), params.chunk):
            c1 = min(c0 + params.chunk, len(idx))
            cxy, chd = sxy[c0:c1], shd[c0:c1]
            match = np.full(c1 - c0, -1)
            if n_nodes:
                lo, hi = cxy.min(axis=0) - params.across_m - params.ref_ds, cxy.max(axis=0) + params.across_m + params.ref_ds
                nxy = xy[:n_nodes]
                cand = np.nonzero(np.all((nxy >= lo) & (nxy <= hi), axis=1))[0]
                if len(cand):
                    d = cxy[:, None, :] - nxy[cand][None, :, :]  # (M, C, 2)
                    ch, sh = np.cos(hd[cand]), np.sin(hd[cand])
                    along = d[..., 0] * ch + d[..., 1] * sh
                    across = -d[..., 0] * sh + d[..., 1] * ch
                    same_way = np.cos(chd[:, None] - hd[cand][None, :]) >= cos_gate
                    ok = same_way & (np.abs(along) <= along_gate) & (np.abs(across) <= params.across_m)
                    cost = np.where(ok, (along / params.ref_ds) ** 2 + (across / params.across_m) ** 2, np.inf)
                    best = cost.argmin(axis=1)
                    has = np.isfinite(cost[np.arange(len(best)), best])
                    match[has] = cand[best[has]]
            for i in range(c1 - c0):  # found the new nodes, chaining consecutive new ones
                if match[i] >= 0:
                    node_of[c0 + i] = match[i]
                    prev_new = False
                    continue
                if n_nodes == cap:
                    cap *= 2
                    xy, hd, chain = (np.resize(a, (cap,) + a.shape[1:]) for a in (xy, hd, chain))
                if not prev_new:
                    n_chains += 1
                xy[n_nodes], hd[n_nodes], chain[n_nodes] = cxy[i], chd[i], n_chains - 1
                node_of[c0 + i] = n_nodes
                n_nodes += 1
                prev_new = True
        # every track sample takes the node of its nearest matching sample
        nearest = np.clip(np.round(np.arange(len(tr)) / step).astype(np.int64), 0, len(idx) - 1)
        sample_nodes.append(node_of[nearest])

    node_all = np.concatenate(sample_nodes)
    feat_all = np.concatenate([tr.feature for tr in tracks])
    drive_all = np.concatenate([np.full(len(tr), tr.drive) for tr in tracks])
    feature, count = group_median(node_all, feat_all, n_nodes)
    pairs = np.unique(node_all * (drive_all.max() + 1) + drive_all)
    drives = np.bincount(pairs // (drive_all.max() + 1), minlength=n_nodes)
    xy, hd = xy[:n_nodes].copy(), hd[:n_nodes].copy()
    across_all = np.concatenate([lateral_offset(tr.p[:, :2], xy[nodes], hd[nodes])
                                 for tr, nodes in zip(tracks, sample_nodes)])
    across = np.bincount(node_all, weights=across_all, minlength=n_nodes) / np.maximum(count, 1)
    ref = Reference(xy, hd, chain[:n_nodes].copy(), feature, count, drives, across)
    return ref, sample_nodes


def lateral_offset(p_xy, node_xy, node_heading):
    """Signed offset (left positive) of points from their nodes, across the nodes' headings."""
    d = p_xy - node_xy
    return -d[:, 0] * np.sin(node_heading) + d[:, 1] * np.cos(node_heading)


def consensus_path(track, nodes, ref: Reference):
    """The track's samples moved across the road onto the drives' mean line at their nodes
    (along-track positions unchanged): one run's keep-left or keep-right habit averages out."""
    normal = np.stack([-np.sin(ref.heading[nodes]), np.cos(ref.heading[nodes])], axis=1)
    shift = lateral_offset(track.p[:, :2], ref.xy[nodes], ref.heading[nodes]) - ref.across[nodes]
    p = track.p.copy()
    p[:, :2] -= shift[:, None] * normal
    return p


def group_median(groups, values, n_groups):
    """Median of values per group id (vectorised: sort by (group, value), take the middle)."""
    order = np.lexsort((values, groups))
    g, v = groups[order], values[order]
    count = np.bincount(g, minlength=n_groups)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    lo = start + (count - 1) // 2
    hi = start + count // 2
    med = np.full(n_groups, np.nan)
    has = count > 0
    med[has] = 0.5 * (v[lo[has]] + v[hi[has]])
    return med, count
