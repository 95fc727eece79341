"""The paper's evaluation tables, computed from decoded predictions and truth.jsonl rows.

Complete affordances (the paper's Tables 5 and 6, YQ21 and YQ-South): for each frame and each
class, the truth says whether the direction is drivable (visible entries only: no camera could
show an invisible one, so a class whose only truth entry is invisible is left out of scoring for
that frame) and the prediction says whether it exists.  Direction-level accuracy counts (frame,
class) pairs; image-level accuracy counts frames whose every scored class is right (a frame with
no scored class is not counted).  Attention offsets and distance L1 are taken on correctly
predicted positive classes; the offsets are the paper's "offset of predicted grid to the ground
truth grid": whole cells between the predicted cell and the cell holding the truth's centre
(`grid_offset`; a centre in the right cell is 0).  Also given: the same offsets as pixels /
stride (`u_px`, `v_px`: earlier stops reported these, up to 0.5 cell more, 0.25 on average, for
a hit in the right row or column), and u / v / distance on the demonstrated action only, the
paper's definition for its test data.

Standard view (Tables 1, 2): one 224 view per frame centred on the demonstrated action's
attention centre; top-1 confusion against the action, multi-label p / r / acc against the
view's single class, u / v / distance per class, and the multi-label confusion (Table 2).
"""
from __future__ import annotations

import numpy as np


def _mean(xs) -> float:
    return float(np.mean(xs)) if len(xs) else float("nan")


def grid_offset(pred_px: float, truth_px: float, stride: int) -> int:
    """Whole cells from the predicted cell to the cell holding truth_px, along one axis.
    pred_px is the predicted cell's centre (runtime.decode gives exactly that), so the truth's
    cell is the one whose centre is nearest: a cell covers its centre +- stride / 2."""
    return int(abs(np.floor((truth_px - pred_px) / stride + 0.5)))


def truth_sets(row: dict, classes):
    """(positive mask (K,), scored mask (K,), per-class truth entry or None)."""
    k = len(classes)
    pos, scored, entry = np.zeros(k, bool), np.ones(k, bool), [None] * k
    for a in row.get("affordances", []):
        if a["direction"] not in classes:
            continue
        c = classes.index(a["direction"])
        if a.get("visible", True):
            pos[c], entry[c] = True, a
        else:
            scored[c] = False
    return pos, scored, entry


SWITCH_BINS_M = (1.0, 2.0, 3.0, 5.0)  # edges of the "distance to where truth switches" table


def truth_switch_distance(travel_m, rows, classes) -> np.ndarray:
    """(F, K) metres of travel from each frame to the nearest place where that class switches
    between a scored positive (a visible truth entry) and not; inf for a class that never does.
    (An invisible entry is not scored, so for this table it is the same as no entry.)

    travel_m (F,): cumulative distance along the drive at every frame; rows: every frame's truth.
    The truth's cut-offs (a turn listed once its arc starts within 15 m, unlisted once the node is
    passed) are sharp lines a camera sees only as a gradual change: errors that close to a switch
    are about where the line is drawn, not whether the branch is seen."""
    travel = np.asarray(travel_m, float)
    pos = np.array([truth_sets(r, classes)[0] for r in rows], bool).reshape(len(rows), len(classes))
    out = np.full(pos.shape, np.inf)
    for k in range(pos.shape[1]):
        flips = np.flatnonzero(pos[1:, k] != pos[:-1, k])
        if not len(flips):
            continue
        at = 0.5 * (travel[flips] + travel[flips + 1])                    # (B,) switch positions, sorted
        j = np.clip(np.searchsorted(at, travel), 1, len(at))               # nearest switch on either side
        out[:, k] = np.minimum(np.abs(travel - at[j - 1]), np.abs(at[np.minimum(j, len(at) - 1)] - travel))
    return out


def switch_bin(metres: float) -> int:
    """Index into SWITCH_BINS_M's bins: [0, 1), [1, 2), [2, 3), [3, 5), [5, inf)."""
    return int(np.searchsorted(SWITCH_BINS_M, metres, side="right"))


class CompleteAffordanceScore:
    """Accumulates frames; `table()` gives per-class p / r / acc, direction- and image-level accuracy."""

    def __init__(self, classes, stride: int):
        self.classes, self.stride = tuple(classes), stride
        k = len(self.classes)
        self.tp, self.fp, self.fn, self.tn = (np.zeros(k, int) for _ in range(4))
        self.du, self.dv, self.dd = ([[] for _ in range(k)] for _ in range(3))
        self.du_px, self.dv_px = [], []
        self.demo_uvd = []  # (u, v, distance) error on the frame's demonstrated action
        self.frames = self.frames_right = 0
        # (class, demonstrated?) -> [tp, fp, fn, tn]: "demonstrated" = the class is the frame's
        # truth action (what a trajectory can label); the rest is what the net must infer.
        self.split = np.zeros((k, 2, 4), int)
        # distance to where the truth switches (truth_switch_distance) -> [tp, fp, fn, tn]
        self.by_switch = np.zeros((len(SWITCH_BINS_M) + 1, 4), int)

    def add(self, row: dict, predictions, switch_m=None) -> None:
        """predictions: list of runtime.decode.Affordance in self.classes order; switch_m (K,):
        this frame's row of truth_switch_distance, when the drive's poses are known."""
        pos, scored, entry = truth_sets(row, self.classes)
        pred = np.array([p.exists for p in predictions], bool)
        action = row.get("action")
        for c in np.nonzero(scored)[0]:
            cell = 0 if pos[c] and pred[c] else 2 if pos[c] else 1 if pred[c] else 3
            self.split[c, int(self.classes[c] == action), cell] += 1
            if switch_m is not None:
                self.by_switch[switch_bin(switch_m[c]), cell] += 1
            if pos[c] and pred[c]:
                self.tp[c] += 1
                t, p = entry[c], predictions[c]
                self.du[c].append(grid_offset(p.u, t["u"], self.stride))
                self.dv[c].append(grid_offset(p.v, t["v"], self.stride))
                self.dd[c].append(abs(p.distance_m - t["distance_m"]))
                self.du_px.append(abs(p.u - t["u"]) / self.stride)
                self.dv_px.append(abs(p.v - t["v"]) / self.stride)
                if self.classes[c] == action:
                    self.demo_uvd.append((self.du[c][-1], self.dv[c][-1], self.dd[c][-1]))
            elif pos[c]:
                self.fn[c] += 1
            elif pred[c]:
                self.fp[c] += 1
            else:
                self.tn[c] += 1
        if scored.any():  # a frame whose every entry is invisible says nothing about the image
            self.frames += 1
            self.frames_right += int(np.all(pred[scored] == pos[scored]))

    def table(self) -> dict:
        def ratio(a, b):
            return float(a) / float(b) if b else float("nan")

        rows = {}
        for c, name in enumerate(self.classes):
            n = self.tp[c] + self.fp[c] + self.fn[c] + self.tn[c]
            rows[name] = {
                "precision": ratio(self.tp[c], self.tp[c] + self.fp[c]),
                "recall": ratio(self.tp[c], self.tp[c] + self.fn[c]),
                "accuracy": ratio(self.tp[c] + self.tn[c], n),
                "u": _mean(self.du[c]),
                "v": _mean(self.dv[c]),
                "distance_l1_m": _mean(self.dd[c]),
                "positives": int(self.tp[c] + self.fn[c]),
            }
        right = int((self.tp + self.tn).sum())
        total = int((self.tp + self.fp + self.fn + self.tn).sum())
        all_u = [x for c in self.du for x in c]
        all_v = [x for c in self.dv for x in c]
        all_d = [x for c in self.dd for x in c]
        turning = [c for c, n in enumerate(self.classes) if n != "straight"]
        turn_tp, turn_pos = self.tp[turning].sum(), (self.tp[turning] + self.fn[turning]).sum()
        return {
            "classes": rows,
            "direction_accuracy": ratio(right, total),
            "image_accuracy": ratio(self.frames_right, self.frames),
            "turning_recall": ratio(turn_tp, turn_pos),
            "u": _mean(all_u),
            "v": _mean(all_v),
            "distance_l1_m": _mean(all_d),
            "u_px": _mean(self.du_px),
            "v_px": _mean(self.dv_px),
            "demonstrated": {"u": _mean([x[0] for x in self.demo_uvd]), "v": _mean([x[1] for x in self.demo_uvd]),
                             "distance_l1_m": _mean([x[2] for x in self.demo_uvd]), "n": len(self.demo_uvd)},
            "frames": self.frames,
            "by_demonstration": self._split_table(ratio),
            **({"by_truth_switch": self._switch_table(ratio)} if self.by_switch.any() else {}),
        }

    def _switch_table(self, ratio) -> list:
        """Per distance bin: entries, accuracy, FP, FN; and the accuracy of everything at least
        that far from a switch (what the score is once the truth's cut-off lines are given room)."""
        edges = (0.0, *SWITCH_BINS_M, float("inf"))
        out = []
        for b, (tp, fp, fn, tn) in enumerate(self.by_switch):
            far = self.by_switch[b:].sum(axis=0)
            out.append({"from_m": edges[b], "to_m": edges[b + 1], "entries": int(tp + fp + fn + tn),
                        "accuracy": ratio(tp + tn, tp + fp + fn + tn), "fp": int(fp), "fn": int(fn),
                        "accuracy_from_here_on": ratio(far[0] + far[3], far.sum())})
        return out

    def _split_table(self, ratio) -> dict:
        """Per class: recall where it was the demonstrated action; p / r / acc where it was not."""
        out = {}
        for c, name in enumerate(self.classes):
            (dtp, _, dfn, _), (otp, ofp, ofn, otn) = self.split[c, 1], self.split[c, 0]
            out[name] = {"demonstrated_recall": ratio(dtp, dtp + dfn), "demonstrated_n": int(self.split[c, 1].sum()),
                         "other_precision": ratio(otp, otp + ofp), "other_recall": ratio(otp, otp + ofn),
                         "other_accuracy": ratio(otp + otn, self.split[c, 0].sum()),
                         "other_n": int(self.split[c, 0].sum()), "other_positives": int(otp + ofn)}
        return out


def demonstration_table_markdown(t: dict, title: str) -> str:
    """Where the errors are: the class the drive demonstrated (a trajectory labels it) vs the rest."""
    lines = [f"**{title}**", "", "| class | demonstrated: frames / recall % | not demonstrated: frames / present "
             "| p % | r % | acc % |", "|---|---|---|---|---|---|"]
    for name, r in t["by_demonstration"].items():
        lines.append(f"| {name} | {r['demonstrated_n']} / {100 * r['demonstrated_recall']:.1f} | {r['other_n']} / "
                     f"{r['other_positives']} | {100 * r['other_precision']:.1f} | {100 * r['other_recall']:.1f} | "
                     f"{100 * r['other_accuracy']:.1f} |")
    return "\n".join(lines) + "\n"


def switch_table_markdown(t: dict, title: str) -> str:
    """Errors by how far (metres of travel) the frame is from where the truth's listing switches."""
    lines = [f"**{title}**", "", "| metres from a switch | entries | acc % | FP | FN | acc % of entries this far or farther |",
             "|---|---|---|---|---|---|"]
    for r in t["by_truth_switch"]:
        span = f"{r['from_m']:g}–{r['to_m']:g}" if np.isfinite(r["to_m"]) else f"≥ {r['from_m']:g} (or never)"
        lines.append(f"| {span} | {r['entries']} | {100 * r['accuracy']:.1f} | {r['fp']} | {r['fn']} | "
                     f"{100 * r['accuracy_from_here_on']:.1f} |")
    return "\n".join(lines) + "\n"


def complete_table_markdown(t: dict, title: str, paper: dict | None = None) -> str:
    """Markdown like the paper's Tables 5 / 6 (percentages, grid offsets, metres)."""
    lines = [f"**{title}**", "", "| | p % | r % | acc % | u | v | distance m |", "|---|---|---|---|---|---|---|"]
    for name, r in t["classes"].items():
        lines.append(f"| {name} | {100 * r['precision']:.1f} | {100 * r['recall']:.1f} | {100 * r['accuracy']:.1f} "
                     f"| {r['u']:.2f} | {r['v']:.2f} | {r['distance_l1_m']:.2f} |")
    lines.append(f"| **accuracy** (direction / image) | | | {100 * t['direction_accuracy']:.1f} / "
                 f"{100 * t['image_accuracy']:.1f} | {t['u']:.2f} | {t['v']:.2f} | {t['distance_l1_m']:.2f} |")
    if t.get("demonstrated", {}).get("n"):
        d = t["demonstrated"]
        lines.append(f"| demonstrated action only ({d['n']} hits; the paper's definition for test data) | | | | "
                     f"{d['u']:.2f} | {d['v']:.2f} | {d['distance_l1_m']:.2f} |")
    if paper:
        lines.append(f"| paper | | | {paper['direction']:.1f} / {paper['image']:.1f} | {paper['u']:.2f} | "
                     f"{paper['v']:.2f} | {paper['distance']:.2f} |")
    return "\n".join(lines) + "\n"


class StandardViewScore:
    """Top-1 confusion (truth action × predicted class) and multi-label p / r / acc on standard views."""

    def __init__(self, classes, stride: int):
        self.classes, self.stride = tuple(classes), stride
        k = len(self.classes)
        self.confusion = np.zeros((k, k), int)
        self.ml = np.zeros((k, 4), int)  # tp fp fn tn per class
        self.ml_confusion = np.zeros((k, k), int)  # [view's class, class predicted present]: paper Table 2
        self.du, self.dv, self.dd = [], [], []
        self.hit_class = []  # the view's class, per entry of du / dv / dd (Table 1's per-class columns)
        self.ml_right = self.n = 0

    def add(self, truth_class: int, top1_logits, predictions, truth_entry) -> None:
        """One view: its single truth class, top-1 logits (K,), decoded predictions (view coordinates),
        and the truth entry with u / v already in view coordinates and distance_m."""
        self.confusion[truth_class, int(np.argmax(top1_logits))] += 1
        pred = np.array([p.exists for p in predictions], bool)
        pos = np.zeros(len(self.classes), bool)
        pos[truth_class] = True
        for c in range(len(self.classes)):
            self.ml[c, 0 if pos[c] and pred[c] else 1 if pred[c] else 2 if pos[c] else 3] += 1
        self.ml_confusion[truth_class] += pred
        if pred[truth_class]:
            p = predictions[truth_class]
            self.du.append(grid_offset(p.u, truth_entry["u"], self.stride))
            self.dv.append(grid_offset(p.v, truth_entry["v"], self.stride))
            self.dd.append(abs(p.distance_m - truth_entry["distance_m"]))
            self.hit_class.append(truth_class)
        self.ml_right += int(np.all(pred == pos))
        self.n += 1

    def table(self) -> dict:
        conf = self.confusion / np.maximum(self.confusion.sum(axis=1, keepdims=True), 1)
        rows = {}
        for c, name in enumerate(self.classes):
            tp, fp, fn, tn = self.ml[c]
            rows[name] = {"top1_row": [float(x) for x in conf[c]],
                          "precision": tp / (tp + fp) if tp + fp else float("nan"),
                          "recall": tp / (tp + fn) if tp + fn else float("nan"),
                          "accuracy": (tp + tn) / max(self.ml[c].sum(), 1)}
        m = self.ml_confusion.astype(float)
        views_of = np.maximum(self.confusion.sum(axis=1, keepdims=True), 1)   # views per truth class
        for c, name in enumerate(self.classes):
            # paper Table 2: of the views of class c, the share that called each class present
            # (recall matrix); of the views that called class c present, the share of each truth class
            rows[name]["ml_recall_row"] = [float(x) for x in (m / views_of)[c]]
            rows[name]["ml_precision_col"] = [float(x) for x in m[:, c] / max(m[:, c].sum(), 1)]
            mine = [i for i, k in enumerate(self.hit_class) if k == c]
            rows[name].update(u=_mean([self.du[i] for i in mine]), v=_mean([self.dv[i] for i in mine]),
                              distance_l1_m=_mean([self.dd[i] for i in mine]))
        return {"classes": rows, "top1_accuracy": float(np.trace(self.confusion) / max(self.n, 1)),
                "multilabel_accuracy": self.ml_right / max(self.n, 1), "u": _mean(self.du), "v": _mean(self.dv),
                "distance_l1_m": _mean(self.dd), "confusion": self.confusion.tolist(),
                "multilabel_confusion": self.ml_confusion.tolist(), "views": self.n}


def standard_table_markdown(t: dict, title: str) -> str:
    names = list(t["classes"])
    head = " | ".join(f"top-1 {n[0]}" for n in names)
    lines = [f"**{title}**", "", f"| truth | {head} | p % | r % | acc % | u | v | distance m |",
             "|---" * (len(names) + 7) + "|"]
    for name, r in t["classes"].items():
        cells = " | ".join(f"{100 * x:.1f}" for x in r["top1_row"])
        lines.append(f"| {name} | {cells} | {100 * r['precision']:.1f} | {100 * r['recall']:.1f} | {100 * r['accuracy']:.1f} "
                     f"| {r['u']:.2f} | {r['v']:.2f} | {r['distance_l1_m']:.2f} |")
    lines.append(f"| **accuracy** | top-1 {100 * t['top1_accuracy']:.1f} | multi-label {100 * t['multilabel_accuracy']:.1f} "
                 f"| u {t['u']:.2f} | v {t['v']:.2f} | distance {t['distance_l1_m']:.2f} m |")
    # the paper's Table 2: multi-label calls by the view's class (recall) and by the call (precision)
    heads = " | ".join(f"{n} called" for n in names)
    lines += ["", "Multi-label confusion (paper Table 2): recall % (share of the truth class's views that call each "
              "class present) / precision % (share of the views calling that class that are of the truth class)", "",
              f"| truth | {heads} |", "|---" * (len(names) + 1) + "|"]
    for name, r in t["classes"].items():
        precision = [t["classes"][n]["ml_precision_col"][names.index(name)] for n in names]
        cells = " | ".join(f"{100 * a:.1f} / {100 * b:.1f}" for a, b in zip(r["ml_recall_row"], precision))
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"
