"""Transmitter: per-message rolling counters and sends that never raise on bus errors.

    tx = Transmitter(bus)
    ok = tx.send_turn_command("left", 3.2, 0.91, drivable=("straight", "left"), valid=True)

A send that fails (can.CanError, OSError, or whatever else a driver's send raises) is counted in
``tx.errors`` / ``tx.counts`` and returns False, so the runtime degrades (its heartbeat can
report can_error) instead of crashing. The counter still advances: the receiver sees a
skipped counter (accepted) rather than a repeated one (rejected) if a failed frame did reach
the bus after all. A listener that fails (the candump log's disk full) is counted in
``tx.counts["log_errors"]``; the send still returns True, since the frame went out.
"""
from __future__ import annotations

import threading
import time
from collections import Counter

import can

from . import e2e, frames
from .protocol import AFFORDANCE_MESSAGES, BRANCHES


class RollingCounter:
    """E2E profile 1 counters, one per message name: 0, 1, ..., 14, 0, ..."""

    def __init__(self):
        self._next: dict[str, int] = {}

    def next(self, message: str) -> int:
        value = self._next.get(message, 0)
        self._next[message] = (value + 1) % e2e.COUNTER_MODULO
        return value


class Transmitter:
    def __init__(self, bus: can.BusABC, send_timeout_s: float = 0.005, listener: can.Listener | None = None):
        self.bus = bus
        self.listener = listener  # e.g. can.Logger("run.log"): sees every frame that went out
        # Short send timeout: a full TX queue (bus off, unplugged cable) must not stall the frame loop.
        self.send_timeout_s = send_timeout_s
        self.counters = RollingCounter()
        self.counts: Counter = Counter()  # "sent", "errors", and "<Message>.sent" / "<Message>.errors"
        self.last_error: str | None = None
        self._lock = threading.Lock()  # heartbeat thread and frame loop share one transmitter

    @property
    def errors(self) -> int:
        return self.counts["errors"]

    @property
    def sent(self) -> int:
        return self.counts["sent"]

    def send(self, name: str, msg: can.Message) -> bool:
        """Send an already built frame; False (and counted) on a bus error."""
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except Exception as e:  # noqa: BLE001 - drivers raise more than CanError (python-can-remote:
            # WebsocketClosed, a plain Exception); any failure of bus.send is a bus error here
            self.counts["errors"] += 1
            self.counts[f"{name}.errors"] += 1
            self.last_error = f"{name}: {type(e).__name__}: {e}"
            return False
        self.counts["sent"] += 1
        self.counts[f"{name}.sent"] += 1
        if self.listener is not None:
            msg.is_rx = False
            msg.timestamp = msg.timestamp or time.time()
            try:
                self.listener.on_message_received(msg)
            except Exception as e:  # noqa: BLE001 - a full disk under the candump log must not
                # stop the sender: the frame went out; the log misses it and says so in the counts
                self.counts["log_errors"] += 1
                self.last_error = f"{name}: log: {type(e).__name__}: {e}"
        return True

    def send_turn_command(self, direction: str, distance_m: float, confidence: float, drivable,
                          valid: bool = True) -> bool:
        with self._lock:
            msg = frames.turn_command(direction, distance_m, confidence, drivable, valid,
                                      self.counters.next("TurnCommand"))
            return self.send("TurnCommand", msg)

    def send_affordances(self, branches) -> bool:
        """All three affordance frames (see frames.affordances); True only if all three went out."""
        with self._lock:
            counters = {d: self.counters.next(AFFORDANCE_MESSAGES[d]) for d in BRANCHES}
            msgs = frames.affordances(branches, counters)
            results = [self.send(AFFORDANCE_MESSAGES[d], m) for d, m in zip(BRANCHES, msgs)]
            return all(results)

    def send_heartbeat(self, state: str, faults=(), rate_hz: float = 0.0) -> bool:
        with self._lock:
            msg = frames.heartbeat(state, faults, rate_hz, self.counters.next("Heartbeat"))
            return self.send("Heartbeat", msg)

    def send_navigator_intent(self, direction: str) -> bool:
        with self._lock:
            msg = frames.navigator_intent(direction, self.counters.next("NavigatorIntent"))
            return self.send("NavigatorIntent", msg)
