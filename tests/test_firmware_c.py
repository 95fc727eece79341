"""The firmware C (generated + hand-written) against the Python side, compiled with gcc -Werror."""
import random
import shutil
import subprocess

import can
import pytest

from firmware_bridge import c_codegen, frames, protocol
from firmware_bridge.e2e import e2e_crc
from firmware_bridge.failsafe import FailSafe
from firmware_bridge.receiver import Receiver

GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed (needed to compile the firmware C)")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O1"]
HARNESS = c_codegen.HAND_WRITTEN_DIR / "harness" / "tracenet_harness.c"


def _compile(src_dir, exe):
    sources = sorted(str(p) for p in src_dir.glob("*.c"))
    subprocess.run([GCC, *CFLAGS, "-I", str(src_dir), "-o", str(exe), str(HARNESS), *sources, "-lm"],
                   check=True, capture_output=True, text=True)
    return exe


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    out = tmp_path_factory.mktemp("firmware_c")
    written = c_codegen.write_firmware_c(out / "src")
    assert {p.name for p in written} >= {"tracenet.h", "tracenet.c", "tracenet_protocol.c", "tracenet_e2e.c",
                                         "tracenet_rx.c", "tracenet_failsafe.c"}
    exe = _compile(out / "src", out / "harness")

    def run(mode, lines):
        res = subprocess.run([str(exe), mode], input="\n".join(lines) + "\n", capture_output=True, text=True,
                             check=True, timeout=60)
        got = res.stdout.splitlines()
        assert len(got) == len(lines) and "error" not in got
        return got
    return run


def test_firmware_c_command_writes_and_sources_compile_alone(tmp_path):
    from tracenet.cli import main

    assert main(["firmware-c", "--out", str(tmp_path / "fw")]) == 0
    for c_file in sorted((tmp_path / "fw").glob("*.c")):
        subprocess.run([GCC, *CFLAGS, "-c", str(c_file), "-o", str(tmp_path / (c_file.stem + ".o"))],
                       check=True, capture_output=True, cwd=tmp_path / "fw")
    assert "use_round" not in (tmp_path / "fw" / "tracenet.c").read_text()  # plain C, rounding inside
    assert "round(value / 0.01)" in (tmp_path / "fw" / "tracenet.c").read_text()


def test_c_crc_check_value(harness):
    assert harness("crc", ["313233343536373839", "00000000", "332255AABBCCDDEEFF"]) == ["4b", "59", "cb"]


# --- packing -------------------------------------------------------------------------------

def _value(rng, lo, hi):
    x = rng.uniform(lo, hi)
    # Every third value has few decimals so that exact halves (12.345 / 0.01 == 1234.5) occur.
    return round(x, rng.choice([2, 3])) if rng.random() < 0.33 else x


def _random_pack_case(rng):
    kind = rng.choice(["tc", "aff", "hb", "intent"])
    c = rng.randint(0, 14)
    if kind == "tc":
        d, v, dist, conf, drv = rng.randint(0, 3), rng.randint(0, 1), _value(rng, 0, 655.35), _value(rng, 0, 1), \
            rng.randint(0, 7)
        return (f"TurnCommand {d} {v} {dist!r} {conf!r} {drv} {c}",
                frames.turn_command(protocol.DIRECTIONS[d], dist, conf, drv, bool(v), c))
    if kind == "aff":
        b = rng.choice(protocol.BRANCHES)
        e, p, dist, bear = rng.randint(0, 1), _value(rng, 0, 1), _value(rng, 0, 655.35), _value(rng, -180, 180)
        return (f"{protocol.AFFORDANCE_MESSAGES[b]} {e} {p!r} {dist!r} {bear!r} {c}",
                frames.affordance(b, bool(e), p, dist, bear, c))
    if kind == "hb":
        s, bits, rate = rng.randint(0, 3), [rng.randint(0, 1) for _ in protocol.FAULTS], _value(rng, 0, 655.35)
        faults = [f for f, bit in zip(protocol.FAULTS, bits) if bit]
        return (f"Heartbeat {s} {' '.join(map(str, bits))} {rate!r} {c}",
                frames.heartbeat(protocol.STATES[s], faults, rate, c))
    d = rng.randint(0, 3)
    return f"NavigatorIntent {d} {c}", frames.navigator_intent(protocol.DIRECTIONS[d], c)


def test_c_packs_the_same_bytes_as_python(harness):
    rng = random.Random(6)
    cases = [_random_pack_case(rng) for _ in range(5000)]
    got = harness("pack", [line for line, _ in cases])
    mismatches = [(line, c_hex, msg.data.hex()) for (line, msg), c_hex in zip(cases, got) if c_hex != msg.data.hex()]
    assert not mismatches, f"{len(mismatches)} of {len(cases)} differ, e.g. {mismatches[:3]}"


def test_c_refuses_to_send_counter_15_as_python_does(harness):
    # Firmware counting with a plain 4-bit wrap sent 15 every 16th frame (masked, not refused):
    # receivers reject it as bad_counter. protect() refuses it now, as e2e.protect raises.
    import pytest

    from firmware_bridge import e2e

    assert harness("pack", ["NavigatorIntent 1 15", "NavigatorIntent 1 14"]) == [
        "refused", frames.navigator_intent("left", 14).data.hex()]
    with pytest.raises(ValueError):
        e2e.protect(0x130, bytearray(8), 15)


def test_without_use_round_c_and_python_disagree(tmp_path):
    """Why --use-round: cantools' default C truncates where its Python rounds."""
    from cantools.database.can.c_source import generate

    src = tmp_path / "src"
    c_codegen.write_firmware_c(src)
    header, source, _, _ = generate(protocol.database(), "tracenet", "tracenet.h", "tracenet.c", "f.c",
                                    use_round=False)
    (src / "tracenet.h").write_text(header)
    (src / "tracenet.c").write_text(source)
    exe = _compile(src, tmp_path / "harness")
    rng = random.Random(4096)
    distances = [rng.uniform(0, 40.96) for _ in range(4096)]
    lines = [f"TurnCommand 0 1 {d!r} 0.5 0 0" for d in distances]
    got = subprocess.run([str(exe), "pack"], input="\n".join(lines) + "\n", capture_output=True, text=True,
                         check=True).stdout.splitlines()
    differ = sum(g != frames.turn_command("straight", d, 0.5, 0, True, 0).data.hex() for g, d in zip(got, distances))
    print(f"without --use-round: {differ} of {len(distances)} distances packed differently")
    assert differ > 1000  # truncation is off by one step for about half of random values


# --- receiving -----------------------------------------------------------------------------

def _line(now, msg: can.Message, flags=None):
    if flags is None:
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | (4 if msg.is_error_frame else 0)
    data = bytes(msg.data).hex() or "-"
    return f"{now} {msg.arbitration_id:x} {flags} {data}"


def _message_from_line(line):
    now, fid, flags, data = line.split()
    flags = int(flags)
    return int(now), can.Message(arbitration_id=int(fid, 16), data=b"" if data == "-" else bytes.fromhex(data),
                                 is_extended_id=bool(flags & 1), is_remote_frame=bool(flags & 2),
                                 is_error_frame=bool(flags & 4))


def python_rx(lines, fresh=False):
    """What tracenet_harness rx (fresh: rxf) does, with the Python Receiver and FailSafe."""
    rx, fs, out = Receiver(), FailSafe(), []
    for line in lines:
        if line.startswith("T "):
            now, verdict = int(line.split()[1]), "-"
            began = rx.check_timeouts(now / 1000.0)   # the loop's tick, as the harness's
            if fresh:   # outages that began at this tick, never-received messages included
                verdict = f"-{len(began)}"
        else:
            now, msg = _message_from_line(line)
            r = rx.feed_at_ms(msg, now)
            verdict = r.kind
            if r.ok and r.name == "TurnCommand":
                fs.on_turn_command(now, r.value)
            elif r.ok and r.name == "Heartbeat":
                fs.on_heartbeat(r.value)
        d = fs.decide(now)
        out.append(f"{verdict} {protocol.DIRECTIONS.index(d.drive)} {d.reason}"
                   + (f" {int(rx.is_fresh('TurnCommand', now / 1000.0))} {rx.counts['timeout']}" if fresh else ""))
    return out


def _without_outages(out):
    """rxf lines without their last field (the running outage count), for hand-written expectations."""
    return [line.rsplit(" ", 1)[0] for line in out]


def _both_give(harness, lines, expected):
    """C (harness rxf) and Python give these lines, the running outage count left out."""
    assert _without_outages(harness("rxf", lines)) == expected
    assert _without_outages(python_rx(lines, fresh=True)) == expected


def _reseal(msg, name, data):
    data[0] = e2e_crc(protocol.spec(name).data_id, data)
    return can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)


def _random_stream(rng, n):
    counters = {name: 0 for name in protocol.specs()}
    names = list(protocol.specs())
    sent, lines, t = [], [], 1000
    for _ in range(n):
        t += rng.choice([0, 5, 10, 20, 40, 40, 40, 60]) if rng.random() > 0.02 else rng.randint(150, 450)
        if rng.random() < 0.02:
            t -= rng.randint(1, 3)   # stamped a little early (an interrupt's stamp, two FIFOs)
        if rng.random() < 0.1:
            lines.append(f"T {t}")
            continue
        name = rng.choice(names)
        if rng.random() < 0.03:
            counters[name] = (counters[name] + rng.randint(1, 6)) % 15  # lost frames
        c = counters[name]
        counters[name] = (c + 1) % 15
        msg = _random_message(rng, name, c)
        r = rng.random()
        if r < 0.55:
            pass
        elif r < 0.62:
            data = bytearray(msg.data)
            for _ in range(rng.randint(1, 3)):
                bit = rng.randrange(64)
                data[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
        elif r < 0.66 and sent:
            msg = rng.choice(sent[-20:])  # replayed
        elif r < 0.69:
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data)[:rng.randint(0, 7)],
                              is_extended_id=False)
        elif r < 0.72:
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data) + b"\x00" * rng.randint(1, 4),
                              is_extended_id=False)
        elif r < 0.75:
            msg = can.Message(arbitration_id=rng.randint(0, 0x7FF), data=bytes(msg.data), is_extended_id=False)
        elif r < 0.77:
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=True)
        elif r < 0.79:
            lines.append(_line(t, msg, flags=rng.choice([2, 4])))
            continue
        elif r < 0.82:
            data = bytearray(msg.data)
            data[1] |= 0x0F  # counter 15
            msg = _reseal(msg, name, data)
        elif r < 0.86:
            data = bytearray(msg.data)
            data[rng.randint(2, 7)] = rng.randint(0, 255)  # maybe out of range, CRC fixed up
            msg = _reseal(msg, name, data)
        else:
            data = bytes(rng.randint(0, 255) for _ in range(rng.randint(0, 9)))
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
        sent.append(msg)
        lines.append(_line(t, msg))
    return lines


def _random_message(rng, name, c):
    if name == "TurnCommand":
        return frames.turn_command(rng.choice(protocol.DIRECTIONS), rng.uniform(0, 30), rng.random(),
                                   rng.randint(0, 7), rng.random() < 0.85, c)
    if name.startswith("Affordance"):
        b = name[len("Affordance"):].lower()
        return frames.affordance(b, rng.random() < 0.5, rng.random(), rng.uniform(0, 30), rng.uniform(-90, 90), c)
    if name == "Heartbeat":
        return frames.heartbeat(rng.choice(["running", "running", "degraded", "fault"]),
                                rng.sample(protocol.FAULTS, rng.randint(0, 2)), rng.uniform(0, 30), c)
    return frames.navigator_intent(rng.choice(protocol.DIRECTIONS), c)


def test_c_rejects_the_same_frames_as_python(harness):
    lines = _random_stream(random.Random(1), 6000)
    c_out, py_out = harness("rx", lines), python_rx(lines)
    diffs = [(i, lines[i], c, p) for i, (c, p) in enumerate(zip(c_out, py_out)) if c != p]
    assert not diffs, f"{len(diffs)} of {len(lines)} differ, first: {diffs[:3]}"
    verdicts = {line.split()[0] for line in py_out}
    # The stream really exercised every verdict and every stop reason.
    assert verdicts >= {"ok", "counter_skipped", "error_frame", "remote_frame", "unknown_id", "bad_length",
                        "bad_crc", "bad_counter", "out_of_range", "counter_repeated", "counter_out_of_order",
                        "counter_sync", "-"}
    reasons = {line.split()[2] for line in py_out}
    assert reasons == {"command", "heartbeat_fault", "no_command", "command_timeout", "commanded_stop"}
    # and the TurnCommand's freshness after every line, both ways
    c_fresh, py_fresh = harness("rxf", lines), python_rx(lines, fresh=True)
    assert c_fresh == py_fresh and {line.split()[3] for line in py_fresh} == {"0", "1"}


def test_stop_after_200_ms_without_a_valid_command(harness):
    hb_ok = frames.heartbeat("running", [], 25, 0)
    lines = [
        "T 0",
        _line(10, frames.turn_command("left", 5, 0.9, 3, True, 0)),
        "T 150",
        _line(160, frames.turn_command("right", 5, 0.9, 5, False, 1)),  # invalid: does not refresh
        "T 209",
        "T 210",
        _line(300, frames.turn_command("straight", 5, 0.9, 1, True, 2)),
        _line(310, hb_ok),
        _line(320, frames.heartbeat("fault", ["model_error"], 0, 1)),
        _line(330, frames.turn_command("straight", 5, 0.9, 1, True, 3)),
        _line(340, frames.heartbeat("degraded", ["overrun"], 12, 2)),
        _line(350, frames.turn_command("stop", 0, 0.9, 0, True, 4)),
        _line(360, frames.turn_command("right", 5, 0.9, 4, True, 4)),  # repeated counter: rejected
    ]
    expected = [
        "- 3 no_command",
        "ok 1 command",
        "- 1 command",
        "ok 1 command",
        "- 1 command",
        "- 3 command_timeout",
        "ok 0 command",
        "ok 0 command",
        "ok 3 heartbeat_fault",
        "ok 3 heartbeat_fault",
        "ok 0 command",
        "ok 3 commanded_stop",
        "counter_repeated 3 commanded_stop",
    ]
    assert harness("rx", lines) == expected
    assert python_rx(lines) == expected


def test_a_frame_repeated_verbatim_after_a_timeout_is_still_a_repeat(harness):
    # A stuck node re-sending the last TurnCommand must not refresh the fail-safe once per
    # RxTimeoutMs (before: the counter was forgotten after an outage and the copy passed).
    left = frames.turn_command("left", 5, 0.9, 3, True, 3)
    lines = [_line(0, left), "T 200", _line(400, left), "T 450", _line(600, left),
             _line(640, frames.turn_command("left", 5, 0.9, 3, True, 9))]  # another counter starts over
    expected = ["ok 1 command", "- 3 command_timeout", "counter_repeated 3 command_timeout",
                "- 3 command_timeout", "counter_repeated 3 command_timeout", "ok 1 command"]
    assert harness("rx", lines) == expected
    assert python_rx(lines) == expected


def test_a_sender_stuck_on_two_frames_in_turn_is_stopped(harness):
    # Two TX buffers in ping-pong that are no longer refilled: A B A B ... Each B was one step
    # after A (ok) and each A out of order (resynchronising on it), so every other frame passed
    # and fed the fail-safe for ever; with the sync frame none passes after the first loop.
    a = frames.turn_command("left", 5, 0.9, 3, True, 3)
    b = frames.turn_command("left", 5, 0.9, 3, True, 4)
    lines = [_line(40 * i, a if i % 2 == 0 else b) for i in range(12)]
    lines.append(_line(480, frames.turn_command("right", 5, 0.9, 5, True, 0)))   # a sender that restarted
    expected_restart = "ok 2 command"
    # ... and after the outage that starves the fail-safe, neither passes as a sender that
    # started over: both are among the last two counters
    expected = (["ok 1 command", "ok 1 command"] + ["counter_out_of_order 1 command", "counter_sync 1 command"] * 2
                + ["counter_repeated 3 command_timeout"] * 6)
    expected.append(expected_restart)
    assert harness("rx", lines) == expected
    assert python_rx(lines) == expected


def test_a_frame_stamped_before_the_last_accepted_one_is_no_outage(harness):
    # Two receive FIFOs drained in priority order, or an interrupt's stamp against the loop's
    # clock: a frame 10 counter steps old stamped 1 ms earlier. C took the wrapped elapsed time
    # for an outage, skipped the counter check and drove the old command; Python rejected it.
    lines = [_line(1000, frames.turn_command("left", 5, 0.9, 3, True, 0)),
             _line(999, frames.turn_command("right", 5, 0.9, 5, True, 10))]
    expected = ["ok 1 command", "counter_out_of_order 1 command"]
    assert harness("rx", lines) == expected
    assert python_rx(lines) == expected


def test_an_expired_command_stays_expired_across_the_millisecond_wrap(harness):
    # uint32 milliseconds wrap after 49.7 days: (now - last_valid) became small again and the
    # dead runtime's last command was driven for 200 ms each cycle (decide() now latches it).
    wrap = 2 ** 32
    lines = [_line(10, frames.turn_command("left", 5, 0.9, 3, True, 0)), "T 100", "T 300",
             f"T {10 + wrap}", f"T {160 + wrap}", f"T {300 + wrap}",
             _line(400 + wrap, frames.turn_command("right", 5, 0.9, 5, True, 1))]  # a new command is followed
    assert harness("rx", lines) == ["ok 1 command", "- 1 command", "- 3 command_timeout", "- 3 command_timeout",
                                    "- 3 command_timeout", "- 3 command_timeout", "ok 2 command"]


def test_a_tick_stamped_just_before_the_command_does_not_expire_it(harness):
    # A receive interrupt stamps the frame after the main loop read its tick: now - last_valid
    # is -1 ms, 2^32 - 1 unsigned. The latch above took that for an expired command and stopped
    # until the next one; Python (and C before the latch) drive the command.
    lines = [_line(1000, frames.turn_command("left", 5, 0.9, 3, True, 0)), "T 999", "T 1010", "T 1100", "T 1200"]
    expected = ["ok 1 command", "- 1 command", "- 1 command", "- 1 command", "- 3 command_timeout"]
    assert harness("rx", lines) == expected
    assert python_rx(lines) == expected


def test_an_outage_stays_an_outage_across_the_millisecond_wrap_for_the_receiver(harness):
    # The receiver's own clock arithmetic wraps too: 2^32 ms after the last TurnCommand
    # is_fresh read fresh again, and from 2^31 ms on the next frame was taken for one stamped
    # early (no outage: a counter check against a sender long gone).  The loop's tick latches
    # the outage (tracenet_rx_check_timeouts, Python's check_timeouts), so C agrees with Python.
    wrap = 2 ** 32
    left = frames.turn_command("left", 5, 0.9, 3, True, 0)
    # (T 5000: every message never received has timed out too; the loop ticks far more often)
    lines = [_line(10, left), "T 100", "T 300", "T 5000", f"T {2 ** 31 + 100}", f"T {10 + wrap}", f"T {100 + wrap}",
             _line(150 + wrap, frames.turn_command("right", 5, 0.9, 5, True, 10)),   # 10 steps on: a new sender
             f"T {200 + wrap}"]
    # the tick's count: outages that began, the messages never received among them (from first use)
    expected = ["ok 1 command 1", "-0 1 command 1", "-4 3 command_timeout 0", "-2 3 command_timeout 0",
                "-0 3 command_timeout 0", "-0 3 command_timeout 0", "-0 3 command_timeout 0", "ok 2 command 1",
                "-0 2 command 1"]
    _both_give(harness, lines, expected)


def test_a_declared_outage_holds_for_a_frame_stamped_before_the_last_accepted_one(harness):
    # Once the loop has declared the outage (the fail-safe stopped), a frame stamped before the
    # last accepted one starts the sequence over as any frame after an outage does, in C and Python.
    lines = [_line(1000, frames.turn_command("left", 5, 0.9, 3, True, 0)), "T 1300",
             _line(999, frames.turn_command("right", 5, 0.9, 5, True, 10))]
    expected = ["ok 1 command 1", "-5 3 command_timeout 0", "ok 2 command 1"]
    _both_give(harness, lines, expected)
    # ... also when the outage was seen by a frame it rejected, with no tick between (C saw it
    # only at a tick; Python accepted the early frame and C called it out of order)
    left = frames.turn_command("left", 5, 0.9, 3, True, 3)
    lines = [_line(1000, left), _line(1300, left), _line(999, frames.turn_command("left", 5, 0.9, 3, True, 12))]
    expected = ["ok 1 command 1", "counter_repeated 3 command_timeout 0", "ok 1 command 1"]
    _both_give(harness, lines, expected)


def test_time_stamped_backwards_is_neither_an_outage_nor_fresh_nor_a_restart(harness):
    # A tick 1 ms before the last frame is no time elapsed: it latches no outage (the next frame
    # 9 counter steps on is out of order, not a new sender), and reads not fresh on both sides;
    # once expired, a tick stamped earlier does not drive the command again (Python did).
    lines = [_line(1000, frames.turn_command("left", 5, 0.9, 3, True, 3)), "T 999",
             _line(1040, frames.turn_command("left", 5, 0.9, 3, True, 12))]
    expected = ["ok 1 command 1", "-0 1 command 0", "counter_out_of_order 1 command 1"]
    _both_give(harness, lines, expected)
    lines = [_line(1000, frames.turn_command("left", 5, 0.9, 3, True, 0)), "T 1300", "T 1100", "T 1310"]
    expected = ["ok 1 command 1", "-5 3 command_timeout 0", "-0 3 command_timeout 0", "-0 3 command_timeout 0"]
    _both_give(harness, lines, expected)


def test_every_outage_is_counted_once_whoever_sees_it_first(harness):
    # A TurnCommand outage seen first by a frame the sequence check rejects (a verbatim repeat
    # after the gap) is latched there, so no later tick declares it; it is still counted once,
    # in C's e2e[i].outages as in Python's "timeout" count.  (At T 1310 the four messages never
    # received with timeouts of 200-300 ms time out too, at T 1700 the navigator intent's 500 ms
    # and the TurnCommand's second outage, after the frame at 1400.)
    left = frames.turn_command("left", 5, 0.9, 3, True, 3)
    lines = [_line(1000, left), "T 1100", _line(1300, left), "T 1310", "T 1320",
             _line(1400, frames.turn_command("left", 5, 0.9, 3, True, 5)), "T 1700"]
    c_out, py_out = harness("rxf", lines), python_rx(lines, fresh=True)
    assert c_out == py_out
    assert [line.split()[0] for line in c_out] == ["ok", "-0", "counter_repeated", "-4", "-0", "ok", "-2"]
    assert [int(line.split()[-1]) for line in c_out] == [0, 0, 1, 5, 5, 5, 7]
