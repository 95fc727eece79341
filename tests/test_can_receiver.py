"""Receiver: every failure kind, timeouts, and property tests (random garbage never raises)."""
import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge import frames, protocol
from firmware_bridge.e2e import e2e_crc
from firmware_bridge.receiver import ACCEPTED, KINDS, Receiver
from firmware_bridge.transmitter import Transmitter


def tc(counter, direction="left", distance=3.0, valid=True):
    return frames.turn_command(direction, distance, 0.8, 3, valid, counter)


def resealed(msg: can.Message, name: str, **changes) -> can.Message:
    """A frame with bytes changed and a correct CRC (to reach the checks behind the CRC)."""
    data = bytearray(msg.data)
    for index, value in changes.get("bytes", {}).items():
        data[index] = value
    data[0] = e2e_crc(protocol.spec(name).data_id, data)
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)


def test_good_stream_is_accepted_and_values_come_through():
    rx = Receiver()
    for i in range(40):
        r = rx.feed_at_ms(tc(i % 15, distance=i * 0.5), 1000 + 40 * i)
        assert r.kind == "ok" and r.name == "TurnCommand"
        assert r.value.distance_m == pytest.approx(i * 0.5)
    assert rx.accepted == 40 and rx.rejected == 0
    assert rx.latest("TurnCommand").distance_m == pytest.approx(19.5)


def test_each_rejection_kind_is_named():
    rx = Receiver()
    t = 1000
    cases = [
        (can.Message(arbitration_id=0x100, is_error_frame=True, is_extended_id=False), "error_frame"),
        (can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=8, is_extended_id=False), "remote_frame"),
        (can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False), "unknown_id"),
        (can.Message(arbitration_id=0x100, data=bytes(tc(0).data), is_extended_id=True), "unknown_id"),
        (can.Message(arbitration_id=0x100, data=bytes(tc(0).data)[:7], is_extended_id=False), "bad_length"),
        (can.Message(arbitration_id=0x100, data=bytes(tc(0).data) + b"\0", is_extended_id=False), "bad_length"),
    ]
    corrupt = bytearray(tc(0).data)
    corrupt[4] ^= 0x10
    cases.append((can.Message(arbitration_id=0x100, data=corrupt, is_extended_id=False), "bad_crc"))
    # A heartbeat's bytes under the turn command's ID: the data ID makes the CRC fail.
    cases.append((can.Message(arbitration_id=0x100, data=frames.heartbeat("running", [], 25, 0).data,
                              is_extended_id=False), "bad_crc"))
    cases.append((resealed(tc(0), "TurnCommand", bytes={1: 0x5F}), "bad_counter"))
    cases.append((resealed(tc(0), "TurnCommand", bytes={4: 251}), "out_of_range"))   # confidence 1.004
    bearing = frames.affordance("left", True, 0.5, 2.0, 0.0, 0)
    cases.append((resealed(bearing, "AffordanceLeft", bytes={5: 0x51, 6: 0x46}), "out_of_range"))  # 180.01 deg
    for msg, kind in cases:
        assert rx.feed_at_ms(msg, t).kind == kind, kind
    assert rx.counts["unknown_id"] == 2 and rx.counts["bad_length"] == 2 and rx.counts["bad_crc"] == 2
    assert rx.accepted == 0 and rx.rejected == len(cases)


def test_counter_repeated_skipped_and_out_of_order():
    rx = Receiver()
    assert rx.feed_at_ms(tc(4), 1000).kind == "ok"            # first frame: any counter
    assert rx.feed_at_ms(tc(4), 1040).kind == "counter_repeated"
    assert rx.feed_at_ms(tc(5), 1080).kind == "ok"
    assert rx.feed_at_ms(tc(7), 1120).kind == "counter_skipped"  # one frame lost: accepted
    assert rx.feed_at_ms(tc(6), 1160).kind == "counter_out_of_order"  # replayed older frame
    assert rx.feed_at_ms(tc(8), 1200).kind == "counter_sync"      # resynchronised on 6: 8 only syncs
    assert rx.feed_at_ms(tc(9), 1240).kind == "ok"
    assert rx.feed_at_ms(tc(0), 1280).kind == "counter_out_of_order"  # 6 ahead > max delta 5
    assert rx.feed_at_ms(tc(1), 1320).kind == "counter_sync"
    assert rx.feed_at_ms(tc(2), 1360).kind == "ok"             # 14 -> 0 wrapped on the way
    assert rx.counts["counter_repeated"] == 1 and rx.counts["counter_out_of_order"] == 2
    assert rx.counts["counter_sync"] == 2 and rx.latest("TurnCommand").counter == 2
    assert set(ACCEPTED) == {"ok", "counter_skipped"}


def test_timeout_counted_once_and_restarts_sequence():
    rx = Receiver(["TurnCommand", "Heartbeat"])
    rx.feed_at_ms(tc(0), 0)
    assert rx.check_timeouts(0.150) == []
    assert rx.is_fresh("TurnCommand", 0.199) and not rx.is_fresh("TurnCommand", 0.200)
    assert rx.check_timeouts(0.200) == ["TurnCommand"]
    assert rx.check_timeouts(0.250) == []                      # one outage, one count
    assert rx.check_timeouts(0.300) == ["Heartbeat"]           # never seen: counted from first use
    assert rx.feed_at_ms(tc(9), 500).kind == "ok"              # after an outage any counter starts over
    assert rx.summary()["timeouts"] == {"TurnCommand": 1, "Heartbeat": 1}
    assert rx.counts["timeout"] == 2


def test_outage_seen_only_at_feed_is_still_counted():
    rx = Receiver(["TurnCommand"])
    rx.feed_at_ms(tc(3), 0)
    assert rx.feed_at_ms(tc(3), 400).kind == "counter_repeated"  # same counter after a timeout: still a repeat
    assert rx.summary()["timeouts"]["TurnCommand"] == 1
    assert rx.feed_at_ms(tc(4), 440).kind == "ok"
    assert rx.summary()["timeouts"]["TurnCommand"] == 1


def test_receiver_listens_only_to_its_messages():
    rx = Receiver(protocol.CONTROLLER_TX)
    assert rx.feed_at_ms(tc(0), 0).kind == "unknown_id"
    assert rx.feed_at_ms(frames.navigator_intent("left", 0), 0).value == frames.NavigatorIntent("left", 0)
    with pytest.raises(ValueError):
        Receiver(["NoSuchMessage"])


def test_summary_lists_every_kind():
    rx = Receiver()
    rx.feed_at_ms(tc(0), 0)
    s = rx.summary()
    assert set(s["kinds"]) == set(KINDS) and s["frames"] == 1 and s["accepted"] == 1
    assert s["by_message"]["TurnCommand"] == {"ok": 1}


def test_not_a_message_at_all_is_counted_not_raised():
    rx = Receiver()
    assert rx.feed_at_ms(object(), 0).kind == "malformed"
    assert rx.feed_at_ms(can.Message(arbitration_id=0x100, data=None, is_extended_id=False), 0).kind == "bad_length"


# --- Transmitter ---------------------------------------------------------------------------

def test_transmitter_counters_roll_and_receiver_accepts_all():
    a = can.Bus(interface="virtual", channel="rx-tx-roll")
    b = can.Bus(interface="virtual", channel="rx-tx-roll")
    try:
        tx, rx = Transmitter(a), Receiver()
        for i in range(32):
            assert tx.send_turn_command("right", 1.0 + i, 0.5, 4, True)
            assert tx.send_heartbeat("running", [], 25.0)
            assert tx.send_affordances({"right": {"exists": True, "probability": 0.9, "distance_m": 2,
                                                  "bearing_deg": -30}})
        kinds = []
        while (msg := b.recv(0.05)) is not None:
            kinds.append(rx.feed(msg).kind)
        assert len(kinds) == 32 * 5 and set(kinds) == {"ok"}
        assert rx.latest("TurnCommand").counter == 31 % 15
        assert tx.sent == 160 and tx.errors == 0
    finally:
        a.shutdown()
        b.shutdown()


def test_transmitter_never_raises_on_a_dead_bus():
    bus = can.Bus(interface="virtual", channel="rx-tx-dead")
    tx = Transmitter(bus)
    bus.shutdown()
    assert tx.send_turn_command("left", 1, 0.5, 2, True) is False
    assert tx.send_heartbeat("fault", ["can_error"], 0) is False
    assert tx.send_affordances({}) is False
    assert tx.send_navigator_intent("left") is False
    assert tx.errors == 6 and tx.sent == 0 and tx.counts["TurnCommand.errors"] == 1
    assert "closed" in tx.last_error


# --- property tests ------------------------------------------------------------------------

OUR_IDS = [s.frame_id for s in protocol.specs().values()]
frame_ids = st.one_of(st.sampled_from(OUR_IDS), st.integers(0, 0x7FF))


@settings(max_examples=1500, deadline=None)
@given(frame_id=frame_ids, data=st.binary(min_size=0, max_size=8), extended=st.booleans(),
       remote=st.booleans(), error=st.booleans(), now=st.integers(0, 10**9))
def test_random_frames_never_raise_and_are_counted(frame_id, data, extended, remote, error, now):
    rx = Receiver()
    msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended, is_remote_frame=remote,
                      is_error_frame=error)
    r = rx.feed_at_ms(msg, now)
    assert r.kind in KINDS and r.kind != "malformed"
    assert rx.frames == 1 and sum(rx.counts[k] for k in KINDS) == 1
    if r.ok:  # garbage passes only with a correct CRC for that ID: check that it really had one
        assert len(data) == 8 and data[0] == e2e_crc(protocol.spec(r.name).data_id, data)


@settings(max_examples=500, deadline=None)
@given(counter=st.integers(0, 14), bits=st.sets(st.integers(0, 63), min_size=1, max_size=2),
       which=st.sampled_from(["tc", "hb", "aff", "intent"]))
def test_one_or_two_flipped_bits_are_always_caught(counter, bits, which):
    # x^8+x^4+x^3+x^2+1 is primitive (period 255): every 1- and 2-bit error in 64 bits is caught.
    # Not every 3-bit one (hypothesis found bits {12, 58, 60} of a turn command): HD is 3 here.
    msg = {"tc": lambda: tc(counter), "hb": lambda: frames.heartbeat("degraded", ["overrun"], 12.5, counter),
           "aff": lambda: frames.affordance("straight", True, 0.7, 8.0, 3.0, counter),
           "intent": lambda: frames.navigator_intent("right", counter)}[which]()
    data = bytearray(msg.data)
    for b in bits:
        data[b // 8] ^= 1 << (b % 8)
    rx = Receiver()
    r = rx.feed_at_ms(can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False), 0)
    assert r.kind == "bad_crc"


@settings(max_examples=300, deadline=None)
@given(ops=st.lists(st.one_of(st.tuples(st.just("send"), st.integers(0, 4)),
                              st.tuples(st.just("replay"), st.integers(0, 9))), min_size=1, max_size=60))
def test_replayed_and_repeated_frames_are_rejected(ops):
    """Genuine frames with up to 4 lost in between are accepted; a copy of an accepted frame
    0..9 counter steps old is rejected (10..14 steps old wraps round the 4-bit counter and looks
    new: the limit of profile 1). After a replay the receiver needs at most two genuine frames
    to get back in step (one out of order when the replay put it far behind, one to sync).
    When those rejections add up to an outage, a genuine frame whose counter is one of the last
    two accepted ones is taken for a repeat (a 4-bit counter cannot tell them apart)."""
    rx = Receiver(["TurnCommand"])
    history, counter, t, resyncing, last_op = {}, -1, 0, 0, None
    accepted, t_ok = [], 0
    for op, arg in ops:
        if op == "send":
            counter = (counter + 1 + arg) % 15
            t += 30 * (arg + 1)  # 30 ms per frame slot: 4 lost frames stay inside the 200 ms timeout
            msg = tc(counter, distance=float(counter))
            r = rx.feed_at_ms(msg, t)
            if resyncing and r.kind in ("counter_out_of_order", "counter_sync"):
                resyncing -= 1
                if r.kind == "counter_sync":
                    resyncing = 0
                continue
            if t - t_ok >= 200 and counter in accepted[-2:] and r.kind == "counter_repeated":
                continue
            assert r.ok, (r.kind, counter, arg)
            accepted, t_ok = accepted + [counter], t
            history = {c: m for c, m in history.items() if (counter - c) % 15 <= 9}
            history[counter] = msg
            resyncing = 0
        elif last_op == "send" and counter >= 0:
            old = (counter - arg) % 15
            if old not in history:
                continue
            t += 1
            r = rx.feed_at_ms(history[old], t)
            assert r.kind == ("counter_repeated" if arg == 0 else "counter_out_of_order")
            resyncing = 2 if arg != 0 else resyncing
        last_op = op
    assert rx.counts["malformed"] == 0


def test_a_can_fd_frame_with_our_id_is_rejected():
    # the protocol is classic CAN; an FD frame of the same ID and 8 bytes used to pass as ok
    good = tc(0)
    fd = can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=False, is_fd=True)
    rx = Receiver()
    assert rx.feed_at_ms(fd, 0).kind == "fd_frame"
    assert rx.feed_at_ms(good, 10).kind == "ok"  # and it did not touch the sequence
