"""The simulated drive controller, in-process (own clock) and as `tracenet controller-sim`."""
import itertools
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import pytest

from firmware_bridge import frames, protocol
from firmware_bridge.controller import DriveController
from firmware_bridge.receiver import Receiver
from firmware_bridge.remote import LoopbackBridge
from firmware_bridge.transmitter import Transmitter

REPO = Path(__file__).resolve().parents[1]
_channels = itertools.count()


class Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def buses():
    name = f"ctl-{next(_channels)}"
    runtime, controller = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
    yield runtime, controller
    runtime.shutdown()
    controller.shutdown()


def test_follows_valid_commands_and_stops_200_ms_after_the_last(buses):
    runtime, bus = buses
    clock = Clock()
    ctl = DriveController(bus, clock=clock)
    assert ctl.tick().reason == "no_command"
    for i in range(5):
        clock.t += 0.04
        assert ctl.handle(frames.turn_command("left", 4.0 - i * 0.5, 0.9, 3, True, i)).kind == "ok"
        d = ctl.tick()
        assert (d.drive, d.reason) == ("left", "command") and d.command.distance_m == 4.0 - i * 0.5
    last = clock.t
    clock.t = last + 0.199
    assert ctl.tick().drive == "left"
    clock.t = last + 0.200
    d = ctl.tick()
    assert (d.drive, d.reason) == ("stop", "command_timeout")
    clock.t += 0.01
    ctl.handle(frames.turn_command("right", 2.0, 0.8, 5, True, 5))
    assert ctl.tick().drive == "right"  # a fresh valid command resumes


def test_a_failing_recorder_or_log_does_not_stop_the_decisions(buses):
    """A full disk under the candump recorder or the JSON log raised out of handle() / tick()
    and ended controller-sim's loop: it now counts the failure and goes on deciding."""
    class Full:
        def on_message_received(self, msg):
            raise OSError(28, "No space left on device")

        def write(self, text):
            raise OSError(28, "No space left on device")

    _, bus = buses
    clock = Clock()
    ctl = DriveController(bus, clock=clock, log=Full(), recorder=Full())
    clock.t += 0.04
    assert ctl.handle(frames.turn_command("left", 4.0, 0.9, 3, True, 0)).kind == "ok"
    assert ctl.handle(frames.turn_command("left", 4.0, 0.9, 3, True, 0)).kind == "counter_repeated"
    assert ctl.tick().drive == "left"
    assert ctl.log_errors >= 3 and ctl.summary()["log_errors"] == ctl.log_errors


def test_invalid_commands_do_not_keep_it_driving(buses):
    _, bus = buses
    clock = Clock()
    ctl = DriveController(bus, clock=clock)
    ctl.handle(frames.turn_command("straight", 9.0, 0.9, 1, True, 0))
    for i in range(1, 8):
        clock.t += 0.04
        assert ctl.handle(frames.turn_command("straight", 9.0, 0.1, 1, False, i)).ok
        ctl.tick()
    assert (ctl.decision.drive, ctl.decision.reason) == ("stop", "command_timeout")


def test_a_node_repeating_the_last_command_verbatim_does_not_keep_it_driving(buses):
    # The runtime dies after ten commands; a stuck mailbox re-sends the last frame every 40 ms.
    # Before the fix each copy after a 200 ms outage passed as a new sequence and refreshed
    # the fail-safe: 'left' forever.
    _, bus = buses
    clock = Clock()
    ctl = DriveController(bus, clock=clock)
    for i in range(10):
        last = frames.turn_command("left", 4.0, 0.9, 3, True, i)
        assert ctl.handle(last).ok
        clock.t += 0.04
    dead, late = clock.t - 0.04, []
    for _ in range(50):
        assert ctl.handle(last).kind == "counter_repeated"
        for _ in range(4):
            d = ctl.tick()
            if clock.t - dead >= 0.2 + 1e-9:
                late.append(d.drive)
            clock.t += 0.01
    assert len(late) > 150 and set(late) == {"stop"}


def test_heartbeat_fault_stops_until_a_good_heartbeat(buses):
    _, bus = buses
    clock = Clock()
    ctl = DriveController(bus, clock=clock)
    ctl.handle(frames.turn_command("left", 3.0, 0.9, 2, True, 0))
    ctl.handle(frames.heartbeat("fault", ["camera_lost"], 0.0, 0))
    assert (ctl.tick().drive, ctl.decision.reason) == ("stop", "heartbeat_fault")
    clock.t += 0.04
    ctl.handle(frames.turn_command("left", 3.0, 0.9, 2, True, 1))
    assert ctl.tick().reason == "heartbeat_fault"  # latched
    ctl.handle(frames.heartbeat("degraded", ["overrun"], 12.0, 1))
    assert ctl.tick().drive == "left"


def test_rejections_are_counted_by_kind_and_logged(buses, tmp_path):
    _, bus = buses
    clock = Clock()
    log_path = tmp_path / "events.jsonl"
    with log_path.open("w") as log:
        ctl = DriveController(bus, clock=clock, log=log)
        good = frames.turn_command("left", 3.0, 0.9, 2, True, 0)
        bad = bytearray(good.data)
        bad[5] ^= 0x01
        ctl.handle(good)
        ctl.handle(good)  # repeated
        ctl.handle(can.Message(arbitration_id=0x100, data=bad, is_extended_id=False))
        ctl.handle(can.Message(arbitration_id=0x100, data=bytes(3), is_extended_id=False))
        ctl.handle(frames.navigator_intent("left", 0))  # the controller's own message: not for it
        ctl.tick()
        s = ctl.summary()
    assert s["received"] == 5 and s["accepted"] == 1 and s["rejected"] == 4
    assert {k: v for k, v in s["kinds"].items() if v} == {"ok": 1, "counter_repeated": 1, "bad_crc": 1,
                                                          "bad_length": 1, "unknown_id": 1}
    events = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert [e["kind"] for e in events if e["event"] == "rejected"] == ["counter_repeated", "bad_crc", "bad_length",
                                                                       "unknown_id"]
    assert any(e["event"] == "decision" and e["drive"] == "left" for e in events)


def test_sends_navigator_intent_every_100_ms(buses):
    runtime, bus = buses
    clock = Clock()
    ctl = DriveController(bus, intent="right", clock=clock)
    for _ in range(100):  # 1 s in 10 ms ticks
        ctl.tick()
        clock.t += 0.01
    ctl.set_intent("stop")
    ctl.tick()
    rx = Receiver(protocol.CONTROLLER_TX)
    got = []
    while (msg := runtime.recv(0.05)) is not None:
        got.append(rx.feed(msg))
    assert len(got) == 11 and all(r.kind == "ok" for r in got)
    assert [r.value.direction for r in got] == ["right"] * 10 + ["stop"]
    assert [r.value.counter for r in got] == [i % 15 for i in range(11)]


def test_with_cantools_tester(buses):
    """cantools' Tester in send/expect style: it sees the controller's NavigatorIntent, and the
    frames it sends itself (no E2E CRC) are rejected by the controller."""
    runtime, bus = buses
    ctl = DriveController(bus, intent="left")
    stop = threading.Event()
    worker = threading.Thread(target=ctl.run, kwargs={"stop_event": stop})
    worker.start()
    # The DUT is the drive controller; the tester plays the runtime. Its periodic sending stays off
    # (its frames carry no E2E CRC): this test sends one frame by hand.
    tester = cantools.tester.Tester("DRIVE_CTRL", protocol.database(), runtime, "")
    for name in protocol.RUNTIME_TX:
        tester.disable(name)
    tester.start()
    try:
        intent = tester.expect("NavigatorIntent", {"Direction": "left"}, timeout=2.0)
        assert intent is not None and intent["Direction"] == "left"
        tester.send("TurnCommand", {"Direction": "right", "Valid": 1, "Distance": 5.0})
        deadline = time.monotonic() + 2.0
        while ctl.receiver.counts["bad_crc"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ctl.receiver.counts["bad_crc"] == 1 and ctl.receiver.accepted == 0
    finally:
        tester.stop()
        tester._notifier.stop()  # Tester.stop() leaves its python-can Notifier thread running
        stop.set()
        worker.join(timeout=5)
    assert ctl.decision.drive == "stop"


def test_cli_over_the_loopback_bridge(tmp_path):
    """`tracenet controller-sim` in its own process, the runtime side here, over the bridge."""
    summary, log, candump = tmp_path / "summary.json", tmp_path / "events.jsonl", tmp_path / "traffic.log"
    with LoopbackBridge() as bridge:
        runtime = bridge.client()
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "tracenet.cli", "controller-sim", "--interface", "remote", "--channel",
                 bridge.url, "--intent", "right", "--duration", "4", "--summary-json", str(summary),
                 "--log", str(log), "--candump", str(candump)],
                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            rx = Receiver(protocol.CONTROLLER_TX)
            first = runtime.recv(30.0)  # the controller is up once its first intent arrives
            assert first is not None and rx.feed(first).value.direction == "right"
            tx = Transmitter(runtime)
            for i in range(25):  # 1 s at 25 Hz
                tx.send_turn_command("left", 10.0 - i * 0.2, 0.9, 3, True)
                if i % 4 == 0:
                    tx.send_heartbeat("running", [], 25.0)
                if i % 5 == 0:  # a corrupted frame every 200 ms
                    good = frames.turn_command("left", 1.0, 0.9, 3, True, 0)
                    data = bytearray(good.data)
                    data[3] ^= 0x40
                    runtime.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
                time.sleep(0.04)
            out, err = proc.communicate(timeout=60)
        finally:
            runtime.shutdown()
    assert proc.returncode == 0, err
    s = json.loads(summary.read_text())
    assert s["kinds"]["bad_crc"] == 5
    assert s["by_message"]["TurnCommand"]["ok"] + s["by_message"]["TurnCommand"].get("counter_skipped", 0) == 25
    assert s["by_message"]["Heartbeat"]["ok"] == 7
    assert s["decision"] == {"drive": "stop", "reason": "command_timeout"}  # the stream ended before the sim
    assert s["timeouts"]["TurnCommand"] >= 1 and s["sent"]["NavigatorIntent.sent"] >= 30
    assert "received 37 frames: 32 accepted, 5 rejected" in out and "bad_crc" in out
    assert "drive left" in out and "(command_timeout)" in out
    events = [json.loads(line) for line in log.read_text().splitlines()]
    assert sum(e["event"] == "rejected" for e in events) == 5
    assert candump.read_text().count("\n") >= 37 + 30


def test_a_bus_that_fails_at_once_neither_spins_nor_floods_the_log(tmp_path):
    """recv raising at once (a driver gone for good) made run() spin a core and write one
    bus_error line per loop; now it waits as recv would have, and logs the 1st, 2nd, 4th, ..."""
    class Dead(can.BusABC):
        def __init__(self):
            super().__init__(channel="dead")

        def _recv_internal(self, timeout):
            raise can.CanOperationError("the adapter is gone")

        def send(self, msg, timeout=None):
            pass

    log = open(tmp_path / "events.jsonl", "w")
    ctl = DriveController(Dead(), log=log)
    summary = ctl.run(0.3)
    log.close()
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    errors = [e for e in events if e["event"] == "bus_error"]
    assert 5 <= ctl.bus_errors <= 40                 # ~0.3 s / 10 ms, not hundreds of thousands
    assert [e["count"] for e in errors] == [2 ** k for k in range(len(errors))] and len(errors) <= 6
    assert summary["decision"]["drive"] == "stop"    # the fail-safe kept running
