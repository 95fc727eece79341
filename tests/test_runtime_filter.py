"""Temporal filter (k-of-n voting, distance smoothing, reset after a gap) and command selection."""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.command import select_command, stop_command
from runtime.decode import Affordance
from runtime.temporal import TemporalFilter

CLASSES = ("straight", "left", "right")


def frame(exists=(), dist=None, p=0.95):
    dist = dist or {}
    return [Affordance(c, c in exists, p if c in exists else 0.1, 100.0, 50.0, (3, 6), dist.get(c, 10.0))
            for c in CLASSES]


def test_k_of_n_needs_k_votes_and_holds_through_a_flicker():
    f = TemporalFilter(CLASSES, k=3, n=5)
    seen = [f.update(frame(["left"]), i * 0.04)["left"].exists for i in range(3)]
    assert seen == [False, False, True]
    # one missed detection does not drop it; three in a row do
    out = [f.update(frame([]), (3 + i) * 0.04)["left"].exists for i in range(3)]
    assert out == [True, True, False]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=40), st.integers(1, 6), st.integers(0, 5))
def test_k_of_n_matches_its_definition(seq, n, extra):
    k = min(n, 1 + extra)
    f = TemporalFilter(CLASSES, k=k, n=n)
    for i, s in enumerate(seq):
        got = f.update(frame(["right"] if s else []), i * 0.04)["right"]
        window = seq[max(0, i - n + 1): i + 1]
        assert got.exists == (sum(window) >= k) and got.votes == sum(window)


def test_distance_smoothing_and_restart():
    f = TemporalFilter(CLASSES, k=1, n=3, distance_alpha=0.5)
    d = [f.update(frame(["straight"], {"straight": x}), i * 0.04)["straight"].distance_m
         for i, x in enumerate([10.0, 6.0, 6.0])]
    assert d == [10.0, 8.0, 7.0]
    for i in range(3):  # gone for the whole window
        f.update(frame([]), (3 + i) * 0.04)
    assert f.update(frame(["straight"], {"straight": 2.0}), 0.3)["straight"].distance_m == 2.0


def test_a_gap_clears_the_history():
    f = TemporalFilter(CLASSES, k=2, n=3, reset_after_s=0.3)
    f.update(frame(["left"]), 0.0)
    assert f.update(frame(["left"]), 0.04)["left"].exists
    # camera gone for 1 s: after it, the runtime needs k fresh frames again
    assert not f.update(frame(["left"]), 1.04)["left"].exists
    assert f.update(frame(["left"]), 1.08)["left"].exists


def test_invalid_k_n():
    with pytest.raises(ValueError):
        TemporalFilter(CLASSES, k=4, n=3)


def _filtered(exists):
    f = TemporalFilter(CLASSES, k=1, n=1)
    return f.update(frame(exists, {"straight": 12.0, "left": 5.0, "right": 7.0}), 0.0)


@pytest.mark.parametrize("exists, wanted, expected", [
    (["left", "straight"], "left", "left"),       # wanted and drivable
    (["straight"], "left", "straight"),           # wanted not drivable: straight on
    (["right"], "left", "stop"),                  # neither: stop
    ([], "straight", "stop"),
    (["straight", "left", "right"], "right", "right"),
    (["left", "right"], "straight", "stop"),      # T-junction top bar, no intent to turn
    (["straight", "left"], "stop", "stop"),       # the navigator asks to stop
])
def test_command_selection(exists, wanted, expected):
    cmd = select_command(_filtered(exists), wanted)
    assert cmd.direction == expected
    assert set(cmd.drivable) == set(exists) and cmd.valid
    if expected != "stop":
        assert cmd.distance_m == {"straight": 12.0, "left": 5.0, "right": 7.0}[expected]
        assert cmd.confidence == pytest.approx(0.95)
    else:
        assert cmd.distance_m == 0.0 and cmd.reason


def test_fault_stop_is_explicit_and_valid():
    cmd = stop_command("camera lost")
    assert cmd.direction == "stop" and cmd.valid and cmd.drivable == () and cmd.reason == "camera lost"
