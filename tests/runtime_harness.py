"""Running the daemon in tests: a config, the daemon in a thread, and a tap on its CAN bus that
validates every frame the way the drive controller does (firmware_bridge's Receiver)."""
from __future__ import annotations

import itertools
import os
import threading
import time
from dataclasses import replace

import can

from runtime.config import parse_config
from runtime.daemon import Daemon

_names = itertools.count()


def channel_name() -> str:
    return f"tracenet-test-{os.getpid()}-{next(_names)}"


def make_config(model, source, channel, **sections):
    """A RuntimeConfig on a python-can virtual channel; sections: {"camera": {...}, ...} overrides."""
    data = {"model": {"path": str(model), "warmup_runs": 1},
            "camera": {"source": str(source), "retry_initial_s": 0.05, "retry_max_s": 0.2},
            "can": {"interface": "virtual", "channel": channel}}
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return parse_config(data, "test")


class BusTap:
    """Everything the daemon sends, with receive times, validated by a Receiver; optionally sends the
    navigator intent every 100 ms like the controller does."""

    def __init__(self, channel, intent=None):
        from firmware_bridge.protocol import RUNTIME_TX
        from firmware_bridge.receiver import Receiver
        from firmware_bridge.transmitter import Transmitter

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.rx = Receiver(RUNTIME_TX)
        self.tx = Transmitter(self.bus)
        self.intent = intent
        self.events = []  # (monotonic time, RxResult) of every frame
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        next_intent = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.intent is not None and now >= next_intent:
                self.tx.send_navigator_intent(self.intent)
                next_intent = now + 0.1
            msg = self.bus.recv(0.01)
            if msg is not None:
                t = time.monotonic()
                r = self.rx.feed(msg, t)
                with self._lock:
                    self.events.append((t, r))

    def of(self, name, since=None):
        """[(time, value)] of accepted frames of one message."""
        with self._lock:
            ev = list(self.events)
        return [(t, r.value) for t, r in ev if r.ok and r.name == name and (since is None or t >= since)]

    def commands(self, since=None):
        return self.of("TurnCommand", since)

    def heartbeats(self, since=None):
        return self.of("Heartbeat", since)

    def wait_for(self, predicate, timeout=5.0, what="condition"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            time.sleep(0.01)
        raise AssertionError(f"timed out waiting for {what}")

    def close(self):
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()


class DaemonThread:
    """Daemon(cfg).run() in a thread (signals are the subprocess tests' business)."""

    def __init__(self, cfg, **kwargs):
        self.daemon = Daemon(cfg, log=self.log, **kwargs)
        self.logs = []
        self.rc = None
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def log(self, msg):
        self.logs.append(msg)

    def _run(self):
        try:
            self.rc = self.daemon.run()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            self.error = e

    def __enter__(self):
        self.thread.start()
        return self

    def stop(self, timeout=2.0):
        self.daemon.request_stop("test")
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "daemon did not stop"
        if self.error is not None:
            raise self.error

    def __exit__(self, *exc):
        if self.thread.is_alive():
            self.stop()


def with_camera(cfg, **values):
    return replace(cfg, camera=replace(cfg.camera, **values))


def run_to_end(cfg, channel, timeout=5.0, settle=0.05, **daemon_kwargs):
    """Run the daemon on a bounded source until it ends, with a BusTap listening throughout.
    Returns (DaemonThread, BusTap); the tap is closed, its recorded frames stay readable."""
    tap = BusTap(channel)
    try:
        with DaemonThread(cfg, **daemon_kwargs) as d:
            d.thread.join(timeout)
        time.sleep(settle)  # the last frames reach the tap
    finally:
        tap.close()
    return d, tap
