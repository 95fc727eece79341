"""Label quality against a drive's truth.jsonl (evaluation only; truth never shapes labels).

Per class of the inferred direction: how often it agrees with truth's `action` (the direction
the run itself took there), the attention-centre pixel error against truth's entry for that
direction, and the distance error.  Frames whose truth has no visible entry for the labelled
direction count in agreement but not in the pixel and distance errors.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from .actions import CLASSES

CELL_PX = 16.0  # one grid cell of the attention map: the target for the attention centre


def labelable(truth_row) -> bool:
    """Could any label match this frame: truth's action has a visible entry (so the action's
    arc or straight point projects into the image)?  At the end of a drive (where the road
    ahead is unknown or ends) and near the end of a turn (the rest of the arc is beside or
    under the camera) it has none."""
    act = truth_row.get("action")
    return any(a.get("direction") == act and a.get("visible", True) and "u" in a
               for a in truth_row.get("affordances", []))


def compare(labels, truth, n_frames):
    """Per-frame comparison rows for one drive: dicts with direction, action, px_err, dist_err,
    labelable; plus one row with direction None for every unlabelled frame."""
    rows = []
    done = {lab["frame"] for lab in labels}
    for f in range(n_frames):
        if f not in done:
            rows.append({"direction": None, "action": truth[f].get("action"), "px_err": None,
                         "dist_err": None, "labelable": labelable(truth[f])})
    for lab in labels:
        tr = truth[lab["frame"]]
        entry = next((a for a in tr.get("affordances", [])
                      if a.get("direction") == lab["direction"] and a.get("visible", True) and "u" in a), None)
        px = dd = None
        if entry is not None:
            px = float(np.hypot(lab["u"] - entry["u"], lab["v"] - entry["v"]))
            dd = float(abs(lab["distance_m"] - entry["distance_m"]))
        rows.append({"direction": lab["direction"], "action": tr.get("action"), "px_err": px, "dist_err": dd,
                     "labelable": labelable(tr)})
    return rows


def summarise(rows, n_frames_total=None):
    """Overall and per-class numbers from comparison rows of any number of drives."""
    everything = rows
    rows = [r for r in rows if r["direction"] is not None]
    def stats(rs):
        agree = [r["direction"] == r["action"] for r in rs if r["action"] in CLASSES]
        px = np.array([r["px_err"] for r in rs if r["px_err"] is not None])
        dd = np.array([r["dist_err"] for r in rs if r["dist_err"] is not None])
        return {
            "labelled": len(rs),
            "agreement": float(np.mean(agree)) if agree else float("nan"),
            "with_truth_entry": int(len(px)),
            "within_cell": float(np.mean(px <= CELL_PX)) if len(px) else float("nan"),
            "px_median": float(np.median(px)) if len(px) else float("nan"),
            "px_p90": float(np.percentile(px, 90)) if len(px) else float("nan"),
            "dist_median": float(np.median(dd)) if len(dd) else float("nan"),
            "dist_p90": float(np.percentile(dd, 90)) if len(dd) else float("nan"),
        }

    by = defaultdict(list)
    for r in rows:
        by[r["direction"]].append(r)
    confusion = {a: {d: 0 for d in CLASSES} for a in CLASSES}
    for r in rows:
        if r["action"] in CLASSES:
            confusion[r["action"]][r["direction"]] += 1
    out = {"all": stats(rows), "per_class": {c: stats(by[c]) for c in CLASSES if by[c]},
           "confusion_truth_action_to_label": confusion}
    n_all = len(everything)
    can = [r for r in everything if r["labelable"]]
    out["all"]["frames"] = n_all
    out["all"]["labelled_fraction"] = len(rows) / n_all if n_all else float("nan")
    out["all"]["labelable_frames"] = len(can)
    out["all"]["labelled_of_labelable"] = (sum(r["direction"] is not None for r in can) / len(can)
                                           if can else float("nan"))
    return out


def format_summary(s) -> list:
    lines = []
    a = s["all"]
    lines.append(f"label quality vs truth: {a['labelled']}/{a['frames']} frames labelled ({100 * a['labelled_fraction']:.1f}%; "
                 f"{100 * a['labelled_of_labelable']:.1f}% of the {a['labelable_frames']} frames whose truth action "
                 f"is visible)")
    head = f"  {'class':9s} {'frames':>7s} {'agree':>7s} {'px med':>7s} {'px p90':>7s} {'<=16px':>7s} {'dist med':>9s} {'dist p90':>9s}"
    lines.append(head)
    for name, st in [*s["per_class"].items(), ("all", a)]:
        lines.append(f"  {name:9s} {st['labelled']:7d} {100 * st['agreement']:6.1f}% {st['px_median']:7.1f} "
                     f"{st['px_p90']:7.1f} {100 * st['within_cell']:6.1f}% {st['dist_median']:8.2f}m {st['dist_p90']:8.2f}m")
    conf = s["confusion_truth_action_to_label"]
    lines.append("  truth action -> label: " + "; ".join(
        f"{act}: " + " ".join(f"{d}={conf[act][d]}" for d in CLASSES) for act in CLASSES))
    return lines


def extras_quality(labels, truth) -> dict:
    """How good the cross-drive extras (train/labels/crossdrive.py) of one drive are against its
    truth: per extra, is its direction among truth's affordances of that frame (precision), and
    how far its centre is from truth's entry (pixels).  Returns lists to pool across drives."""
    present, px = [], []
    for lab in labels:
        tr = truth[lab["frame"]]
        for e in lab.get("extra", []):
            entry = next((a for a in tr.get("affordances", []) if a.get("direction") == e["direction"]), None)
            present.append(entry is not None)
            if entry is not None and entry.get("visible", True) and "u" in entry:
                px.append(float(np.hypot(e["u"] - entry["u"], e["v"] - entry["v"])))
    return {"present": present, "px": px}


def summarise_extras(parts) -> dict:
    present = [x for p in parts for x in p["present"]]
    px = np.array([x for p in parts for x in p["px"]])
    return {"extras": len(present), "in_truth": float(np.mean(present)) if present else float("nan"),
            "px_median": float(np.median(px)) if len(px) else float("nan"),
            "within_cell": float(np.mean(px <= CELL_PX)) if len(px) else float("nan")}


ABSENT_SOURCES = ("turn", "consensus", "beyond", "unseen")  # crossdrive.py; partial.unseen_turn_absences


def absent_quality(labels, truth) -> dict:
    """How right the absent directions (train/labels/crossdrive.py) of one drive are: per
    (frame, direction), whether truth has a visible entry of it there (a wrong negative).
    Split by where the absence came from (ABSENT_SOURCES), as complete_across_drives recorded it
    in `absent_source`; labels without that record count as "turn" on their own turn, else
    "consensus" (the only sources before the beyond-horizon one)."""
    wrong = {s: [] for s in ABSENT_SOURCES}
    for lab in labels:
        names = {a.get("direction") for a in truth[lab["frame"]].get("affordances", []) if a.get("visible", True)}
        by_source = lab.get("absent_source", {})
        for a in lab.get("absent", []):
            source = by_source[a] if a in by_source else ("turn" if lab["distance_m"] <= 0.0 else "consensus")
            wrong[source].append(a in names)
    return wrong


def summarise_absent(parts) -> dict:
    out = {}
    for source in ABSENT_SOURCES:
        w = [x for p in parts for x in p[source]]
        out[source] = {"absent": len(w), "wrong": float(np.mean(w)) if w else float("nan")}
    return out
