"""Partial labels from a drive's own segmented future (train/labels/partial.py)."""
import numpy as np
import pytest

from runtime.camera import yaw_to_quat
from train.labels import scripted as S
from train.labels.features import FeatureParams, drive_tracks
from train.labels.partial import TrackLabels, label_drive, label_one

CAM = S.small_camera()


def polyline_track(route: S.Route, step=0.25):
    """A TrackLabels straight from a route's centre line, classes from the route itself."""
    idx = np.arange(0, len(route.xy), int(round(step / route.step)))
    p = np.concatenate([route.xy[idx], np.zeros((len(idx), 1))], axis=1)
    t = np.arange(len(idx)) * step / 1.5  # 1.5 m/s
    return TrackLabels(t, p, route.cls[idx].astype(int), route.cls[idx].astype(int) + 10), route.heading[idx]


def at(track, heading, i):
    return track.t[i], track.p[i], yaw_to_quat(heading[i])


def test_straight_road_labels_the_point_at_max_distance():
    tl, hd = polyline_track(S.build_route((("straight", 40.0),)))
    lab, reason, _ = label_one(tl, CAM, *at(tl, hd, 0), 15.0)
    assert reason is None and lab["direction"] == "straight"
    assert lab["distance_m"] == pytest.approx(15.0, abs=1e-6)
    uv, ok = CAM.project_world(np.array([[15.0, 0.0, 0.0]]), np.zeros(3), yaw_to_quat(0.0))
    assert ok[0] and lab["u"] == pytest.approx(uv[0, 0], abs=0.01) and lab["v"] == pytest.approx(uv[0, 1], abs=0.01)
    assert lab["state"] == 10


def test_turn_ahead_then_on_the_turn():
    route = S.build_route((("straight", 8.0), ("left", 6.0, 90.0), ("straight", 30.0)))
    tl, hd = polyline_track(route)
    lab, _, detail = label_one(tl, CAM, *at(tl, hd, 0), 15.0)
    assert lab["direction"] == "left" and lab["state"] == 11
    assert lab["u"] < CAM.K[0, 2]  # left of the image centre
    assert 8.0 < lab["distance_m"] < 15.0
    used = detail["used"]
    assert np.all(tl.cls[used] == 1)
    uv, ok = CAM.project_world(tl.p[used], tl.p[0], yaw_to_quat(0.0))
    assert ok.all() and np.allclose([lab["u"], lab["v"]], uv.mean(axis=0))
    on = int(10.0 / 0.25)  # 2 m into the arc
    lab, _, _ = label_one(tl, CAM, *at(tl, hd, on), 15.0)
    assert lab["direction"] == "left" and lab["distance_m"] == 0.0


def test_the_nearest_turn_wins():
    route = S.build_route((("straight", 4.0), ("right", 5.0, 45.0), ("straight", 3.0), ("left", 5.0, 90.0),
                           ("straight", 20.0)))
    tl, hd = polyline_track(route)
    lab, _, _ = label_one(tl, CAM, *at(tl, hd, 0), 15.0)
    assert lab["direction"] == "right"


def test_turn_beyond_max_distance_is_straight():
    route = S.build_route((("straight", 20.0), ("left", 6.0, 90.0), ("straight", 20.0)))
    tl, hd = polyline_track(route)
    assert label_one(tl, CAM, *at(tl, hd, 0), 15.0)[0]["direction"] == "straight"
    assert label_one(tl, CAM, *at(tl, hd, 0), 25.0)[0]["direction"] == "left"


def test_end_of_the_drive_and_invisible_turns_stay_unlabelled():
    tl, hd = polyline_track(S.build_route((("straight", 10.0),)))
    assert label_one(tl, CAM, *at(tl, hd, 0), 15.0)[:2] == (None, "short horizon")
    # a turn inside the short horizon is still a label
    tl, hd = polyline_track(S.build_route((("straight", 4.0), ("left", 5.0, 90.0))))
    assert label_one(tl, CAM, *at(tl, hd, 0), 15.0)[0]["direction"] == "left"
    # at the end of a tight turn the rest of the arc is under / beside the camera
    tl, hd = polyline_track(S.build_route((("straight", 4.0), ("left", 3.0, 90.0), ("straight", 30.0))))
    i = int((4.0 + 3.0 * np.pi / 2 - 0.5) / 0.25)
    assert label_one(tl, CAM, *at(tl, hd, i), 15.0)[:2] == (None, "turn not visible")


def test_label_drive_counts_frames_it_cannot_label():
    tl, hd = polyline_track(S.build_route((("straight", 60.0),)))
    a = TrackLabels(tl.t[:100], tl.p[:100], tl.cls[:100], tl.state[:100])
    b = TrackLabels(tl.t[120:], tl.p[120:], tl.cls[120:], tl.state[120:])
    times = np.array([tl.t[5], tl.t[110], tl.t[125], tl.t[-1] + 5.0, tl.t[-1] + 1.0])
    p = np.interp(times, tl.t, tl.p[:, 0])
    frame_p = np.stack([p, 0 * p, 0 * p], axis=1)
    q = yaw_to_quat(np.zeros(5))
    labels, reasons = label_drive([a, b], CAM, times, frame_p, q, np.array([True, True, True, False, True]), 15.0)
    assert [lab["frame"] for lab in labels] == [0, 2]
    assert reasons == {"in a break": 1, "no pose": 1, "short horizon": 1}


def test_noise_free_drive_matches_the_spec_truth():
    """Labels of a clean scripted drive, with the route's own classes, against truth computed from
    the centre line by the drive-log spec's definitions: the same directions, centres, distances."""
    route = S.build_route()
    sd = S.drive(route, np.random.default_rng(0), wander_m=0.0, jitter_m=0.0, jitter_yaw_deg=0.0)
    truth = S.truth_rows(sd, CAM, [f"{i}.png" for i in range(len(sd.frame_times))])
    tracks, _ = drive_tracks(0, sd.poses.t, sd.poses.p, sd.poses.q, FeatureParams())
    tr = tracks[0]
    nearest = np.argmin(np.linalg.norm(tr.p[:, None, :2] - route.xy[None, ::2], axis=2), axis=1) * 2
    tl = TrackLabels(tr.t, tr.p, route.cls[nearest], route.cls[nearest])
    fp, fq, valid = sd.poses.interpolate(sd.frame_times)
    labels, reasons = label_drive([tl], CAM, sd.frame_times, fp, fq, valid, 15.0)
    assert len(labels) > 0.85 * len(sd.frame_times)
    px, dist, wrong = [], [], 0
    for lab in labels:
        row = truth[lab["frame"]]
        if lab["direction"] != row["action"]:  # only where a turn begins or ends between samples
            wrong += 1
            continue
        e = next(a for a in row["affordances"] if a["direction"] == lab["direction"])
        if e["visible"]:
            px.append(np.hypot(lab["u"] - e["u"], lab["v"] - e["v"]))
            dist.append(abs(lab["distance_m"] - e["distance_m"]))
    assert wrong <= 0.01 * len(labels)
    assert np.percentile(px, 95) < 6.0 and np.median(px) < 1.5
    assert np.percentile(dist, 95) < 0.5


# 'already on the turn' (distance 0) only for the turn whose centre is given (review fix)
def _two_left_turns():
    # samples every 0.25 m at 1 m/s along x; classes: left 0..9, straight 10..29, left 30..49
    n = 80
    t = np.arange(n) * 0.25
    p = np.stack([np.arange(n) * 0.25, np.zeros(n), np.zeros(n)], axis=1)
    cls = np.zeros(n, int)
    cls[0:10] = 1
    cls[30:50] = 1
    return TrackLabels(t, p, cls, cls + 10)


def test_frame_just_past_a_turn_with_the_next_turn_ahead_is_not_on_it():
    tl = _two_left_turns()
    t_f = tl.t[9] + 0.05  # nearer the first turn's last sample than the straight one after it
    p_f = np.array([t_f, 0.0, 0.0])
    lab, reason, detail = label_one(tl, CAM, t_f, p_f, yaw_to_quat(0.0), 15.0)
    assert reason is None and lab["direction"] == "left"
    assert detail["used"].min() >= 30  # the centre is the second turn's ...
    assert lab["distance_m"] > 5.0  # ... so the distance is to it, not 0


@pytest.mark.parametrize("t_f", [0.25 * 31 + 0.05, 0.25 * 30 - 0.05])
def test_on_the_turn_or_at_its_first_sample_is_still_distance_0(t_f):
    tl = _two_left_turns()
    lab, _, _ = label_one(tl, CAM, t_f, np.array([t_f, 0.0, 0.0]), yaw_to_quat(0.0), 15.0)
    assert lab["direction"] == "left" and lab["distance_m"] == 0.0
