"""Partial affordance labels of one drive's frames from its own segmented future (paper 3.1.2).

For a frame at base pose (p, q) the same drive's future track samples are walked until the
first one farther than `max_distance` (straight line) from p; that stretch is the window.
- If the window holds turning samples, the nearest turn decides: direction = its class; the
  turn's samples (its whole run of that class, counting those within max_distance of p, as
  the truth does) are projected, and the attention centre is the centroid of the projections
  that land inside the image in front of the camera; distance = straight-line distance to the
  turn sample whose projection is nearest that centre, 0 when the frame is already on the turn.
- Otherwise direction = straight; the centre is the projection of the point of the path at
  exactly max_distance, the distance is max_distance.
Frames left unlabelled, with the reason counted: no pose at the frame time, in a break of the
poses (or in a drive with no usable track), the turn projects nowhere in the image, the
straight point projects nowhere, or the drive ends (or breaks) before max_distance with no turn
in sight, or after its last track sample (nothing is known to be ahead: "short horizon").
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .actions import CLASSES, STRAIGHT

REASONS = ("no pose", "in a break", "turn not visible", "straight not visible", "short horizon")


@dataclass
class TrackLabels:
    """A track with the class and HMM state of every sample."""

    t: np.ndarray
    p: np.ndarray
    cls: np.ndarray
    state: np.ndarray


def _window_end(p, j0, pos, max_distance):
    """(first index >= j0 farther than max_distance from pos or None, distances from j0 to there)."""
    n = len(p)
    block = 128
    a = j0
    parts = []
    while a < n:
        b = min(n, a + block)
        d = np.linalg.norm(p[a:b] - pos, axis=1)
        parts.append(d)
        far = np.nonzero(d > max_distance)[0]
        if len(far):
            return a + int(far[0]), np.concatenate(parts)[: a + int(far[0]) - j0 + 1]
        a = b
        block *= 2
    return None, np.concatenate(parts) if parts else np.zeros(0)


def label_one(track: TrackLabels, camera, t_f, p_f, q_f, max_distance: float):
    """(label dict or None, reason or None, detail for drawing) for one frame on one track."""
    j0 = min(int(np.searchsorted(track.t, t_f)), len(track.t) - 1)
    end, d = _window_end(track.p, j0, p_f, max_distance)
    stop = end if end is not None else len(track.t)
    cls = track.cls
    turning = np.nonzero(cls[j0:stop] != STRAIGHT)[0]
    detail = {"window": np.arange(j0, stop), "used": None}
    if len(turning):
        k = j0 + int(turning[0])
        c = int(cls[k])
        off = np.nonzero(cls[k:] != c)[0]
        seg = np.arange(k, k + (int(off[0]) if len(off) else len(cls) - k))
        dseg = np.linalg.norm(track.p[seg] - p_f, axis=1)
        seg, dseg = seg[dseg <= max_distance], dseg[dseg <= max_distance]
        uv, ok = camera.project_world(track.p[seg], p_f, q_f)
        j_now = j0 if j0 == 0 or abs(track.t[j0] - t_f) <= abs(track.t[j0 - 1] - t_f) else j0 - 1
        # on the turn only when the frame's own sample is in the run that starts at k (not at the
        # end of an earlier turn of the same class, with this one still ahead)
        on_turn = bool(np.all(cls[min(j_now, k):k + 1] == c))
        if not ok.any():
            # (unseen_turn_absences: late in the frame's own arc); a turn the other way further
            # on in the window (an S-curve) is drivable from here too, so it is never absent
            ahead = sorted({int(x) for x in cls[k:stop]} - {c, STRAIGHT})
            detail.update(turn=c, on_turn=on_turn, ahead=ahead)
            return None, "turn not visible", detail
        centre = uv[ok].mean(axis=0)
        nearest = int(np.argmin(np.linalg.norm(uv[ok] - centre, axis=1)))
        dist = 0.0 if on_turn else float(dseg[ok][nearest])
        detail["used"] = seg[ok]
        return ({"direction": CLASSES[c], "u": float(centre[0]), "v": float(centre[1]),
                 "distance_m": dist, "state": int(track.state[k])}, None, detail)
    if end is None:
        return None, "short horizon", detail
    # the path point at exactly max_distance, between samples end-1 and end
    d0, d1 = float(d[-2]) if len(d) > 1 else 0.0, float(d[-1])
    a = 0.0 if d1 <= d0 else float(np.clip((max_distance - d0) / (d1 - d0), 0.0, 1.0))
    target = track.p[end - 1] + a * (track.p[end] - track.p[end - 1]) if end > 0 else track.p[end]
    uv, ok = camera.project_world(target[None, :], p_f, q_f)
    if not ok[0]:
        return None, "straight not visible", detail
    detail["target"] = target
    j_now = j0
    return ({"direction": "straight", "u": float(uv[0, 0]), "v": float(uv[0, 1]),
             "distance_m": float(np.linalg.norm(target - p_f)), "state": int(track.state[j_now])}, None, detail)


def next_turn_beyond(track: TrackLabels, t_f, p_f, max_distance: float, reach_m: float):
    """(class, straight-line distance m) of the track's first turning sample beyond the horizon,
    for a frame whose window (max_distance) holds no turn; None when the window has a turn, the
    track ends first, or no turn starts within max_distance + reach_m of p_f.

    The truth lists a turn only when its arc starts within max_distance: a turn this drive takes
    just beyond that is a branch the image shows and the truth does not count yet."""
    j0 = min(int(np.searchsorted(track.t, t_f)), len(track.t) - 1)
    end, _ = _window_end(track.p, j0, p_f, max_distance)
    if end is None or (track.cls[j0:end] != STRAIGHT).any():
        return None
    end2, _ = _window_end(track.p, end, p_f, max_distance + reach_m)
    turning = np.nonzero(track.cls[end:end2 if end2 is not None else len(track.t)] != STRAIGHT)[0]
    if not len(turning):
        return None
    k = end + int(turning[0])
    return int(track.cls[k]), float(np.linalg.norm(track.p[k] - p_f))


def label_drive(tracks, camera, frame_times, frame_p, frame_q, frame_valid, max_distance: float,
                unseen: list | None = None):
    """Labels for every frame of one drive: (list of label dicts with frame and t, Counter of reasons).

    tracks: the drive's TrackLabels, in time order.  unseen: a list to which each frame left
    unlabelled as "turn not visible" *on its own turn* is appended as {"frame", "t", "turn"
    (class name), "ahead" (the other turning classes the drive takes further on within the
    horizon)}: late in the arc, where the rest of the turn is beside the camera
    (unseen_turn_absences gives them their known negatives).
    """
    reasons = Counter()
    labels = []
    spans = np.array([(tr.t[0], tr.t[-1]) for tr in tracks]) if tracks else np.zeros((0, 2))
    for f, t_f in enumerate(frame_times):
        if not frame_valid[f]:
            reasons["no pose"] += 1
            continue
        inside = np.nonzero((spans[:, 0] <= t_f) & (spans[:, 1] >= t_f))[0] if len(spans) else []
        if len(inside) == 0:
            # after the last track sample the drive has ended (often standing at its end)
            reasons["short horizon" if len(spans) and t_f > spans[:, 1].max() else "in a break"] += 1
            continue
        label, reason, detail = label_one(tracks[int(inside[0])], camera, t_f, frame_p[f], frame_q[f], max_distance)
        if label is None:
            reasons[reason] += 1
            if unseen is not None and detail.get("on_turn"):
                unseen.append({"frame": f, "t": float(t_f), "turn": CLASSES[detail["turn"]],
                               "ahead": [CLASSES[x] for x in detail["ahead"]]})
            continue
        labels.append({"frame": f, "t": float(t_f), **label})
    return labels, reasons


def unseen_turn_absences(unseen) -> list:
    """Absence rows for the frames `label_drive` collected as unseen on their own turn: straight
    and the other turning direction are known not to be drivable there (the truth's own-arc
    definition: a frame driving its turn lists that turn, and turns beyond the arc's exit, never
    straight), while the turn itself has no centre in the image and stays unknown.  A turn the
    drive itself takes further on within the horizon (`ahead`: an S-curve) is not absent.
    Measured on the demo campus: docs/labels.md, "Absences where the turn is out of view"."""
    rows = []
    for e in unseen:
        absent = [c for c in CLASSES if c != e["turn"] and c not in e.get("ahead", ())]
        rows.append({"frame": e["frame"], "t": e["t"], "turn": e["turn"], "absent": absent})
    return rows
