"""Trajectory features: a drive's poses -> tracks resampled by distance, with angular speed.

Why by distance: the robot stands still at times, poses come at uneven rates, and the
localisation jitters.  Sampling a track every `ds` metres of travel (after thinning the poses to
ones at least `ds` apart, which jitter of a few centimetres never triggers) makes a stop one
long step in time rather than many noisy samples, so standing still cannot create a turn.

Angular speed at a track sample is the change of unwrapped yaw over a window of `window_m`
metres of travel, divided by the time taken to drive it; curvature divides by the distance
instead (dtheta/ds, independent of speed).  Yaw is averaged over the poses around each sample.

A drive is split into pieces where the poses break: a time gap longer than `max_gap_s`, a
position jump (a step longer than `jump_m` at a speed `jump_factor` times the local median
speed), or a yaw jump (more than `max_yaw_rate` rad/s over more than 0.3 rad).  Pieces shorter
than `min_piece_m` are dropped.  Nothing is interpolated across a break.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.camera import quat_to_yaw

FEATURES = ("angular_speed", "curvature")


@dataclass
class FeatureParams:
    feature: str = "angular_speed"
    ds: float = 0.25  # metres between track samples
    window_m: float = 1.0  # distance over which yaw is differenced (short: sharp turn boundaries)
    max_gap_s: float = 2.0
    jump_m: float = 1.0
    jump_factor: float = 5.0
    max_yaw_rate: float = 3.0  # rad/s; faster yaw changes between poses are localisation jumps
    min_piece_m: float = 2.0


@dataclass
class Track:
    """One unbroken piece of a drive, sampled every ds metres of travel."""

    drive: int  # index of the drive in the input list
    piece: int
    t: np.ndarray  # (K,) time at each sample
    p: np.ndarray  # (K, 3) position
    yaw: np.ndarray  # (K,) unwrapped yaw, radians
    s: np.ndarray  # (K,) distance travelled from the piece's start
    feature: np.ndarray  # (K,) angular speed (rad/s) or curvature (1/m)

    def __len__(self):
        return len(self.t)

    @property
    def heading(self) -> np.ndarray:
        return np.mod(self.yaw + np.pi, 2 * np.pi) - np.pi


@dataclass
class Break:
    time: float
    kind: str  # "gap" | "jump" | "yaw-jump"
    detail: str


def check_pose_arrays(t, p, q, name="poses"):
    """Validate pose arrays handed over through the API (files are checked by read_poses)."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or p.shape != (len(t), 3) or q.shape != (len(t), 4):
        raise ValueError(f"{name}: expected t (N,), p (N, 3), q (N, 4); got {t.shape}, {p.shape}, {q.shape}")
    bad = ~(np.isfinite(t) & np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1))
    if bad.any():
        i = int(np.nonzero(bad)[0][0])
        raise ValueError(f"{name}: pose {i} (and {int(bad.sum()) - 1} more) has NaN or infinite values")
    if len(t) < 2:
        raise ValueError(f"{name}: needs at least 2 poses, found {len(t)}")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.nonzero(d <= 0)[0][0]) + 1
        raise ValueError(f"{name}: timestamps must strictly increase (pose {i}: {t[i]:.6f} after {t[i - 1]:.6f})")
    return t, p, q


def find_breaks(t, p, yaw, params: FeatureParams):
    """Indices i where the trajectory breaks between pose i-1 and pose i, with reasons."""
    dt = np.diff(t)
    step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    speed = step / dt
    # The local median speed (11 steps) is the yardstick for a jump, so a fast car is not jumpy.
    k = 5
    padded = np.pad(speed, k, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * k + 1)
    local = np.median(windows, axis=1)
    dyaw = np.abs(np.diff(yaw))
    out = []
    for i in np.nonzero(dt > params.max_gap_s)[0]:
        out.append((i + 1, Break(float(t[i + 1]), "gap", f"no pose for {dt[i]:.2f} s")))
    jump = (step > params.jump_m) & (speed > params.jump_factor * np.maximum(local, 0.1))
    for i in np.nonzero(jump & (dt <= params.max_gap_s))[0]:
        out.append((i + 1, Break(float(t[i + 1]), "jump", f"moved {step[i]:.2f} m in {dt[i]:.3f} s")))
    yjump = (dyaw > 0.3) & (dyaw / dt > params.max_yaw_rate)
    for i in np.nonzero(yjump & (dt <= params.max_gap_s) & ~jump)[0]:
        out.append((i + 1, Break(float(t[i + 1]), "yaw-jump", f"turned {np.degrees(dyaw[i]):.0f} deg in {dt[i]:.3f} s")))
    out.sort(key=lambda x: x[0])
    return out


def _thin(x, y, ds):
    """Indices of poses at least ds apart in turn (jitter below ds never adds a sample)."""
    keep = [0]
    lx, ly = x[0], y[0]
    d2 = ds * ds
    for i in range(1, len(x)):
        dx, dy = x[i] - lx, y[i] - ly
        if dx * dx + dy * dy >= d2:
            keep.append(i)
            lx, ly = x[i], y[i]
    return np.array(keep)


def resample_piece(t, p, yaw, params: FeatureParams):
    """Sample one unbroken piece every ds metres: (t, p, yaw, s), or None if too short."""
    keep = _thin(p[:, 0].tolist(), p[:, 1].tolist(), params.ds)
    if keep[-1] != len(t) - 1 and np.linalg.norm(p[-1, :2] - p[keep[-1], :2]) > 0.5 * params.ds:
        keep = np.append(keep, len(t) - 1)
    if len(keep) < 2:
        return None
    # Yaw at a kept pose: the mean over the poses halfway to its neighbours (damps jitter).
    c = np.concatenate([[0.0], np.cumsum(yaw)])
    mids = np.concatenate([[keep[0]], (keep[:-1] + keep[1:] + 1) // 2, [keep[-1] + 1]])
    lo, hi = mids[:-1], np.maximum(mids[1:], mids[:-1] + 1)
    yaw_k = (c[hi] - c[lo]) / (hi - lo)
    pk, tk = p[keep], t[keep]
    s_k = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pk[:, :2], axis=0), axis=1))])
    if s_k[-1] < params.min_piece_m:
        return None
    s = np.arange(0.0, s_k[-1] + 1e-9, params.ds)
    return (np.interp(s, s_k, tk), np.stack([np.interp(s, s_k, pk[:, j]) for j in range(3)], axis=1),
            np.interp(s, s_k, yaw_k), s)


def window_feature(t, yaw, s, params: FeatureParams):
    """Angular speed or curvature from the yaw change over +-window_m/2 (one-sided at the ends)."""
    if params.feature not in FEATURES:
        raise ValueError(f"unknown feature '{params.feature}' (choose from {', '.join(FEATURES)})")
    h = max(1, int(round(params.window_m / (2 * params.ds))))
    k = np.arange(len(t))
    a, b = np.maximum(k - h, 0), np.minimum(k + h, len(t) - 1)
    dyaw = yaw[b] - yaw[a]
    denom = (t[b] - t[a]) if params.feature == "angular_speed" else (s[b] - s[a])
    return dyaw / np.maximum(denom, 1e-9)


def drive_tracks(drive_index, t, p, q, params: FeatureParams, name="drive"):
    """All tracks of one drive, and the breaks found in it."""
    t, p, q = check_pose_arrays(t, p, q, name)
    yaw = np.unwrap(quat_to_yaw(q))
    breaks = find_breaks(t, p, yaw, params)
    cuts = [0] + [i for i, _ in breaks] + [len(t)]
    tracks = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a < 2:
            continue
        r = resample_piece(t[a:b], p[a:b], yaw[a:b], params)
        if r is None:
            continue
        tk, pk, yk, sk = r
        tracks.append(Track(drive_index, len(tracks), tk, pk, yk, sk, window_feature(tk, yk, sk, params)))
    return tracks, [b for _, b in breaks]
