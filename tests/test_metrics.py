"""The evaluation tables on hand-computed cases."""
import numpy as np
import pytest

from runtime.decode import Affordance
from train.metrics import CompleteAffordanceScore, StandardViewScore

CLASSES = ("straight", "left", "right")


def pred(exists, u=(0, 0, 0), v=(0, 0, 0), d=(0, 0, 0)):
    return [Affordance(c, e, 0.95 if e else 0.1, float(uu), float(vv), (0, 0), float(dd))
            for c, e, uu, vv, dd in zip(CLASSES, exists, u, v, d)]


def test_complete_affordance_counts():
    s = CompleteAffordanceScore(CLASSES, stride=16)
    t1 = {"affordances": [{"direction": "straight", "visible": True, "u": 300, "v": 120, "distance_m": 15},
                          {"direction": "left", "visible": True, "u": 100, "v": 150, "distance_m": 8}]}
    s.add(t1, pred([True, True, False], u=(316, 132, 0), v=(120, 166, 0), d=(14, 10, 0)))  # all right
    t2 = {"affordances": [{"direction": "right", "visible": True, "u": 500, "v": 150, "distance_m": 5}]}
    s.add(t2, pred([True, False, False]))  # straight FP, right FN
    t3 = {"affordances": [{"direction": "left", "visible": False}]}
    s.add(t3, pred([False, True, False]))  # left not scored: right + straight TN
    t = s.table()
    assert t["frames"] == 3
    assert t["direction_accuracy"] == pytest.approx(6 / 8)
    assert t["image_accuracy"] == pytest.approx(2 / 3)
    assert t["classes"]["straight"]["precision"] == pytest.approx(0.5)
    assert t["classes"]["right"]["recall"] == 0.0
    assert t["turning_recall"] == pytest.approx(1 / 2)
    assert t["classes"]["left"]["u"] == pytest.approx(2.0) and t["classes"]["left"]["v"] == pytest.approx(1.0)
    assert t["distance_l1_m"] == pytest.approx(1.5)


def test_standard_view_confusion():
    s = StandardViewScore(CLASSES, stride=16)
    entry = {"u": 112, "v": 100, "distance_m": 5.0}
    s.add(1, np.array([0.1, 2.0, 0.3]), pred([False, True, False], u=(0, 128, 0), v=(0, 100, 0), d=(0, 4, 0)), entry)
    s.add(1, np.array([3.0, 2.0, 0.3]), pred([True, False, False]), entry)
    t = s.table()
    assert t["confusion"][1] == [1, 1, 0]
    assert t["top1_accuracy"] == 0.5 and t["multilabel_accuracy"] == 0.5
    assert t["u"] == pytest.approx(1.0) and t["distance_l1_m"] == pytest.approx(1.0)


def test_demonstrated_and_inferred_classes_are_scored_apart():
    from train.metrics import demonstration_table_markdown

    s = CompleteAffordanceScore(CLASSES, stride=16)
    both = {"action": "left", "affordances": [
        {"direction": "straight", "visible": True, "u": 300, "v": 120, "distance_m": 15},
        {"direction": "left", "visible": True, "u": 100, "v": 150, "distance_m": 8}]}
    s.add(both, pred([False, True, True]))   # left demonstrated: found; straight missed; right FP
    s.add(dict(both, action="straight"), pred([True, False, False]))  # straight found; left missed
    b = s.table()["by_demonstration"]
    assert b["left"]["demonstrated_recall"] == 1.0 and b["left"]["demonstrated_n"] == 1
    assert b["left"]["other_recall"] == 0.0 and b["left"]["other_positives"] == 1
    assert b["straight"]["demonstrated_recall"] == 1.0 and b["straight"]["other_recall"] == 0.0
    assert b["right"]["other_n"] == 2 and b["right"]["other_precision"] == 0.0
    assert b["right"]["other_accuracy"] == 0.5
    md = demonstration_table_markdown(s.table(), "t")
    assert "| left | 1 / 100.0 | 1 / 1 |" in md
