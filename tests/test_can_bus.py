"""Buses: python-can configuration, virtual, vcan0 (where the kernel has it), the loopback
bridge between processes, and candump .log recordings decoded by `cantools decode`."""
import subprocess
import sys
from pathlib import Path

import can
import pytest

from firmware_bridge import frames, protocol
from firmware_bridge.bus import BusError, open_bus, vcan_available
from firmware_bridge.receiver import Receiver
from firmware_bridge.remote import LoopbackBridge, check_loopback, spawn_loopback_bridge
from firmware_bridge.transmitter import Transmitter

VENV_BIN = Path(sys.executable).parent


def test_open_bus_with_arguments():
    a = open_bus(interface="virtual", channel="bus-args")
    b = open_bus(interface="virtual", channel="bus-args", bitrate=None)
    try:
        a.send(frames.navigator_intent("left", 0))
        assert frames.parse(b.recv(1.0)) == frames.NavigatorIntent("left", 0)
    finally:
        a.shutdown()
        b.shutdown()


def test_open_bus_reads_python_can_environment(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bus-from-env")
    bus = open_bus()
    try:
        assert bus.channel_info == "Virtual bus channel bus-from-env"
    finally:
        bus.shutdown()


def test_open_bus_reads_python_can_config_file(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = bus-from-file\n"
                                     "[robot]\ninterface = virtual\nchannel = bus-robot\n")
    for context, channel in ((None, "bus-from-file"), ("robot", "bus-robot")):
        bus = open_bus(config_context=context)
        try:
            assert bus.channel_info == f"Virtual bus channel {channel}"
        finally:
            bus.shutdown()


def test_open_bus_error_is_one_readable_line():
    with pytest.raises(BusError, match="cannot open CAN bus .*interface='no-such-interface'"):
        open_bus(interface="no-such-interface", channel="x")


def test_socketcan_vcan0():
    ok, why = vcan_available("vcan0")
    if not ok:
        pytest.skip(f"socketcan vcan0 not available: {why}")
    a = open_bus(interface="socketcan", channel="vcan0")
    b = open_bus(interface="socketcan", channel="vcan0")
    try:
        Transmitter(a).send_turn_command("right", 2.5, 0.7, 4, True)
        r = Receiver().feed(b.recv(1.0))
        assert r.kind == "ok" and r.value.direction == "right"
    finally:
        a.shutdown()
        b.shutdown()


def test_vcan_probe_gives_a_reason():
    ok, why = vcan_available("tracenet-no-such-can9")
    assert not ok and "tracenet-no-such-can9" in why


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::", "localhost", "224.0.0.1"])
def test_bridge_refuses_anything_but_loopback(host):
    with pytest.raises(ValueError, match="loopback"):
        check_loopback(host)
    with pytest.raises(ValueError, match="loopback"):
        LoopbackBridge(host=host)


def test_in_process_bridge_listens_on_loopback_only():
    with LoopbackBridge() as bridge:
        assert bridge.host == "127.0.0.1" and bridge.url.startswith("ws://127.0.0.1:")
        assert bridge.server.socket.getsockname()[0] == "127.0.0.1"
        a, b = bridge.client(), bridge.client()
        try:
            tx = Transmitter(a)
            assert tx.send_heartbeat("running", ["stale_frame"], 24.0)
            r = Receiver().feed(b.recv(3.0))
            assert r.kind == "ok" and r.value.faults == ("stale_frame",)
        finally:
            a.shutdown()
            b.shutdown()


def test_bridge_in_a_subprocess_connects_two_processes(tmp_path):
    proc, url = spawn_loopback_bridge()
    try:
        assert url.startswith("ws://127.0.0.1:")
        # A second process sends three turn commands through the bridge.
        sender = ("import sys; from firmware_bridge import open_bus, Transmitter\n"
                  "bus = open_bus(interface='remote', channel=sys.argv[1]); tx = Transmitter(bus)\n"
                  "import time; time.sleep(0.3)\n"
                  "ok = [tx.send_turn_command('left', 1.0 + i, 0.9, 2, True) for i in range(3)]\n"
                  "time.sleep(0.3); bus.shutdown(); sys.exit(0 if all(ok) else 1)\n")
        bus = open_bus(interface="remote", channel=url)
        try:
            child = subprocess.run([sys.executable, "-c", sender, url], cwd=Path(__file__).parents[1],
                                   capture_output=True, text=True, timeout=60)
            assert child.returncode == 0, child.stderr
            rx = Receiver()
            got = []
            while (msg := bus.recv(1.0)) is not None and len(got) < 3:
                got.append(rx.feed(msg))
            assert [g.kind for g in got] == ["ok"] * 3
            assert [g.value.distance_m for g in got] == [1.0, 2.0, 3.0]
        finally:
            bus.shutdown()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_candump_log_decodes_with_cantools(tmp_path):
    """Record traffic with python-can's Logger (.log = candump format), decode it with the
    cantools CLI against the DBC and check the values."""
    log = tmp_path / "traffic.log"
    a = open_bus(interface="virtual", channel="bus-candump")
    b = open_bus(interface="virtual", channel="bus-candump")
    writer = can.Logger(str(log))
    assert isinstance(writer, can.CanutilsLogWriter)
    try:
        tx = Transmitter(a)
        tx.send_turn_command("right", 7.25, 0.5, ("straight", "right"), True)
        tx.send_heartbeat("degraded", ["camera_lost", "can_error"], 12.5)
        tx.send_affordances({"left": {"exists": True, "probability": 0.75, "distance_m": 3.5, "bearing_deg": 42.0}})
        for _ in range(5):
            writer.on_message_received(b.recv(1.0))
    finally:
        writer.stop()
        a.shutdown()
        b.shutdown()
    assert log.read_text().count("\n") == 5
    out = subprocess.run([str(VENV_BIN / "cantools"), "decode", "--single-line", str(protocol.DBC_PATH)],
                         stdin=log.open(), capture_output=True, text=True, check=True, timeout=60).stdout
    lines = out.splitlines()
    assert len(lines) == 5
    assert "TurnCommand(" in lines[0] and "Direction: right" in lines[0] and "Distance: 7.25 m" in lines[0]
    assert "Confidence: 0.5," in lines[0] and "Drivable: 5" in lines[0] and "Valid: 1" in lines[0]
    assert "Heartbeat(" in lines[1] and "State: degraded" in lines[1] and "FaultCameraLost: 1" in lines[1]
    assert "FaultCanError: 1" in lines[1] and "FaultOverrun: 0" in lines[1] and "Rate: 12.5 Hz" in lines[1]
    assert "AffordanceLeft(" in lines[3] and "Probability: 0.75" in lines[3] and "Bearing: 42.0 deg" in lines[3]
    # And the Python side reads the same file back through python-can's reader.
    rx = Receiver()
    assert [rx.feed(m).kind for m in can.LogReader(str(log))] == ["ok"] * 5


def test_a_failing_log_listener_does_not_stop_the_sender():
    """The candump log's disk fills up: the frame still went out, the send says so, and the
    failure is counted (before, the OSError escaped send and ended `tracenet controller-sim`)."""
    class FullDisk(can.Listener):
        def on_message_received(self, msg):
            raise OSError(28, "No space left on device")

    a = open_bus(interface="virtual", channel="bus-full-log")
    b = open_bus(interface="virtual", channel="bus-full-log")
    try:
        tx = Transmitter(a, listener=FullDisk())
        assert tx.send_turn_command("left", 3.0, 0.9, ("left",), True)
        assert tx.send_turn_command("left", 2.5, 0.9, ("left",), True)
        assert tx.sent == 2 and tx.errors == 0 and tx.counts["log_errors"] == 2
        assert "No space left on device" in tx.last_error
        assert Receiver().feed(b.recv(1.0)).kind == "ok"
    finally:
        a.shutdown()
        b.shutdown()
