"""Labels completed across drives: where drives part ways, each frame learns the others' branches.

A frame's own trajectory labels one direction (paper 3.1.2).  Where another drive passed the
same place with the same heading and did something else there (turned left where this one went
straight), that is a second drivable direction at this place, and its location is known: the
other drive's future path, projected into *this* frame's camera exactly as `partial.label_one`
projects the frame's own (its turn's centroid, or its point at max_distance for straight).

For every labelled frame f of drive A and every other drive B:
  * B's labelled frames within `radius_m` of f's position whose heading is within `heading_deg`
    of f's (drives in opposite directions never match), the nearest one taken;
  * if B's own label there names another direction than f's, `label_one` on B's track at that
    time, with f's pose and camera, gives that direction's centre (u, v) and distance in f's
    image; when it projects into the image it becomes an `extra` entry of f's label.
One entry per direction (from the nearest match).  A frame already on its own turn (distance 0)
gets none: the robot has committed there (measured: without this rule 91 % of the extras name a
direction truth has at that frame, with it 97 %).  Extras infer nothing where no drive went:
classes no drive demonstrated at a place stay unknown, as in the paper (unless the consensus
source below is asked for); extras only move labels between drives, with the geometry of the place.  Training uses extras as located positives
(train/dataset.py: +1 in views that contain their safe zone, -1 in views disjoint from it).

Absent directions: the same matches (and the frame's own track) also say where a direction is
*not* drivable, written as `absent` (a known negative, -1 in every view of the frame), from
three opt-in sources:
  * on the frame's own turn (distance 0), `on_turn`: "opposite" marks the other turning
    direction absent (in a right turn nothing goes left); "all" marks straight too (truth's
    definition as well, but measured: it taught the net "no straight" in images that show a road
    ahead, and cost the dusk route 8-11 points direction-level); with "opposite", straight can be
    marked absent only once the heading has turned `straight_after_deg` since the frame's turn
    began, where the way straight on through the junction has left the view (measured: the
    demo model's false "straight" on its own turn are mostly 45-90 degrees into the arc);
  * consensus, `consensus_min_drives` > 0: where at least that many drives (this one included)
    have a label here and none of them takes direction c here or within the next
    `absent_margin_m`, c is absent.  This assumes the drives together cover every branch of the
    places they share; five passes of one route do not, and even the demo's alternative routes
    leave branches undriven (measured: 18 % of these absences are wrong, and training on them
    cut the turning recall from ~80 to 19-35 %);
  * beyond the horizon, `beyond_horizon_m` > 0: on a straight frame whose own drive's next turn
    starts between max_distance + absent_margin_m and max_distance + beyond_horizon_m ahead,
    that turn's direction ("turn") or both turning directions ("turns"), unless an extra names
    one: the truth lists a turn only once its arc starts within max_distance (measured: 0.1 /
    0.7 % wrong).
A direction an extra names at the frame is never absent there.
Measurements: docs/labels.md and docs/benchmarks.md, "Known negatives from trajectories" and
"Where the truth switches".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.camera import quat_to_yaw
from .actions import CLASSES, STRAIGHT
from .partial import label_one, next_turn_beyond

ON_TURN = ("none", "opposite", "all")  # CrossDriveParams.on_turn
BEYOND_CLASSES = ("turn", "turns")     # CrossDriveParams.beyond_classes


@dataclass(frozen=True)
class CrossDriveParams:
    """Matching and the optional absent sources (module docstring)."""

    enabled: bool = True
    radius_m: float = 1.5       # same place: a lateral offset between drives on one road is ~0.1-0.5 m
    heading_deg: float = 20.0   # same way (measured: 30 deg let turn starts match straight drives)
    on_turn: str = "none"       # absent on a frame's own turn: "none" | "opposite" (the other turn) | "all"
    straight_after_deg: float = 0.0  # > 0, with on_turn "opposite": straight absent too once turned this far
    consensus_min_drives: int = 0  # > 0: absent where that many drives passed and none took it (0: off)
    absent_margin_m: float = 3.0   # ... here or in the next metres (a branch just past one drive's horizon)
    beyond_horizon_m: float = 0.0  # > 0: turns absent while this drive's next turn starts this far past the horizon
    beyond_classes: str = "turn"   # ... "turn": that turn's direction; "turns": both turning directions
    # frames on their own turn with the turn out of view: absences only (partial.unseen_turn_absences;
    # written by the pipeline to absences.jsonl, not here: such a frame has no label to complete)
    unseen_turn: bool = False

    @property
    def absent_enabled(self) -> bool:
        """Whether any absent source is asked for."""
        return self.on_turn != "none" or self.consensus_min_drives > 0 or self.beyond_horizon_m > 0

    def __post_init__(self):
        if self.on_turn not in ON_TURN:
            raise ValueError(f"on_turn must be one of {', '.join(ON_TURN)}, got {self.on_turn!r}")
        # the heading turned is measured wrapped to [0, 180] (turned_since_turn_start): a larger
        # angle would never be reached and silently switch the option off
        if not 0 <= self.straight_after_deg < 180 or (self.straight_after_deg and self.on_turn != "opposite"):
            raise ValueError(f"straight_after_deg needs on_turn 'opposite' and an angle in (0, 180) degrees, got "
                             f"{self.straight_after_deg} with on_turn {self.on_turn!r}")
        if self.beyond_classes not in BEYOND_CLASSES:
            raise ValueError(f"beyond_classes must be one of {', '.join(BEYOND_CLASSES)}, got {self.beyond_classes!r}")


def _frame_geometry(p, q, valid):
    """(positions (F, 2), yaw (F,), valid mask) of a drive's frame poses."""
    return np.asarray(p)[:, :2], quat_to_yaw(np.asarray(q)), np.asarray(valid, bool)


def _nearest_same_way(pa, ya, geo_b, radius_m: float, cos_max: float, chunk: int = 512):
    """For each of A's frames (positions pa (Fa, 2), yaw ya): index of B's nearest valid frame
    within radius_m whose heading is within the window, and its distance (inf: none).  In
    chunks of A's frames, so memory stays ~chunk x Fb (21 drives of 10,000 frames would
    otherwise need 800 MB per pair)."""
    pb, yb, vb = geo_b
    nearest = np.zeros(len(pa), int)
    dist = np.full(len(pa), np.inf)
    for s in range(0, len(pa), chunk):
        d = np.linalg.norm(pa[s:s + chunk, None, :] - pb[None, :, :], axis=2)   # (chunk, Fb) metres
        same_way = np.cos(ya[s:s + chunk, None] - yb[None, :]) >= cos_max
        d = np.where(same_way & vb[None, :] & (d <= radius_m), d, np.inf)
        nearest[s:s + chunk] = d.argmin(axis=1)
        dist[s:s + chunk] = d[np.arange(len(d)), nearest[s:s + chunk]]
    return nearest, dist


def _track_at(tracks, t):
    """The drive's TrackLabels covering time t, or None."""
    for tr in tracks:
        if tr.t[0] <= t <= tr.t[-1]:
            return tr
    return None


def turned_since_turn_start(labels, yaw) -> np.ndarray:
    """(n,) degrees the heading has turned at each label since its run of own-turn labels
    (distance 0, same direction, consecutive in the list) began; 0 off the turn.  yaw: (n,)
    radians of the labels' frames."""
    out = np.zeros(len(labels))
    start = None
    for i, lab in enumerate(labels):
        on = lab["distance_m"] <= 0.0
        if on and (start is None or labels[start]["direction"] != lab["direction"]):
            start = i
        elif not on:
            start = None
        if on:
            out[i] = abs(np.degrees(np.angle(np.exp(1j * (yaw[i] - yaw[start])))))
    return out


def _beyond_horizon(lab, tracks, drive, p_f, max_distance: float, params: CrossDriveParams):
    """Turning directions absent at a frame whose own drive's next turn starts between
    max_distance + absent_margin_m and max_distance + beyond_horizon_m ahead: the truth lists a
    branch only from max_distance on, and the margin covers where the segmentation puts the
    turn's start against the truth's arc start.  Wrong where another branch lies within
    max_distance that no drive took (measured: docs/labels.md)."""
    if lab["direction"] != CLASSES[STRAIGHT]:
        return []
    track = _track_at(tracks, drive.frame_times[lab["frame"]])
    if track is None:
        return []
    nxt = next_turn_beyond(track, drive.frame_times[lab["frame"]], p_f, max_distance, params.beyond_horizon_m)
    if nxt is None or nxt[1] < max_distance + params.absent_margin_m:
        return []
    if params.beyond_classes == "turns":
        return [c for c in CLASSES if c != CLASSES[STRAIGHT]]
    return [CLASSES[nxt[0]]]


def complete_across_drives(drives, poses, results, by_drive, max_distance: float,
                           params: CrossDriveParams = CrossDriveParams()) -> tuple[int, int]:
    """Add `extra` (and, when asked, `absent`) entries to the label dicts in `results`
    (in place); returns (extra directions added, absent directions added).

    drives: DriveLog per drive; poses: (p, q, valid) frame poses per drive; results: per drive
    {"labels": [label dict with frame, direction, ...]}; by_drive: {drive index: [TrackLabels]}.
    """
    if not params.enabled:
        return 0, 0
    geo = [_frame_geometry(*pq) for pq in poses]
    by_frame = [{lab["frame"]: lab for lab in r["labels"]} for r in results]
    cos_max = np.cos(np.radians(params.heading_deg))
    added = absent_added = 0
    for a, res in enumerate(results):
        if not res["labels"]:
            continue
        frames = np.array([lab["frame"] for lab in res["labels"]])
        pa, ya = geo[a][0][frames], geo[a][1][frames]                        # (Fa, 2), (Fa,)
        best = [{} for _ in frames]                                           # direction -> (match m, entry)
        seen = [{lab["direction"]} for lab in res["labels"]]                  # directions taken here
        voters = np.ones(len(frames), int)                                    # drives with a label here
        for b in range(len(drives)):
            if b == a or not by_frame[b]:
                continue
            # only B's labelled frames can lend a direction: the nearest valid frame may be one of
            # B's unlabelled ones (its last 15 m, the end of its turn) while a labelled one lies
            # beside it within the radius
            labelled_b = np.zeros(len(geo[b][2]), bool)
            labelled_b[list(by_frame[b])] = True
            nearest, dist = _nearest_same_way(pa, ya, (geo[b][0], geo[b][1], geo[b][2] & labelled_b),
                                              params.radius_m, cos_max)
            for i in np.flatnonzero(np.isfinite(dist)):
                fb = int(nearest[i])
                other = by_frame[b].get(fb)
                if other is None:
                    continue
                seen[i].add(other["direction"])
                voters[i] += 1
                own = res["labels"][i]
                if other["direction"] == own["direction"] or own["distance_m"] <= 0.0:
                    continue  # (a frame already on its turn has committed: nothing else is open there)
                m = float(dist[i])
                if other["direction"] in best[i] and best[i][other["direction"]][0] <= m:
                    continue
                track = _track_at(by_drive.get(b, []), drives[b].frame_times[fb])
                if track is None:
                    continue
                f = int(frames[i])
                p_f, q_f = poses[a][0][f], poses[a][1][f]
                lab, _, _ = label_one(track, drives[a].camera, drives[b].frame_times[fb], p_f, q_f, max_distance)
                if lab is None or lab["direction"] != other["direction"]:
                    continue  # B's branch does not project into A's image (or B's label came from elsewhere)
                best[i][lab["direction"]] = (m, {"direction": lab["direction"], "u": lab["u"], "v": lab["v"],
                                                 "distance_m": lab["distance_m"], "from": results[b].get("name", drives[b].name),
                                                 "match_m": round(m, 3)})
        for i, found in enumerate(best):
            if found:
                res["labels"][i]["extra"] = [e for _, e in sorted(found.values(), key=lambda x: x[1]["direction"])]
                added += len(found)
        if params.absent_enabled:
            # a branch whose entry is just beyond one drive's horizon is just inside truth's: a
            # direction counts as taken here when it was taken anywhere in the next margin metres
            # (measured on the demo campus: 0.7 of the wrong absences were 13-15 m ahead; the 3 m
            # margin removes a third of all wrong ones, 22.8 -> 18.0 %)
            s_a = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pa, axis=0), axis=1))]   # (Fa,) travel, m
            ends = np.searchsorted(s_a, s_a + params.absent_margin_m, side="right")
            turned = turned_since_turn_start(res["labels"], ya)                   # (Fa,) degrees
            for i, lab in enumerate(res["labels"]):
                source = {}                                                    # absent direction -> source
                if lab["distance_m"] <= 0.0:   # on its own turn
                    if params.on_turn != "none":
                        late = 0 < params.straight_after_deg <= turned[i]
                        source = {c: "turn" for c in CLASSES if c != lab["direction"]
                                  and (params.on_turn == "all" or late or c != CLASSES[STRAIGHT])}
                else:
                    if params.beyond_horizon_m > 0:
                        source |= {c: "beyond" for c in _beyond_horizon(lab, by_drive.get(a, []), drives[a],
                                                                         poses[a][0][lab["frame"]], max_distance, params)}
                    if params.consensus_min_drives and voters[i] >= params.consensus_min_drives:
                        taken = set().union(*seen[i:ends[i]])
                        source |= {c: "consensus" for c in CLASSES if c not in taken}
                taken_here = {lab["direction"], *(e["direction"] for e in lab.get("extra", []))}
                missing = [c for c in CLASSES if c in source and c not in taken_here]
                if missing:
                    lab["absent"] = missing
                    lab["absent_source"] = {c: source[c] for c in missing}  # in memory only: the label report
                    absent_added += len(missing)
    return added, absent_added
