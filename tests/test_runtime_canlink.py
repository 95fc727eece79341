"""runtime.canlink.CanLink on python-can's virtual bus: its E2E counters across a late open."""
import time

import can

import runtime.canlink as canlink
from firmware_bridge.protocol import RUNTIME_TX
from firmware_bridge.receiver import Receiver
from runtime.command import stop_command
from runtime.config import parse_config
from tests.runtime_harness import channel_name


def test_a_bus_that_opens_late_keeps_one_counter_sequence(monkeypatch):
    """The first open fails (can0 not up yet at boot); the first send opens it.  The frames the
    controller sees carry counters 0, 1, 2, 3 and pass its E2E check: the counter drawn before
    the bus opened is not drawn again from 0 by the new transmitter (which the controller would
    reject as a repeated counter)."""
    ch = channel_name()
    cfg = parse_config({"can": {"interface": "virtual", "channel": ch}}).can
    real, calls = canlink.open_bus, {"n": 0}

    def late(kwargs):
        calls["n"] += 1
        if calls["n"] == 1:
            raise canlink.CanOpenError("can0: no such device (not up yet)")
        return real(kwargs)

    monkeypatch.setattr(canlink, "open_bus", late)
    tap = can.Bus(interface="virtual", channel=ch)
    link = canlink.CanLink(cfg, log=lambda m: None)
    try:
        assert link.bus is None
        link._next_open = 0.0  # no backoff wait in the test
        for _ in range(5):
            link.send_command(stop_command("test"))
        rx, seen = Receiver(RUNTIME_TX), []
        deadline = time.monotonic() + 2.0
        while len(seen) < 4 and time.monotonic() < deadline:
            m = tap.recv(0.1)
            if m is not None:
                seen.append((m.data[1] & 0xF, rx.feed(m).kind))
    finally:
        link.close()
        tap.shutdown()
    assert [c for c, _ in seen] == [0, 1, 2, 3] and all(k == "ok" for _, k in seen), seen


def test_a_send_after_close_neither_sends_nor_reopens_the_bus(monkeypatch):
    """The daemon closes the link while its heartbeat thread, past the 0.5 s join, still sends:
    that send fails and opens nothing (before: it reopened a bus that nobody shut down)."""
    ch = channel_name()
    cfg = parse_config({"can": {"interface": "virtual", "channel": ch}}).can
    real, opened = canlink.open_bus, []
    monkeypatch.setattr(canlink, "open_bus", lambda kwargs: opened.append(real(kwargs)) or opened[-1])
    tap = can.Bus(interface="virtual", channel=ch)
    link = canlink.CanLink(cfg, log=lambda m: None)
    try:
        assert link.send_command(stop_command("test"))
        assert tap.recv(1.0) is not None
        link.close()
        link._next_open = 0.0
        for _ in range(cfg.reopen_after + 2):
            assert not link.send_heartbeat("running", [], 25.0)
        assert len(opened) == 1 and link.bus is None
        assert tap.recv(0.1) is None
    finally:
        link.close()
        tap.shutdown()


def test_the_navigators_intent_goes_stale_at_its_timeout_like_the_receivers_messages():
    cfg = parse_config({"can": {"interface": "virtual", "channel": channel_name()}}).can
    link = canlink.CanLink(cfg, log=lambda m: None)
    try:
        link._intent = ("left", 10.0)
        timeout_s = cfg.intent_timeout_ms / 1000.0
        assert link.intent(10.0 + timeout_s * 0.999) == "left"
        assert link.intent(10.0 + timeout_s) == cfg.default_intent  # Receiver.is_fresh: fresh while < timeout
        # a stop that goes stale stays a stop (it became the default "straight": fail-open)
        link._intent = ("stop", 20.0)
        assert link.intent(20.0 + timeout_s * 10) == "stop" and cfg.default_intent != "stop"
    finally:
        link.close()


def test_a_navigator_gone_silent_is_counted_as_a_timeout():
    """The receive thread checks the timeouts, so the stats show an intent outage while it
    lasts (before, only a frame arriving after it counted one)."""
    ch = channel_name()
    cfg = parse_config({"can": {"interface": "virtual", "channel": ch}}).can
    link = canlink.CanLink(cfg, log=lambda m: None)
    try:
        link.send_heartbeat("running", [], 25.0)   # opens the bus: the receive thread runs
        deadline = time.monotonic() + 3.0
        while link.rx.summary()["timeouts"].get("NavigatorIntent", 0) == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.rx.summary()["timeouts"].get("NavigatorIntent") == 1
    finally:
        link.close()


def test_a_bus_that_keeps_failing_is_reopened_each_time_but_logged_at_powers_of_two(monkeypatch):
    """A bus-off that lasts hours reopens about four times a second at the default reopen_after:
    one log line each was 14,000 an hour in the journal."""
    ch = channel_name()
    cfg = parse_config({"can": {"interface": "virtual", "channel": ch, "reopen_after": 1, "send_retries": 0}}).can
    logs = []
    link = canlink.CanLink(cfg, log=logs.append)

    def refuse(msg, timeout=None):
        raise can.CanOperationError("bus-off")
    try:
        for _ in range(20):
            if link.bus is not None:
                monkeypatch.setattr(link.bus, "send", refuse)
            assert not link.send_heartbeat("running", [], 25.0)
        assert link.counts["reopens"] == 20
        lines = [m for m in logs if "reopening the bus" in m]
        assert [int(m.split("(time ")[1].split(";")[0]) for m in lines] == [1, 2, 4, 8, 16]
    finally:
        link.close()
