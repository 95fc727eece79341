"""Spatial synchronisation of drives (train/labels/sync.py)."""
import numpy as np
import pytest

from train.labels import scripted as S
from train.labels.features import FeatureParams, drive_tracks
from train.labels.sync import SyncParams, consensus_path, group_median, synchronise

ROUTE = S.build_route((("straight", 30.0), ("left", 8.0, 90.0), ("straight", 30.0)))


def tracks_of(drives):
    out = []
    for i, sd in enumerate(drives):
        out += drive_tracks(i, sd.poses.t, sd.poses.p, sd.poses.q, FeatureParams())[0]
    return out


def test_same_road_same_way_shares_nodes():
    rng = np.random.default_rng(0)
    tracks = tracks_of([S.drive(ROUTE, rng) for _ in range(4)])
    ref, nodes = synchronise(tracks, SyncParams())
    assert len(ref.chains()) == 1
    assert abs(len(ref) - ROUTE.length / 0.5) < 8  # one node every 0.5 m of the route
    assert np.median(ref.drives) == 4
    for tr, n in zip(tracks, nodes):  # every sample's node is close and faces its way
        assert np.max(np.linalg.norm(tr.p[:, :2] - ref.xy[n], axis=1)) < 1.2
        assert np.max(np.abs(np.angle(np.exp(1j * (tr.heading - ref.heading[n]))))) < np.radians(30)


def test_opposite_directions_are_never_averaged():
    rng = np.random.default_rng(1)
    fwd = [S.drive(ROUTE, rng) for _ in range(2)]
    back = [S.drive(ROUTE.reversed(), rng) for _ in range(2)]
    tracks = tracks_of(fwd + back)
    ref, nodes = synchronise(tracks, SyncParams())
    assert len(ref.chains()) == 2
    fwd_nodes = set(np.concatenate(nodes[:2]).tolist())
    back_nodes = set(np.concatenate(nodes[2:]).tolist())
    assert not fwd_nodes & back_nodes
    # the turn is left one way and right the other: the medians carry the sign
    turn_fwd = ref.feature[list(fwd_nodes)]
    turn_back = ref.feature[list(back_nodes)]
    assert turn_fwd.max() > 0.1 and turn_back.min() < -0.1
    assert turn_fwd.min() > -0.1 and turn_back.max() < 0.1


def test_partial_coverage_and_branches():
    rng = np.random.default_rng(2)
    full = S.drive(ROUTE, rng)
    first_half = S.drive(ROUTE, rng, s_to=40.0)
    second_part = S.drive(ROUTE, rng, s_from=30.0)
    tracks = tracks_of([full, first_half, second_part])
    ref, nodes = synchronise(tracks, SyncParams())
    assert len(ref.chains()) == 1  # the partial drives found the full drive's nodes
    visits = ref.drives
    xy = ref.xy
    # near the start only 2 drives, in the middle 3, at the end 2
    near = lambda p: np.argmin(np.linalg.norm(xy - p, axis=1))
    assert visits[near(ROUTE.xy[int(10 / ROUTE.step)])] == 2
    assert visits[near(ROUTE.xy[int(35 / ROUTE.step)])] == 3
    assert visits[near(ROUTE.xy[-int(5 / ROUTE.step)])] == 2
    # a drive that leaves the route (another road) gets nodes of its own, in a new chain
    other = S.build_route((("straight", 30.0), ("right", 8.0, 90.0), ("straight", 20.0)))
    ref2, _ = synchronise(tracks_of([full, S.drive(other, rng)]), SyncParams())
    assert len(ref2.chains()) == 2
    assert len(ref2) > len(ref) + 40


def test_the_statistic_is_a_median_per_node():
    med, count = group_median(np.array([0, 0, 0, 2, 2, 1]), np.array([5.0, -1.0, 1.0, 4.0, 2.0, 7.0]), 4)
    assert med[:3].tolist() == [1.0, 7.0, 3.0] and np.isnan(med[3])
    assert count.tolist() == [3, 1, 2, 0]
    # one drive with a wild angular speed does not move the reference
    rng = np.random.default_rng(3)
    tracks = tracks_of([S.drive(ROUTE, rng) for _ in range(5)])
    ref0, _ = synchronise(tracks, SyncParams())
    tracks[0].feature = tracks[0].feature + 5.0
    ref1, _ = synchronise(tracks, SyncParams())
    assert np.percentile(np.abs(ref1.feature - ref0.feature), 90) < 0.05


def test_consensus_path_removes_one_drives_lateral_habit():
    rng = np.random.default_rng(4)
    drives = [S.drive(ROUTE, rng, wander_m=0.0) for _ in range(4)]
    for sd, off in zip(drives, (-0.4, 0.4, -0.4, 0.4)):
        sd.poses.p[:, 1] += off  # on the first straight (along x) this is a sideways habit
    tracks = tracks_of(drives)
    ref, nodes = synchronise(tracks, SyncParams())
    p = consensus_path(tracks[0], nodes[0], ref)
    first = tracks[0].p[:, 0] < 25.0
    assert np.median(tracks[0].p[first, 1]) == pytest.approx(-0.4, abs=0.05)
    assert np.median(p[first, 1]) == pytest.approx(0.0, abs=0.1)
    assert np.allclose(p[first, 0], tracks[0].p[first, 0], atol=0.05)  # along the road: unchanged


def test_no_tracks_is_an_error():
    with pytest.raises(ValueError, match="no usable track"):
        synchronise([], SyncParams())
