"""Trajectory features (train/labels/features.py): angular speed, curvature, breaks, bad poses."""
import numpy as np
import pytest

from runtime.camera import yaw_to_quat
from train.labels.features import FeatureParams, drive_tracks, find_breaks


def circle(radius=10.0, speed=2.0, seconds=30.0, hz=10.0, rng=None, jitter=0.0, uneven=0.0, left=True):
    rng = rng or np.random.default_rng(0)
    dt = (1 / hz) * rng.uniform(1 - uneven, 1 + uneven, int(seconds * hz))
    t = np.concatenate([[0.0], np.cumsum(dt)])
    sign = 1.0 if left else -1.0
    phi = speed * t / radius
    p = np.stack([radius * np.sin(phi), sign * radius * (1 - np.cos(phi)), 0 * t], axis=1)
    p[:, :2] += rng.normal(0, jitter, (len(t), 2))
    yaw = sign * phi + rng.normal(0, np.radians(0.2) if jitter else 0.0, len(t))
    return t, p, yaw_to_quat(yaw)


def test_angular_speed_and_curvature_on_a_circle():
    t, p, q = circle(radius=10.0, speed=2.0)
    tracks, breaks = drive_tracks(0, t, p, q, FeatureParams())
    assert breaks == [] and len(tracks) == 1
    w = tracks[0].feature[10:-10]
    assert np.allclose(w, 0.2, atol=0.005)  # v / R
    tracks, _ = drive_tracks(0, t, p, q, FeatureParams(feature="curvature"))
    assert np.allclose(tracks[0].feature[10:-10], 0.1, atol=0.003)  # 1 / R
    t, p, q = circle(left=False)
    assert np.median(drive_tracks(0, t, p, q, FeatureParams())[0][0].feature) == pytest.approx(-0.2, abs=0.005)


def test_uneven_pose_rates_and_jitter_keep_the_angular_speed():
    t, p, q = circle(radius=8.0, speed=1.6, rng=np.random.default_rng(2), jitter=0.02, uneven=0.6)
    tr = drive_tracks(0, t, p, q, FeatureParams())[0][0]
    assert np.median(tr.feature) == pytest.approx(0.2, abs=0.01)
    assert np.percentile(np.abs(tr.feature - 0.2), 90) < 0.06
    assert np.allclose(np.diff(tr.s), 0.25)  # resampled by distance


def test_standing_still_with_jitter_creates_no_turn():
    rng = np.random.default_rng(4)
    # drive 20 m straight, stand 60 s with jittery localisation, drive 20 m on
    t1 = np.arange(0, 10, 0.1)
    x1 = 2.0 * t1
    t2 = np.arange(10, 70, 0.1)
    x2 = np.full_like(t2, 20.0)
    t3 = np.arange(70, 80, 0.1)
    x3 = 20.0 + 2.0 * (t3 - 70)
    t = np.concatenate([t1, t2, t3])
    x = np.concatenate([x1, x2, x3])
    p = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    p[:, :2] += rng.normal(0, 0.03, (len(t), 2))
    standing = (t >= 10) & (t < 70)
    yaw = rng.normal(0, np.radians(np.where(standing, 3.0, 0.2)))  # a wobbly heading while standing
    tracks, breaks = drive_tracks(0, t, p, yaw_to_quat(yaw), FeatureParams())
    assert breaks == [] and len(tracks) == 1
    tr = tracks[0]
    assert tr.s[-1] == pytest.approx(40.0, abs=1.0)  # jitter adds no distance
    assert np.max(np.abs(tr.feature)) < 0.05  # rad/s: far below any turn
    assert np.sum((tr.t > 10.5) & (tr.t < 69.5)) <= 4  # a few long steps in time, not 600 samples


def test_gaps_and_jumps_split_the_drive():
    t, p, q = circle(radius=30.0, speed=2.0, seconds=40.0)
    keep = (t < 10) | (t > 14)  # a 4 s gap
    t, p, q = t[keep], p[keep].copy(), q[keep]
    p[250:, 0] += 3.0  # the localiser jumps 3 m and stays there
    tracks, breaks = drive_tracks(0, t, p, q, FeatureParams())
    assert [b.kind for b in breaks] == ["gap", "jump"]
    assert len(tracks) == 3
    for tr in tracks:  # nothing is interpolated across a break
        assert np.max(np.linalg.norm(np.diff(tr.p[:, :2], axis=0), axis=1)) < 0.3
    spans = [(tr.t[0], tr.t[-1]) for tr in tracks]
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))


def test_a_one_pose_spike_is_cut_out():
    t, p, q = circle(radius=30.0, speed=2.0, seconds=20.0)
    p = p.copy()
    p[100, 1] += 5.0  # a single bad fix
    tracks, breaks = drive_tracks(0, t, p, q, FeatureParams())
    assert [b.kind for b in breaks] == ["jump", "jump"]
    assert len(tracks) == 2  # the spike's own one-pose piece is dropped


def test_yaw_jumps_are_breaks():
    t, p, q = circle(radius=30.0, speed=2.0, seconds=20.0)
    yaw = 2.0 * t / 30.0
    yaw[120:] += np.pi  # the heading flips
    breaks = find_breaks(t, p, np.unwrap(yaw), FeatureParams())
    assert [(i, b.kind) for i, b in breaks] == [(120, "yaw-jump")]


def test_short_drives_give_no_track():
    t, p, q = circle(speed=1.5, seconds=0.9)  # 10 poses, 1.35 m
    assert len(t) == 10
    tracks, _ = drive_tracks(0, t, p, q, FeatureParams())
    assert tracks == []


def test_nan_and_malformed_pose_arrays_are_refused():
    t, p, q = circle(seconds=3.0)
    p = p.copy()
    p[7, 1] = np.nan
    with pytest.raises(ValueError, match="pose 7 .*NaN"):
        drive_tracks(0, t, p, q, FeatureParams(), name="drive_x")
    with pytest.raises(ValueError, match="strictly increase"):
        drive_tracks(0, t[::-1], circle(seconds=3.0)[1], q, FeatureParams())
    with pytest.raises(ValueError, match="expected t"):
        drive_tracks(0, t, p[:, :2], q, FeatureParams())
    with pytest.raises(ValueError, match="unknown feature"):
        drive_tracks(0, *circle(seconds=5.0), FeatureParams(feature="speed"))
