"""A simulated drive controller: the firmware's behaviour, in Python, on any python-can bus.

It validates the runtime's frames (Receiver), applies the fail-safe (FailSafe: no valid turn
command for 200 ms, or heartbeat fault -> stop), sends the navigator intent every
NavigatorIntent cycle (100 ms) and reports what it would drive. ``tracenet controller-sim``
is a thin CLI around it; tests drive it in-process, frame by frame, with their own clock:

    ctl = DriveController(bus, intent="left", clock=fake_clock)
    ctl.handle(msg)       # one received frame -> RxResult
    ctl.tick()            # timeouts, intent, decision -> Decision
    ctl.poll(0.01)        # recv from the bus + handle + tick (what run() loops on)
"""
from __future__ import annotations

import json
import time
from collections import Counter

import can

from .failsafe import Decision, FailSafe
from .frames import Heartbeat, TurnCommand
from .protocol import DIRECTIONS, RUNTIME_TX, spec
from .receiver import RxResult, Receiver
from .transmitter import Transmitter


class DriveController:
    def __init__(self, bus: can.BusABC, intent: str = "straight", clock=time.monotonic, log=None, echo=None,
                 intent_period_s: float | None = None, recorder: can.Listener | None = None, sleep=time.sleep):
        if intent not in DIRECTIONS:
            raise ValueError(f"intent must be one of {', '.join(DIRECTIONS)}, got {intent!r}")
        self.bus = bus
        self.clock, self._sleep = clock, sleep
        self.log = log      # a text file: one JSON object per event
        self.echo = echo    # callable(str): human-readable lines (print)
        self.intent = intent
        self.intent_period_s = spec("NavigatorIntent").cycle_ms / 1000.0 if intent_period_s is None else intent_period_s
        self.receiver = Receiver(RUNTIME_TX, clock=clock)
        self.recorder = recorder  # a can.Listener (can.Logger("x.log") writes candump): every frame, both ways
        self.tx = Transmitter(bus, listener=recorder)
        self.failsafe = FailSafe()
        self.decision = Decision("stop", "no_command")
        self._logged_decision = None  # the first tick always reports its decision
        self.decisions: Counter = Counter()   # "drive/reason" -> ticks
        self.changes = 0
        self.bus_errors = 0
        self.log_errors = 0  # candump recorder or JSON log writes that failed (decisions go on)
        self._next_intent = None
        self._t0 = None

    # --- inputs ---------------------------------------------------------------------------
    def set_intent(self, direction: str):
        if direction not in DIRECTIONS:
            raise ValueError(f"intent must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
        self.intent = direction
        self._next_intent = None  # send the new intent at the next tick

    def handle(self, msg: can.Message, now: float | None = None) -> RxResult:
        now = self.clock() if now is None else now
        if self.recorder is not None:
            try:
                self.recorder.on_message_received(msg)
            except Exception:  # noqa: BLE001 - a full disk must not stop the decisions
                self.log_errors += 1
        result = self.receiver.feed(msg, now)
        if result.ok:
            if isinstance(result.value, TurnCommand):
                self.failsafe.on_turn_command(round(now * 1000), result.value)
            elif isinstance(result.value, Heartbeat):
                self.failsafe.on_heartbeat(result.value)
        else:
            self._event(now, "rejected", kind=result.kind, message=result.name, id=f"0x{msg.arbitration_id:X}",
                        data=bytes(msg.data).hex() if msg.data is not None else None)
        return result

    # --- outputs --------------------------------------------------------------------------
    def tick(self, now: float | None = None) -> Decision:
        now = self.clock() if now is None else now
        if self._t0 is None:
            self._t0 = now
        if self._next_intent is None or now >= self._next_intent:
            self.tx.send_navigator_intent(self.intent)
            self._next_intent = now + self.intent_period_s
        for name in self.receiver.check_timeouts(now):
            self._event(now, "timeout", message=name, say=f"timeout: no valid {name} for "
                        f"{spec(name).timeout_ms} ms")
        decision = self.failsafe.decide(round(now * 1000))
        if (decision.drive, decision.reason) != self._logged_decision:
            if self._logged_decision is not None:
                self.changes += 1
            self._logged_decision = (decision.drive, decision.reason)
            cmd = decision.command
            detail = f" distance {cmd.distance_m:.2f} m confidence {cmd.confidence:.2f}" if cmd else ""
            self._event(now, "decision", drive=decision.drive, reason=decision.reason,
                        distance_m=cmd.distance_m if cmd else None, confidence=cmd.confidence if cmd else None,
                        say=f"drive {decision.drive:8s} ({decision.reason}){detail}")
        self.decision = decision
        self.decisions[f"{decision.drive}/{decision.reason}"] += 1
        return decision

    def poll(self, timeout: float = 0.01) -> Decision:
        """Receive at most one frame (waiting up to ``timeout``), handle it, tick."""
        try:
            msg = self.bus.recv(timeout)
        except Exception as e:  # noqa: BLE001 - any driver failure: count it, keep the fail-safe running
            self.bus_errors += 1
            if self.bus_errors & (self.bus_errors - 1) == 0:  # the 1st, 2nd, 4th, ...: a dead bus is one line, not a flood
                self._event(self.clock(), "bus_error", error=f"{type(e).__name__}: {e}", count=self.bus_errors)
            # a driver that fails at once would make this loop spin a core: wait as recv would have
            self._sleep(timeout)
            msg = None
        if msg is not None:
            self.handle(msg)
        return self.tick()

    def run(self, duration_s: float | None = None, stop_event=None) -> dict:
        """Poll until ``duration_s`` passed (None: forever) or ``stop_event`` is set; returns summary()."""
        end = None if duration_s is None else self.clock() + duration_s
        while (end is None or self.clock() < end) and not (stop_event is not None and stop_event.is_set()):
            self.poll(0.01)
        return self.summary()

    def summary(self) -> dict:
        rx = self.receiver.summary()
        return {
            "intent": self.intent,
            "decision": {"drive": self.decision.drive, "reason": self.decision.reason},
            "decision_changes": self.changes,
            "decision_ticks": dict(self.decisions),
            "received": rx["frames"],
            "accepted": rx["accepted"],
            "rejected": rx["rejected"],
            "kinds": rx["kinds"],
            "timeouts": rx["timeouts"],
            "by_message": rx["by_message"],
            "sent": dict(self.tx.counts),
            "bus_errors": self.bus_errors,
            "log_errors": self.log_errors,
        }

    def _event(self, now: float, event: str, say: str | None = None, **fields):
        t = now - (self._t0 if self._t0 is not None else now)
        if self.log is not None:
            try:
                self.log.write(json.dumps({"t": round(t, 4), "event": event, **fields}) + "\n")
            except (OSError, ValueError):  # a full disk, a closed file: count it, go on deciding
                self.log_errors += 1
        if self.echo is not None and say is not None:
            self.echo(f"{t:8.3f}s  {say}")
