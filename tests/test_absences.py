"""Frames known only by their absences (`tracenet label --absent-unseen-turn`, absences.jsonl):
collected where the robot is on its own turn and the turn is out of view, written and read back
with checks, and drawn by the view sampler as "A" views (-1 for the absent directions, nothing
else) only when asked, without changing the default batches."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from runtime.camera import yaw_to_quat
from train.dataset import AbsenceExample, Example, ViewSampler
from train.labels import scripted as S
from train.labels.labelset import LabelFileError, check_against_drives, read_absences, read_labels, write_labels
from train.labels.partial import _window_end, label_drive, unseen_turn_absences
from train.model.config import CLASSES
from train.views import PartialLabel

from .test_labels_partial import CAM, polyline_track

STRAIGHT, LEFT, RIGHT = (CLASSES.index(c) for c in ("straight", "left", "right"))


def test_frames_late_in_the_own_turn_are_collected_and_get_their_absences():
    # a tight left turn: near its end the rest of the arc is under / beside the camera
    route = S.build_route((("straight", 4.0), ("left", 3.0, 90.0), ("straight", 30.0)))
    tl, hd = polyline_track(route)
    idx = np.arange(0, 100)   # the first 25 m: the turn and the road after it
    q = yaw_to_quat(hd[idx])
    unseen = []
    labels, reasons = label_drive([tl], CAM, tl.t[idx], tl.p[idx], q, np.ones(len(idx), bool), 15.0, unseen)
    assert unseen and len(unseen) == reasons["turn not visible"]
    labelled = {lab["frame"] for lab in labels}
    for e in unseen:
        assert e["frame"] not in labelled and e["turn"] == "left"
        assert tl.cls[idx[e["frame"]]] == LEFT          # the frame's own sample is on the turn
    # the collected frames are the end of the turn: after its labelled on-turn frames
    on_turn = [lab["frame"] for lab in labels if lab["direction"] == "left" and lab["distance_m"] == 0.0]
    assert min(e["frame"] for e in unseen) > min(on_turn)
    rows = unseen_turn_absences(unseen)
    assert all(r["absent"] == ["straight", "right"] for r in rows)
    # without the list nothing changes
    assert label_drive([tl], CAM, tl.t[idx], tl.p[idx], q, np.ones(len(idx), bool), 15.0) == (labels, reasons)


def test_a_turn_the_drive_takes_next_is_never_absent():
    # an S-curve: late in the left arc the right turn 3 m on is inside the 15 m horizon, so the
    # drive itself shows it drivable from there: only straight is absent at those frames
    route = S.build_route((("straight", 4.0), ("left", 3.0, 90.0), ("straight", 3.0), ("right", 3.0, 90.0),
                           ("straight", 30.0)))
    tl, hd = polyline_track(route)
    idx = np.arange(0, 120)
    unseen = []
    label_drive([tl], CAM, tl.t[idx], tl.p[idx], yaw_to_quat(hd[idx]), np.ones(len(idx), bool), 15.0, unseen)
    rows = unseen_turn_absences(unseen)
    assert rows
    for r in rows:
        f = int(np.searchsorted(tl.t, tl.t[idx][r["frame"]]))
        end, _ = _window_end(tl.p, f, tl.p[idx][r["frame"]], 15.0)
        turns_taken = {CLASSES[c] for c in tl.cls[f:end if end is not None else len(tl.t)]} - {"straight"}
        assert not set(r["absent"]) & turns_taken, (r, turns_taken)
    assert any(r["turn"] == "left" and r["absent"] == ["straight"] for r in rows)   # the case happens


def test_a_turn_out_of_view_ahead_is_not_collected():
    # on a straight road with a turn ahead whose arc is hidden the frame is not on the turn: a
    # frame that has not begun its turn is not known to lack straight
    route = S.build_route((("straight", 4.0), ("left", 3.0, 90.0), ("straight", 30.0)))
    tl, hd = polyline_track(route)
    # looking backwards (heading + pi) nothing ahead projects: "turn not visible", off the turn
    idx = np.arange(0, 8)
    unseen = []
    _, reasons = label_drive([tl], CAM, tl.t[idx], tl.p[idx], yaw_to_quat(hd[idx] + np.pi),
                             np.ones(len(idx), bool), 15.0, unseen)
    assert reasons["turn not visible"] == len(idx) and unseen == []


def absence(frame, turn="left", absent=("straight", "right")):
    return {"frame": frame, "t": frame / 10, "image": f"images/{frame:06d}.jpg", "turn": turn, "absent": list(absent)}


def lab(frame):
    return {"frame": frame, "t": frame / 10, "image": f"images/{frame:06d}.jpg", "direction": "left",
            "u": 100.0, "v": 120.0, "distance_m": 0.0, "state": 2}


def test_absences_round_trip_beside_the_labels(tmp_path):
    drives = [{"name": "a", "drive": str(tmp_path / "a"), "frames": 20, "labels": [lab(1)],
               "absences": [absence(2), absence(3)]},
              {"name": "b", "drive": str(tmp_path / "b"), "frames": 20, "labels": [lab(4)], "absences": []},
              {"name": "c", "drive": str(tmp_path / "c"), "frames": 20, "labels": [lab(5)]}]
    index_path = write_labels(tmp_path / "out", "0", {}, 0, drives)
    index = json.loads(index_path.read_text())
    assert index["drives"][0]["absences"] == "a/absences.jsonl" and index["drives"][0]["absence_frames"] == 2
    assert index["drives"][1]["absence_frames"] == 0 and "absences" not in index["drives"][2]
    got = read_absences(index_path)
    assert [len(rows) for _, rows in got] == [2, 0, 0]
    assert got[0][1][1] == absence(3)
    assert [len(rows) for _, rows in read_labels(index_path)] == [1, 1, 1]   # labels unchanged


def test_relabelling_without_absences_removes_the_earlier_file(tmp_path):
    with_a = [{"name": "a", "drive": str(tmp_path / "a"), "frames": 20, "labels": [lab(1)],
               "absences": [absence(2)]}]
    write_labels(tmp_path / "out", "0", {}, 0, with_a)
    assert (tmp_path / "out" / "a" / "absences.jsonl").is_file()
    without = [{k: v for k, v in with_a[0].items() if k != "absences"}]
    index_path = write_labels(tmp_path / "out", "0", {}, 0, without)
    assert not (tmp_path / "out" / "a" / "absences.jsonl").exists()
    assert [len(rows) for _, rows in read_absences(index_path)] == [0]


@pytest.mark.parametrize("row, message", [
    ({"frame": 2, "t": 0.2, "turn": "straight", "absent": ["left"]}, "'turn' must be one of left, right"),
    ({"frame": 2, "t": 0.2, "turn": "left", "absent": ["left"]}, "'absent' must list"),
    ({"frame": 2, "t": 0.2, "turn": "left", "absent": []}, "'absent' must list"),
    ({"frame": 2, "t": 0.2, "turn": "left"}, "missing key 'absent'"),
    ({"frame": -1, "t": 0.2, "turn": "left", "absent": ["right"]}, "'frame' must be"),
    ({"frame": 2, "t": float("nan"), "turn": "left", "absent": ["right"]}, "'t' must be"),
])
def test_bad_absence_rows_name_file_and_line(tmp_path, row, message):
    index_path = write_labels(tmp_path / "out", "0", {}, 0, [{"name": "a", "drive": str(tmp_path / "a"), "frames": 9,
                                                             "labels": [lab(1)], "absences": [absence(1)]}])
    path = tmp_path / "out" / "a" / "absences.jsonl"
    path.write_text(path.read_text() + json.dumps(row) + "\n")
    with pytest.raises(LabelFileError, match=f"absences.jsonl:2: {message}"):
        read_absences(index_path)


@pytest.mark.parametrize("content, message", [
    ("not json\n", "absences.jsonl:1: invalid JSON"),
    ('{"t": 0.2}\n', "absences.jsonl:1: missing key 'frame'"),
    (None, "absences.jsonl: missing labels file"),
])
def test_a_damaged_absences_file_fails_the_drive_check_by_name(tmp_path, content, message):
    # the trainer runs check_against_drives with or without --absence-views
    index_path = write_labels(tmp_path / "out", "0", {}, 0, [{"name": "a", "drive": str(tmp_path / "a"), "frames": 9,
                                                             "labels": [lab(1)], "absences": [absence(2)]}])
    drive = type("Drive", (), {"root": tmp_path / "a", "frame_paths": [f"images/{i:06d}.jpg" for i in range(9)],
                               "__len__": lambda self: 9})()
    check_against_drives(index_path, [drive])            # the file as written passes
    path = tmp_path / "out" / "a" / "absences.jsonl"
    if content is None:
        path.unlink()
    else:
        path.write_text(content)
    with pytest.raises(LabelFileError, match=message):
        check_against_drives(index_path, [drive])


@pytest.mark.parametrize("name", ["labels.jsonl", "absences.jsonl"])
def test_a_label_file_cut_short_at_a_line_break_fails_the_drive_check(tmp_path, name):
    index_path = write_labels(tmp_path / "out", "0", {}, 0, [{"name": "a", "drive": str(tmp_path / "a"), "frames": 9,
                                                             "labels": [lab(1), lab(3)],
                                                             "absences": [absence(2), absence(4)]}])
    drive = type("Drive", (), {"root": tmp_path / "a", "frame_paths": [f"images/{i:06d}.jpg" for i in range(9)],
                               "__len__": lambda self: 9})()
    check_against_drives(index_path, [drive])
    path = tmp_path / "out" / "a" / name
    path.write_text(path.read_text().splitlines(keepends=True)[0])     # one valid row of two
    with pytest.raises(LabelFileError, match=f"{name}: 1 rows, the index counted 2"):
        check_against_drives(index_path, [drive])


@pytest.mark.parametrize("key, value", [("labelled", "x"), ("absence_frames", 1.5), ("labelled", True)])
def test_an_index_count_that_is_not_a_number_names_the_index(tmp_path, key, value):
    index_path = write_labels(tmp_path / "out", "0", {}, 0, [{"name": "a", "drive": str(tmp_path / "a"), "frames": 9,
                                                             "labels": [lab(1)], "absences": [absence(2)]}])
    drive = type("Drive", (), {"root": tmp_path / "a", "frame_paths": [f"images/{i:06d}.jpg" for i in range(9)],
                               "__len__": lambda self: 9})()
    index = json.loads(index_path.read_text())
    index["drives"][0][key] = value
    index_path.write_text(json.dumps(index))
    with pytest.raises(LabelFileError, match=f"labels-index.json: .*'{key}' must be a whole number"):
        check_against_drives(index_path, [drive])


class Store:
    drives = [SimpleNamespace(truth=None)]

    def image(self, d, f):
        img = np.zeros((314, 628, 3), np.uint8)
        img[:, : 628 // 2] = 200     # left half bright: where a crop lies shows in its pixels
        return img


def sampler(absence_views, absences=(AbsenceExample(0, 7, (STRAIGHT, RIGHT)),)):
    examples = [Example(0, i, PartialLabel(c, 314.0, 200.0, 15.0 if c == STRAIGHT else 0.0)) for i, c in
                enumerate((STRAIGHT, LEFT, RIGHT))]
    return ViewSampler(Store(), examples, zone_negatives=(16, (7.5, 7.5), 16.0), frame_stats=True,
                       absences=absences, absence_views=absence_views)


def test_no_absence_views_means_the_same_batches():
    x0, t0, k0 = sampler(0.0).batch(np.random.default_rng(3), 12)
    x1, t1, k1 = sampler(0.0, absences=()).batch(np.random.default_rng(3), 12)
    assert k0 == k1 and "A" not in k0 and np.array_equal(x0.numpy(), x1.numpy())
    assert all(np.array_equal(t0[k].numpy(), t1[k].numpy()) for k in t0)


def test_absence_views_carry_their_negatives_only_and_follow_the_mirror():
    x, t, kinds = sampler(0.5).batch(np.random.default_rng(0), 200)
    a = np.flatnonzero(np.array(kinds) == "A")
    assert 70 < len(a) < 130          # about half of the 200 views
    ml = t["ml"].numpy()[a]
    # absent straight and right; mirrored: straight and left; never a positive, never the turn
    plain = (ml == [-1, 0, -1]).all(axis=1)
    mirrored = (ml == [-1, -1, 0]).all(axis=1)
    assert (plain | mirrored).all() and 0.3 < plain.mean() < 0.7
    assert (t["top1"].numpy()[a] == -1).all() and (t["dist_mask"].numpy()[a] == 0).all()
    assert (t["out_cls"].numpy()[a] == -1).all() and t["frame_stats"].shape[0] == x.shape[0] == 200
    # crops anywhere: the view's brightness (the frame's bright left half, or the mirror's right
    # half) varies from view to view
    assert x.numpy()[a].mean(axis=(1, 2, 3)).std() > 0.1


def test_an_absence_view_mirrors_its_pixels_with_its_classes():
    # the frame's left half is bright: a crop's brightness says where it lies in the frame the
    # sampler cut it from, so a mirrored class list must come with mirrored pixels
    s, rng = sampler(0.5), np.random.default_rng(1)
    kinds = set()
    for _ in range(40):
        pixels, view, _, _ = s._absence_view(rng)
        mirrored = view.targets["ml"].tolist() == [-1, -1, 0]
        assert mirrored or view.targets["ml"].tolist() == [-1, 0, -1]
        cols = np.arange(view.x0, view.x0 + view.size)
        bright = (cols >= 628 - 628 // 2) if mirrored else (cols < 628 // 2)
        assert pixels.mean() == pytest.approx(200 * bright.mean(), abs=0.5)
        kinds.add(mirrored)
    assert kinds == {True, False}


class SmallStore:
    drives = [SimpleNamespace(truth=None)]

    def image(self, d, f):
        return np.zeros((100, 160, 3), np.uint8)


def test_the_absence_share_holds_when_negative_views_do_not_fit():
    # N views only; the straight frame's 30x100 zone leaves no 48-pixel crop outside it, so a
    # third of the labelled draws fail and draw again: the retry must not be a second chance
    # for an absence view (that would give 0.2 / (1 - 0.8 / 3) = 27 % instead of 20 %)
    examples = [Example(0, 0, PartialLabel(STRAIGHT, 80.0, 50.0, 15.0)),
                Example(0, 1, PartialLabel(LEFT, 20.0, 50.0, 0.0)),
                Example(0, 2, PartialLabel(RIGHT, 20.0, 50.0, 0.0))]
    s = ViewSampler(SmallStore(), examples, view_size=48, kinds=("N",), zone_hw=(30, 100),
                    absences=(AbsenceExample(0, 3, (STRAIGHT, RIGHT)),), absence_views=0.2)
    _, _, kinds = s.batch(np.random.default_rng(0), 3000)
    share = kinds.count("A") / len(kinds)
    assert 0.17 < share < 0.23, share


def test_absence_views_must_be_a_probability():
    with pytest.raises(ValueError, match="absence_views"):
        sampler(1.0)
