"""Frames built from the DBC: pack -> parse round trips (opendbc test_packer_parser style)."""
import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge import frames, protocol
from firmware_bridge.e2e import e2e_crc


def _check_protected(msg: can.Message, name: str, counter: int):
    s = protocol.spec(name)
    assert msg.arbitration_id == s.frame_id and not msg.is_extended_id
    assert len(msg.data) == 8 and msg.dlc == 8
    assert msg.data[1] & 0x0F == counter
    assert msg.data[0] == e2e_crc(s.data_id, msg.data)


def test_dbc_is_classic_can_11_bit_8_bytes_500k():
    db = protocol.database()
    assert {m.name for m in db.messages} == set(protocol.RUNTIME_TX + protocol.CONTROLLER_TX)
    for m in db.messages:
        assert m.frame_id < 0x800 and not m.is_extended_frame and m.length == 8
        assert not m.is_fd
    assert db.dbc.attributes["Baudrate"].value == 500000
    data_ids = [s.data_id for s in protocol.specs().values()]
    assert len(set(data_ids)) == len(data_ids), "each message needs its own E2E data ID"
    assert all(s.timeout_ms > s.cycle_ms > 0 for s in protocol.specs().values())


def test_enums_in_dbc_match_python_names():
    db = protocol.database()
    tc = db.get_message_by_name("TurnCommand").get_signal_by_name("Direction")
    assert [str(tc.choices[i]) for i in range(4)] == list(protocol.DIRECTIONS)
    hb = db.get_message_by_name("Heartbeat").get_signal_by_name("State")
    assert [str(hb.choices[i]) for i in range(4)] == list(protocol.STATES)
    for sig in protocol.FAULT_SIGNALS.values():
        assert db.get_message_by_name("Heartbeat").get_signal_by_name(sig).length == 1


def test_turn_command_round_trip():
    msg = frames.turn_command("left", 12.34, 0.9, ("straight", "left"), True, counter=3)
    _check_protected(msg, "TurnCommand", 3)
    tc = frames.parse_turn_command(msg)
    assert tc == frames.TurnCommand("left", 12.34, pytest.approx(0.9), 3, True, 3)
    assert tc.drivable_directions == ("straight", "left")
    assert frames.parse(msg) == tc


def test_drivable_bitmask_values():
    assert protocol.DRIVABLE_BITS == {"straight": 1, "left": 2, "right": 4}
    for mask in range(8):
        msg = frames.turn_command("stop", 0, 0, mask, False, 0)
        assert frames.parse_turn_command(msg).drivable == mask
    assert frames.parse_turn_command(frames.turn_command("stop", 0, 0, ["right"], False, 0)).drivable == 4


def test_affordances_round_trip_one_frame_per_direction():
    branches = {"straight": {"exists": True, "probability": 0.8, "distance_m": 7.5, "bearing_deg": 1.25},
                "right": frames.Affordance("right", True, 0.6, 3.21, -40.5)}
    msgs = frames.affordances(branches, {"straight": 1, "left": 2, "right": 14})
    assert [m.arbitration_id for m in msgs] == [0x110, 0x111, 0x112]
    got = [frames.parse(m) for m in msgs]
    assert got[0] == frames.Affordance("straight", True, pytest.approx(0.8), 7.5, 1.25, 1)
    assert got[1] == frames.Affordance("left", False, 0.0, 0.0, 0.0, 2)
    assert got[2] == frames.Affordance("right", True, pytest.approx(0.6), 3.21, -40.5, 14)
    for m, name, c in zip(msgs, ("AffordanceStraight", "AffordanceLeft", "AffordanceRight"), (1, 2, 14)):
        _check_protected(m, name, c)


def test_heartbeat_round_trip_every_fault_bit():
    for fault in protocol.FAULTS:
        hb = frames.parse_heartbeat(frames.heartbeat("degraded", [fault], 24.5, 7))
        assert hb == frames.Heartbeat("degraded", (fault,), 24.5, 7)
    all_faults = frames.parse_heartbeat(frames.heartbeat("fault", {f: True for f in protocol.FAULTS}, 0, 0))
    assert all_faults.faults == protocol.FAULTS and all_faults.state == "fault"
    assert frames.parse_heartbeat(frames.heartbeat("running", {"overrun": False}, 25, 1)).faults == ()


def test_navigator_intent_round_trip():
    for i, d in enumerate(protocol.DIRECTIONS):
        msg = frames.navigator_intent(d, i)
        _check_protected(msg, "NavigatorIntent", i)
        assert frames.parse(msg) == frames.NavigatorIntent(d, i)


def test_values_saturate_at_dbc_limits():
    tc = frames.parse_turn_command(frames.turn_command("straight", 5000.0, 1.7, 0, True, 0))
    assert tc.distance_m == 655.35 and tc.confidence == 1.0
    tc = frames.parse_turn_command(frames.turn_command("straight", -3, -0.2, 0, True, 0))
    assert tc.distance_m == 0.0 and tc.confidence == 0.0
    a = frames.parse_affordance(frames.affordance("left", True, 0.5, math.inf, 270.0, 0))
    assert a.distance_m == 655.35 and a.bearing_deg == 180.0


def test_distance_resolution_and_range_meet_the_issue():
    sig = protocol.database().get_message_by_name("TurnCommand").get_signal_by_name("Distance")
    assert sig.scale <= 0.1 and sig.maximum >= 20.0


def test_halves_round_away_from_zero_like_c():
    # Python's round(1234.5) is 1234; C round() is 1235. frames quantises like C.
    assert 12.345 / 0.01 == 1234.5
    tc = frames.parse_turn_command(frames.turn_command("left", 12.345, 0.002, 0, True, 0))
    assert tc.distance_m == 12.35 and tc.confidence == 0.004
    assert frames.quantise(-0.005, 0.01) == -1 and frames.quantise(0.49999999999999994, 1.0) == 0


@pytest.mark.parametrize("call", [
    lambda: frames.turn_command("up", 1, 0.5, 0, True, 0),
    lambda: frames.turn_command("left", float("nan"), 0.5, 0, True, 0),
    lambda: frames.turn_command("left", 1, 0.5, 8, True, 0),
    lambda: frames.turn_command("left", 1, 0.5, ["back"], True, 0),
    lambda: frames.turn_command("left", 1, 0.5, 0, True, 15),
    lambda: frames.heartbeat("sleeping", [], 25, 0),
    lambda: frames.heartbeat("running", ["gremlins"], 25, 0),
    lambda: frames.affordance("stop", True, 0.5, 1, 0, 0),
    lambda: frames.navigator_intent("north", 0),
])
def test_bad_arguments_raise_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_parse_rejects_wrong_id_and_length():
    with pytest.raises(frames.FrameError):
        frames.parse(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    with pytest.raises(frames.FrameError):
        frames.parse_turn_command(can.Message(arbitration_id=0x100, data=bytes(5), is_extended_id=False))
    with pytest.raises(frames.FrameError):
        frames.parse_heartbeat(frames.turn_command("left", 1, 0.5, 0, True, 0))


def test_transmitter_importable_from_frames():
    from firmware_bridge import Transmitter
    from firmware_bridge.frames import Transmitter as T2

    assert T2 is Transmitter


@settings(max_examples=300, deadline=None)
@given(direction=st.sampled_from(protocol.DIRECTIONS), distance=st.floats(0, 655.35),
       confidence=st.floats(0, 1), drivable=st.integers(0, 7), valid=st.booleans(), counter=st.integers(0, 14))
def test_turn_command_round_trip_property(direction, distance, confidence, drivable, valid, counter):
    tc = frames.parse_turn_command(frames.turn_command(direction, distance, confidence, drivable, valid, counter))
    assert (tc.direction, tc.drivable, tc.valid, tc.counter) == (direction, drivable, valid, counter)
    assert abs(tc.distance_m - distance) <= 0.005 + 1e-9
    assert abs(tc.confidence - confidence) <= 0.002 + 1e-9


@settings(max_examples=300, deadline=None)
@given(direction=st.sampled_from(protocol.BRANCHES), exists=st.booleans(), p=st.floats(0, 1),
       distance=st.floats(0, 655.35), bearing=st.floats(-180, 180), counter=st.integers(0, 14))
def test_affordance_round_trip_property(direction, exists, p, distance, bearing, counter):
    a = frames.parse(frames.affordance(direction, exists, p, distance, bearing, counter))
    assert (a.direction, a.exists, a.counter) == (direction, exists, counter)
    assert abs(a.probability - p) <= 0.002 + 1e-9
    assert abs(a.distance_m - distance) <= 0.005 + 1e-9
    assert abs(a.bearing_deg - bearing) <= 0.005 + 1e-9
