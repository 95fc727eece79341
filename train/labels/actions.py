"""HMM states -> driving actions, by each state's mean angular speed (sign and magnitude).

A state whose mean |feature| is below `straight_below` is straight; above it, a positive mean
(counter-clockwise yaw, REP-103) is left and a negative one right.  When the HDP-HMM finds more
than one state on a side (the paper's 5-state result: weakly-left / weakly-right turn-in and
turn-out stages besides the full turns), the weaker ones are reported as such and folded onto
the same class: they are transition stages of the turn, not visually distinct classes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CLASSES = ("straight", "left", "right")
STRAIGHT, LEFT, RIGHT = 0, 1, 2
DEFAULT_STRAIGHT_BELOW = {"angular_speed": 0.05, "curvature": 0.025}  # rad/s, 1/m


@dataclass
class StateInfo:
    state: int
    mean: float
    std: float
    count: int  # reference nodes in the state
    cls: int  # index into CLASSES
    stage: str  # "straight", "left", "weakly-left (turn-in/out)", ...


def classify_states(values, z, straight_below: float):
    """StateInfo per used state, sorted by mean (rightmost first); and the class per state id."""
    values, z = np.asarray(values, dtype=float), np.asarray(z)
    infos = []
    for k in np.unique(z):
        v = values[z == k]
        m = float(np.mean(v))
        cls = STRAIGHT if abs(m) < straight_below else (LEFT if m > 0 else RIGHT)
        infos.append(StateInfo(int(k), m, float(np.std(v)), int(len(v)), cls, CLASSES[cls]))
    for side in (LEFT, RIGHT):
        same = sorted((s for s in infos if s.cls == side), key=lambda s: -abs(s.mean))
        for s in same[1:]:  # all but the strongest on a side are turn-in / turn-out stages
            s.stage = f"weakly-{CLASSES[side]} (turn-in/out)"
    infos.sort(key=lambda s: s.mean)
    cls_of = {s.state: s.cls for s in infos}
    return infos, cls_of


def describe(infos, unit: str) -> list:
    """Lines that report the segmentation (the 5-state result and its folding, say)."""
    n_turn_stages = sum(1 for s in infos if s.stage.startswith("weakly"))
    lines = [f"{len(infos)} HMM states" + (f" ({n_turn_stages} turn-in/out stages folded onto their turns)"
                                           if n_turn_stages else "")]
    total = sum(s.count for s in infos)
    for s in infos:
        lines.append(f"  state {s.state:2d}: mean {s.mean:+.3f} {unit} (sd {s.std:.3f}), "
                     f"{100.0 * s.count / total:5.1f}% of the reference -> {s.stage}"
                     + ("" if s.stage == CLASSES[s.cls] else f" => {CLASSES[s.cls]}"))
    return lines
