"""Labels completed across drives (train/labels/crossdrive.py): a branch another drive took at the
same place, projected into this drive's frames."""
from types import SimpleNamespace

import numpy as np
import pytest

from runtime.camera import yaw_to_quat
from train.labels import scripted as S
from train.labels.crossdrive import CrossDriveParams, complete_across_drives
from train.labels.partial import TrackLabels, label_drive, label_one
from train.labels.labelset import LabelFileError, read_drive_labels, write_labels

CAM = S.small_camera()
MAX_D = 15.0


def drive(name, segments, start=(0.0, 0.0), heading=0.0, step=0.25):
    """A drive whose frames sit on its own track samples: (drive stand-in, poses, track)."""
    route = S.build_route(segments, start=start, heading=heading)
    idx = np.arange(0, len(route.xy), int(round(step / route.step)))
    p = np.concatenate([route.xy[idx], np.zeros((len(idx), 1))], axis=1)
    t = np.arange(len(idx)) * step / 1.5
    track = TrackLabels(t, p, route.cls[idx].astype(int), route.cls[idx].astype(int))
    q = yaw_to_quat(route.heading[idx])
    return SimpleNamespace(name=name, camera=CAM, frame_times=t), (p, q, np.ones(len(t), bool)), track


def complete(*drives, params=CrossDriveParams()):
    logs, poses, tracks = zip(*drives)
    results = [{"labels": label_drive([tr], CAM, d.frame_times, *pq, MAX_D)[0]} for d, pq, tr in drives]
    n, _ = complete_across_drives(list(logs), list(poses), results, {i: [tr] for i, tr in enumerate(tracks)},
                                  MAX_D, params)
    return n, [r["labels"] for r in results]


CONSENSUS = CrossDriveParams(consensus_min_drives=3)


STRAIGHT = (("straight", 45.0),)
LEFT_AT_8 = (("straight", 8.0), ("left", 6.0, 90.0), ("straight", 30.0))


def test_a_branch_another_drive_took_becomes_an_extra_located_where_it_is():
    a, b = drive("a", STRAIGHT), drive("b", LEFT_AT_8)
    n, (la, lb) = complete(a, b)
    first = la[0]
    assert first["direction"] == "straight" and [e["direction"] for e in first["extra"]] == ["left"]
    e = first["extra"][0]
    # exactly b's own future projected into a's camera at a's pose
    want, _, _ = label_one(b[2], CAM, b[0].frame_times[0], a[1][0][0], a[1][1][0], MAX_D)
    assert (e["u"], e["v"], e["distance_m"]) == pytest.approx((want["u"], want["v"], want["distance_m"]))
    assert e["u"] < CAM.K[0, 2] and e["from"] == "b" and e["match_m"] == pytest.approx(0.0)
    # and b, before its turn, learns that straight goes on
    assert [x["direction"] for x in lb[0]["extra"]] == ["straight"]
    assert n == sum(len(lab.get("extra", [])) for lab in la + lb)


def test_no_extra_where_the_drives_have_parted_or_agree_or_one_is_already_turning():
    a, b = drive("a", STRAIGHT), drive("b", LEFT_AT_8)
    _, (la, lb) = complete(a, b)
    x_of = {lab["frame"]: a[1][0][lab["frame"], 0] for lab in la}
    past = [lab for lab in la if x_of[lab["frame"]] > 12.0]  # b left a's road at x = 8 (+ the arc's start)
    assert past and not any(lab.get("extra") for lab in past)
    on_turn = [lab for lab in lb if lab["distance_m"] == 0.0]
    assert on_turn and not any(lab.get("extra") for lab in on_turn)
    n, _ = complete(a, drive("a2", STRAIGHT, start=(0.0, 0.3)))  # same road, same action: nothing new
    assert n == 0


def test_drives_another_way_never_lend_their_branches():
    # c crosses a's road northwards at x = 10 and turns right there: at the crossing it is where a
    # is, its turn would even project into a's image, but it is heading 90 degrees off
    a = drive("a", STRAIGHT)
    c = drive("c", (("straight", 20.0), ("right", 6.0, 90.0), ("straight", 10.0)), start=(10.0, -20.0),
              heading=np.pi / 2)
    n, (la, _) = complete(a, c)
    assert n == 0
    n, (la, _) = complete(a, c, params=CrossDriveParams(heading_deg=180.0))  # the heading test is what stops it
    assert n > 0 and any(e["from"] == "c" for lab in la for e in lab.get("extra", []))
    # and drives on a's road the other way: e turns left at x = 8 heading west
    e = drive("e", (("straight", 12.0), ("left", 6.0, 90.0), ("straight", 20.0)), start=(20.0, 0.0), heading=np.pi)
    assert complete(a, e)[0] == 0
    assert complete(a, drive("b", LEFT_AT_8), params=CrossDriveParams(enabled=False))[0] == 0


def test_extras_go_through_the_label_files_and_are_checked(tmp_path):
    a, b = drive("a", STRAIGHT), drive("b", LEFT_AT_8)
    _, (la, _) = complete(a, b)
    for lab in la:
        lab["image"] = f"images/{lab['frame']:06d}.png"
    index = write_labels(tmp_path, "test", {}, 0, [{"name": "a", "drive": tmp_path, "frames": len(a[0].frame_times),
                                                     "labels": la}])
    rows = read_drive_labels(index.parent / "a" / "labels.jsonl")
    assert rows[0]["extra"][0]["direction"] == "left" and "extra" not in rows[-1]
    bad = (index.parent / "a" / "labels.jsonl").read_text().replace('"extra": [{"direction": "left"',
                                                                    '"extra": [{"direction": "straight"', 1)
    (tmp_path / "bad.jsonl").write_text(bad)
    with pytest.raises(LabelFileError, match=r"bad.jsonl:1: extra\[0\]: 'direction'"):
        read_drive_labels(tmp_path / "bad.jsonl")


def test_an_unlabelled_frame_of_the_other_drive_does_not_hide_a_labelled_one_beside_it():
    # b's frames at a's even positions have no label (a drive's last 15 m, the end of its turn):
    # the match must be b's nearest *labelled* frame, 0.25 m on, not the unlabelled one at 0 m
    a, b = drive("a", STRAIGHT), drive("b", LEFT_AT_8)
    logs, poses, tracks = zip(a, b)
    results = [{"labels": label_drive([tr], CAM, d.frame_times, *pq, MAX_D)[0]} for d, pq, tr in (a, b)]
    results[1]["labels"] = [lab for lab in results[1]["labels"] if lab["frame"] % 2]
    complete_across_drives(list(logs), list(poses), results, {0: [a[2]], 1: [b[2]]}, MAX_D, CrossDriveParams())
    first = results[0]["labels"][0]
    assert first["frame"] == 0 and [e["direction"] for e in first.get("extra", [])] == ["left"]
    assert first["extra"][0]["match_m"] == pytest.approx(0.25, abs=0.01)


def test_nearest_match_is_the_same_in_chunks():
    from train.labels.crossdrive import _frame_geometry, _nearest_same_way

    a, b = drive("a", STRAIGHT), drive("b", LEFT_AT_8)
    pa, ya, _ = _frame_geometry(*a[1])
    geo_b = _frame_geometry(*b[1])
    whole = _nearest_same_way(pa, ya, geo_b, 1.5, np.cos(np.radians(20.0)), chunk=10 ** 6)
    small = _nearest_same_way(pa, ya, geo_b, 1.5, np.cos(np.radians(20.0)), chunk=7)
    assert np.isfinite(whole[1]).sum() > 10
    assert np.array_equal(whole[1], small[1]) and np.array_equal(whole[0][np.isfinite(whole[1])],
                                                                 small[0][np.isfinite(small[1])])


def test_overlay_picks_include_frames_completed_across_drives():
    from train.labels.figures import pick_frames

    labels = [{"frame": f, "direction": ("straight", "left", "right")[f % 3]} for f in range(60)]
    plain = pick_frames(labels, 6)
    assert len(plain) == 6 and not any("extra" in lab for lab in plain)
    for lab in labels[40:50]:
        lab["extra"] = [{"direction": "left", "u": 1.0, "v": 1.0, "distance_m": 5.0}]
    picked = pick_frames(labels, 6)
    assert len(picked) == 6 and 1 <= sum("extra" in lab for lab in picked) <= 2
    assert [lab["frame"] for lab in picked] == sorted(lab["frame"] for lab in picked)


# --- absent directions (CrossDriveParams.on_turn, .consensus_min_drives) ---------------------

def test_absent_names_what_no_drive_took_once_enough_drives_passed():
    a, a2, b = drive("a", STRAIGHT), drive("a2", STRAIGHT, start=(0.0, 0.3)), drive("b", LEFT_AT_8)
    _, (la, _, _) = complete(a, a2, b, params=CONSENSUS)
    assert la[0]["absent"] == ["right"]          # three drives passed: straight and left taken, right by none
    x_of = {lab["frame"]: a[1][0][lab["frame"], 0] for lab in la}
    past = [lab for lab in la if x_of[lab["frame"]] > 14.0]
    assert past and all("absent" not in lab for lab in past)   # b has gone: only a and a2 pass there
    # two drives are not enough, and the guard is what decides
    _, (la2, _) = complete(a, b, params=CONSENSUS)
    assert "absent" not in la2[0]
    _, (la3, _) = complete(a, b, params=CrossDriveParams(consensus_min_drives=2))
    assert la3[0]["absent"] == ["right"]
    _, (la4, _, _) = complete(a, a2, b)          # off by default
    assert not any("absent" in lab for lab in la4)


def test_a_frame_on_its_own_turn_has_the_other_directions_absent_even_alone():
    b = drive("b", LEFT_AT_8)
    for mode, want in (("opposite", ["right"]), ("all", ["straight", "right"])):
        _, (lb,) = complete(b, params=CrossDriveParams(on_turn=mode))
        on_turn = [lab for lab in lb if lab["distance_m"] == 0.0]
        assert on_turn and all(lab["absent"] == want for lab in on_turn), mode
        assert all("absent" not in lab for lab in lb if lab["distance_m"] > 0.0)
    assert not any("absent" in lab for lab in complete(b)[1][0])
    with pytest.raises(ValueError, match="on_turn must be one of"):
        CrossDriveParams(on_turn="left")


def test_straight_is_absent_on_the_own_turn_only_once_the_heading_has_turned_far_enough():
    from runtime.camera import quat_to_yaw
    from train.labels.crossdrive import turned_since_turn_start

    b = drive("b", LEFT_AT_8)
    _, (lb,) = complete(b, params=CrossDriveParams(on_turn="opposite", straight_after_deg=40.0))
    yaw = quat_to_yaw(b[1][1][[lab["frame"] for lab in lb]])
    turned = turned_since_turn_start(lb, yaw)
    on_turn = [(lab, t) for lab, t in zip(lb, turned) if lab["distance_m"] == 0.0]
    early = [lab for lab, t in on_turn if t < 40.0]
    late = [lab for lab, t in on_turn if t >= 40.0]
    assert early and late and max(turned) > 60.0       # the 90-degree arc, as far as labels reach
    assert all(lab["absent"] == ["right"] for lab in early)
    assert all(lab["absent"] == ["straight", "right"] for lab in late)
    assert all(t == 0.0 for lab, t in zip(lb, turned) if lab["distance_m"] > 0.0)
    with pytest.raises(ValueError, match="straight_after_deg needs on_turn 'opposite'"):
        CrossDriveParams(on_turn="all", straight_after_deg=30.0)
    # the turned heading is wrapped to [0, 180]: 200 degrees would never be reached
    for deg in (180.0, 200.0, -5.0):
        with pytest.raises(ValueError, match=r"an angle in \(0, 180\) degrees"):
            CrossDriveParams(on_turn="opposite", straight_after_deg=deg)


def test_a_branch_just_beyond_the_horizon_is_not_called_absent():
    # b turns left at x = 20; a and a2 go straight on.  Where b's own label is still straight (the
    # turn is beyond its horizon), left is "not taken" at the matched frame itself, but b takes it
    # within the next metres: the margin keeps it unknown
    late_left = (("straight", 20.0), ("left", 6.0, 90.0), ("straight", 30.0))
    a, a2, b = drive("a", (("straight", 60.0),)), drive("a2", (("straight", 60.0),), start=(0.0, 0.3)), \
        drive("b", late_left)
    x = a[1][0][:, 0]

    def left_absent_before_extra(margin):
        _, (la, _, _) = complete(a, a2, b, params=CrossDriveParams(consensus_min_drives=3, absent_margin_m=margin))
        first = min(x[lab["frame"]] for lab in la if any(e["direction"] == "left" for e in lab.get("extra", [])))
        return [x[lab["frame"]] for lab in la if "left" in lab.get("absent", []) and first - 3.0 < x[lab["frame"]] < first]

    assert left_absent_before_extra(0.0)          # without the margin the horizon's edge is called absent
    assert not left_absent_before_extra(3.0)


LEFT_AT_40 = (("straight", 40.0), ("left", 6.0, 90.0), ("straight", 30.0))


def test_a_turn_just_beyond_the_horizon_is_absent_until_the_truth_would_list_it():
    from train.labels.actions import CLASSES
    from train.labels.partial import next_turn_beyond
    from train.labels.quality import absent_quality

    b = drive("b", LEFT_AT_40)
    x = b[1][0][:, 0]
    # the helper: the turn at x = 40 seen from x = 20 is 20 m ahead; within the horizon it is None
    f20 = int(np.argmin(abs(x - 20.0)))
    cls, dist = next_turn_beyond(b[2], b[0].frame_times[f20], b[1][0][f20], MAX_D, 10.0)
    assert CLASSES[cls] == "left" and dist == pytest.approx(20.0, abs=0.3)
    assert next_turn_beyond(b[2], b[0].frame_times[f20], b[1][0][f20], MAX_D, 4.0) is None   # 20 > 15 + 4
    f30 = int(np.argmin(abs(x - 30.0)))
    assert next_turn_beyond(b[2], b[0].frame_times[f30], b[1][0][f30], MAX_D, 10.0) is None  # inside: a label

    beyond = CrossDriveParams(beyond_horizon_m=10.0)       # 15 + 3 (margin) .. 15 + 10 m
    _, (lb,) = complete(b, params=beyond)
    got = {round(float(x[lab["frame"]]), 2): lab.get("absent") for lab in lb}
    assert all(v == ["left"] for k, v in got.items() if 15.3 <= k <= 21.7)
    assert all(v is None for k, v in got.items() if k < 14.7 or k > 22.3)    # too far, or in the margin / a label
    n_abs = sum(v is not None for v in got.values())
    _, (lb2,) = complete(b, params=CrossDriveParams(beyond_horizon_m=10.0, beyond_classes="turns"))
    assert {tuple(lab["absent"]) for lab in lb2 if "absent" in lab} == {("left", "right")}
    assert not any("absent" in lab for lab in complete(b)[1][0])   # off by default
    # a drive that turns right nearer (x = 30) lends b an extra right there: right is then not absent
    c = drive("c", (("straight", 30.0), ("right", 6.0, 90.0), ("straight", 30.0)), start=(0.0, 0.3))
    _, (lb3, _) = complete(b, c, params=CrossDriveParams(beyond_horizon_m=10.0, beyond_classes="turns"))
    lent = [lab for lab in lb3 if "absent" in lab and any(e["direction"] == "right" for e in lab.get("extra", []))]
    assert lent and all(lab["absent"] == ["left"] for lab in lent)
    # the label report counts them under their own source
    truth = [{"affordances": []} for _ in x]
    q = absent_quality(lb, truth)
    assert len(q["beyond"]) == n_abs > 0 and not any(q["beyond"]) and not q["turn"] and not q["consensus"]
    with pytest.raises(ValueError, match="beyond_classes must be one of"):
        CrossDriveParams(beyond_classes="left")


def test_absent_goes_through_the_label_files_and_is_checked(tmp_path):
    a, a2, b = drive("a", STRAIGHT), drive("a2", STRAIGHT, start=(0.0, 0.3)), drive("b", LEFT_AT_8)
    _, (la, _, _) = complete(a, a2, b, params=CONSENSUS)
    for lab in la:
        lab["image"] = f"images/{lab['frame']:06d}.png"
    index = write_labels(tmp_path, "test", {}, 0, [{"name": "a", "drive": tmp_path, "frames": len(a[0].frame_times),
                                                     "labels": la}])
    rows = read_drive_labels(index.parent / "a" / "labels.jsonl")
    assert rows[0]["absent"] == ["right"] and rows[0]["extra"][0]["direction"] == "left"
    text = (index.parent / "a" / "labels.jsonl").read_text()
    for bad_absent in ('["left"]', '["straight"]', '["right", "right"]', '["up"]'):  # an extra's, its own, twice, unknown
        (tmp_path / "bad.jsonl").write_text(text.replace('"absent": ["right"]', f'"absent": {bad_absent}', 1))
        with pytest.raises(LabelFileError, match=r"bad.jsonl:1: 'absent'"):
            read_drive_labels(tmp_path / "bad.jsonl")


def test_overlay_prints_the_absent_directions():
    from train.labels.figures import draw_frame

    lab = {"direction": "right", "u": 400.0, "v": 200.0, "distance_m": 0.0}
    plain = draw_frame(np.full((314, 628, 3), 90, np.uint8), np.zeros((0, 2)), [], dict(lab))
    marked = draw_frame(np.full((314, 628, 3), 90, np.uint8), np.zeros((0, 2)), [], dict(lab, absent=["left"]))
    differs = np.argwhere((plain != marked).any(axis=2))
    assert len(differs) > 50 and differs[:, 0].min() > 314 - 30   # a line of text at the bottom, nothing else
