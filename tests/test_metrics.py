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
    assert t["classes"]["left"]["u"] == 1 and t["classes"]["left"]["distance_l1_m"] == pytest.approx(1.0)
    assert np.isnan(t["classes"]["right"]["u"])   # no right view: Table 1's per-class columns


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


def test_errors_are_binned_by_distance_to_where_the_truth_switches():
    from train.metrics import switch_table_markdown, truth_switch_distance

    # left is listed on frames 4..7 of a drive 0.5 m per frame: switches at 1.75 m and 3.75 m
    rows = [{"affordances": [{"direction": "straight", "visible": True, "u": 1, "v": 1, "distance_m": 15}]
             + ([{"direction": "left", "visible": True, "u": 1, "v": 1, "distance_m": 9}] if 4 <= i <= 7 else [])}
            for i in range(20)]
    travel = np.arange(20) * 0.5
    sw = truth_switch_distance(travel, rows, CLASSES)
    assert np.isinf(sw[:, 0]).all() and np.isinf(sw[:, 2]).all()        # straight / right never switch
    assert sw[3, 1] == pytest.approx(0.25) and sw[5, 1] == pytest.approx(0.75)
    assert sw[19, 1] == pytest.approx(9.5 - 3.75) and sw[0, 1] == pytest.approx(1.75)
    s = CompleteAffordanceScore(CLASSES, stride=16)
    s.add(rows[3], pred([True, True, False]), sw[3])       # left FP 0.25 m before the switch
    s.add(rows[19], pred([True, True, False]), sw[19])     # left FP 5.75 m from any switch
    s.add(rows[0], pred([True, False, False]), sw[0])      # all right, left 1.75 m from the switch
    t = s.table()["by_truth_switch"]
    assert [r["entries"] for r in t] == [1, 1, 0, 0, 7]    # the never-switching classes land in the last bin
    assert t[0]["fp"] == 1 and t[0]["accuracy"] == 0.0 and t[1]["accuracy"] == 1.0
    assert t[-1]["fp"] == 1 and t[-1]["accuracy"] == pytest.approx(6 / 7)
    assert t[0]["accuracy_from_here_on"] == pytest.approx(7 / 9) and t[1]["accuracy_from_here_on"] == pytest.approx(7 / 8)
    assert "| 0–1 | 1 | 0.0 | 1 | 0 |" in switch_table_markdown(s.table(), "t")
    assert "by_truth_switch" not in CompleteAffordanceScore(CLASSES, 16).table()   # no poses given: no table


def test_grid_offsets_count_whole_cells_as_the_paper_does():
    """The paper's offset is 'of predicted grid to the ground truth grid': a centre inside the
    predicted cell is 0, one just past its edge is 1 (as pixels / stride they would be 0.09 and 0.53)."""
    from train.metrics import grid_offset

    # a cell centre at 327.5 (stride 16, offset 7.5) covers 319.5 .. 335.5
    assert grid_offset(327.5, 326.0, 16) == 0 and grid_offset(327.5, 335.4, 16) == 0
    assert grid_offset(327.5, 335.6, 16) == 1 and grid_offset(327.5, 319.4, 16) == 1
    assert grid_offset(327.5, 300.0, 16) == 2
    s = CompleteAffordanceScore(CLASSES, stride=16)
    row = {"action": "left", "affordances": [
        {"direction": "straight", "visible": True, "u": 326.0, "v": 120.0, "distance_m": 15},
        {"direction": "left", "visible": True, "u": 100.0, "v": 190.0, "distance_m": 8}]}
    s.add(row, pred([True, True, False], u=(327.5, 135.5, 0), v=(119.5, 183.5, 0), d=(15, 6, 0)))
    t = s.table()
    assert t["classes"]["straight"]["u"] == 0 and t["classes"]["straight"]["v"] == 0
    assert t["classes"]["left"]["u"] == 2 and t["classes"]["left"]["v"] == 0   # 35.5 px: two cells
    assert t["u_px"] == pytest.approx((1.5 + 35.5) / 16 / 2)
    # the paper's test-data definition: the demonstrated action only
    assert t["demonstrated"] == {"u": 2.0, "v": 0.0, "distance_l1_m": 2.0, "n": 1}


def test_a_frame_with_nothing_scored_is_not_an_image():
    s = CompleteAffordanceScore(CLASSES, stride=16)
    s.add({"affordances": [{"direction": "straight", "visible": True, "u": 1, "v": 1, "distance_m": 15}]},
          pred([False, False, False]))  # straight missed: a wrong image
    hidden = [{"direction": c, "visible": False} for c in CLASSES]
    s.add({"affordances": hidden}, pred([True, True, True]))  # every entry invisible: nothing to score
    t = s.table()
    assert t["frames"] == 1 and t["image_accuracy"] == 0.0


def test_standard_view_multilabel_confusion_is_the_papers_table_2():
    s = StandardViewScore(CLASSES, stride=16)
    entry = {"u": 112, "v": 100, "distance_m": 5.0}
    top = np.array([0.0, 1.0, 0.0])
    s.add(1, top, pred([True, True, False]), entry)     # a left view calling straight and left
    s.add(1, top, pred([False, True, False]), entry)    # a left view calling left
    s.add(2, top, pred([False, True, True]), entry)     # a right view calling left and right
    t = s.table()
    assert t["multilabel_confusion"] == [[0, 0, 0], [1, 2, 0], [0, 1, 1]]
    left = t["classes"]["left"]
    assert left["ml_recall_row"] == [0.5, 1.0, 0.0]               # of the 2 left views
    assert left["ml_precision_col"] == [0.0, 2 / 3, 1 / 3]        # of the 3 views calling left
    from train.metrics import standard_table_markdown
    assert "| left | 50.0 / 100.0 | 100.0 / 66.7 | 0.0 / 0.0 |" in standard_table_markdown(t, "t")
