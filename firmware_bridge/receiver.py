"""Receiver: validates every incoming frame and counts each failure kind by name.

Modelled on opendbc's CANParser and panda's rx checks. Checks, in this order (the C twin,
firmware_bridge/c/tracenet_rx.c, applies the same order so both reject the same frames):

  error_frame / remote_frame   not a data frame
  fd_frame                     a CAN FD frame: the protocol is classic CAN only (Python only: the C
                               controller's classic CAN hardware never delivers one)
  unknown_id                   extended ID, or an ID this receiver does not listen to
  bad_length                   not the DBC length (8)
  bad_crc                      E2E profile 1 CRC-8 mismatch (data ID folded in)
  bad_counter                  counter 15 (profile 1 counts 0..14)
  out_of_range                 a signal's raw value outside its DBC [min|max]
  counter_repeated             same counter as the last accepted frame: rejected
  counter_out_of_order         counter step beyond max_delta_counter: rejected, and the
                               receiver resynchronises on it
  counter_sync                 the frame after an out-of-order one: rejected, resynchronising
                               again (profile 1's SyncCounter of 1), so that a sender stuck on
                               two frames in turn never passes; the one after it passes
  counter_skipped              step 2..max_delta_counter: frames were lost; ACCEPTED
  ok                           ACCEPTED
  malformed                    not a can.Message at all (data None, ...): never from a real bus

The first frame is accepted with any counter; the first frame after a timeout with any counter
but the last one and those of the last two accepted frames (a verbatim repeat, or two frames
repeated in turn, stay counter_repeated).
A message times out when no frame was accepted for its RxTimeoutMs (counted once per outage
as "timeout" in ``counts`` and per message in ``timeouts``). ``feed`` never raises on
anything a bus can deliver.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import can

from . import e2e
from .frames import FROM_SIGNALS
from .protocol import database, specs

ACCEPTED = ("ok", "counter_skipped")
REJECTED = ("error_frame", "remote_frame", "fd_frame", "unknown_id", "bad_length", "bad_crc", "bad_counter",
            "out_of_range", "counter_repeated", "counter_out_of_order", "counter_sync", "malformed")
KINDS = ACCEPTED + REJECTED


@dataclass(frozen=True, slots=True)
class RxResult:
    kind: str                 # one of KINDS
    name: str | None = None   # DBC message name, None when the ID is not ours
    value: object = None      # the parsed dataclass (TurnCommand, ...) when accepted

    @property
    def ok(self) -> bool:
        return self.kind in ACCEPTED


@dataclass
class _Track:
    """Per-message receive state."""

    spec: object
    db_message: object
    ranges: tuple            # (signal name, raw min, raw max) that can actually fail
    scales: tuple            # (signal name, scale, offset)
    last_counter: int | None = None
    ok_counters: tuple = ()   # the counters of the last two accepted frames
    last_ok_ms: int | None = None
    sync_pending: bool = False   # after counter_out_of_order: the next in-step frame only resynchronises
    timed_out: bool = False
    latest: object = None
    counts: Counter = field(default_factory=Counter)
    timeouts: int = 0


def _raw_limits(sig):
    """Raw [min, max] the way cantools' C generator computes its *_is_in_range checks."""
    lo_type = -(2 ** (sig.length - 1)) if sig.is_signed else 0
    hi_type = (2 ** (sig.length - 1)) - 1 if sig.is_signed else (2 ** sig.length) - 1
    lo = round(sig.scaled_to_raw(sig.minimum)) if sig.minimum is not None else lo_type
    hi = round(sig.scaled_to_raw(sig.maximum)) if sig.maximum is not None else hi_type
    return lo, hi, lo_type, hi_type


def _make_track(spec) -> _Track:
    m = database().get_message_by_name(spec.name)
    ranges, scales = [], []
    for sig in m.signals:
        if sig.name in ("Crc", "Counter"):
            continue
        lo, hi, lo_type, hi_type = _raw_limits(sig)
        if lo > lo_type or hi < hi_type:
            ranges.append((sig.name, lo, hi))
        scales.append((sig.name, sig.scale, sig.offset))
    return _Track(spec, m, tuple(ranges), tuple(scales))


class Receiver:
    """Validate frames for ``messages`` (DBC names; default: all of them)."""

    def __init__(self, messages=None, clock=time.monotonic):
        names = list(specs()) if messages is None else list(messages)
        self._clock = clock
        self._tracks: dict[int, _Track] = {}
        self._by_name: dict[str, _Track] = {}
        for name in names:
            s = specs().get(name)
            if s is None:
                raise ValueError(f"unknown message {name!r}; known: {', '.join(specs())}")
            t = _make_track(s)
            self._tracks[s.frame_id] = t
            self._by_name[name] = t
        self.counts: Counter = Counter()     # kind -> frames, plus "timeout" -> outages
        self.frames = 0
        self._start_ms: int | None = None

    # --- time -----------------------------------------------------------------------------
    def _now_ms(self, now) -> int:
        ms = round((self._clock() if now is None else now) * 1000.0)
        if self._start_ms is None:
            self._start_ms = ms
        return ms

    # --- frames ---------------------------------------------------------------------------
    def feed(self, msg: can.Message, now: float | None = None) -> RxResult:
        """Validate one frame received at ``now`` (seconds, default the clock)."""
        return self.feed_at_ms(msg, self._now_ms(now))

    def feed_at_ms(self, msg: can.Message, now_ms: int) -> RxResult:
        if self._start_ms is None:
            self._start_ms = now_ms
        try:
            result = self._check(msg, now_ms)
        except Exception as e:  # noqa: BLE001 - a receiver must survive anything; count it
            result = RxResult("malformed", None, repr(e))
        self.frames += 1
        self.counts[result.kind] += 1
        if result.name is not None:
            self._by_name[result.name].counts[result.kind] += 1
        return result

    def _check(self, msg: can.Message, now_ms: int) -> RxResult:
        if msg.is_error_frame:
            return RxResult("error_frame")
        if msg.is_remote_frame:
            return RxResult("remote_frame")
        if getattr(msg, "is_fd", False):  # the protocol is classic CAN (the DBC's BusType)
            return RxResult("fd_frame")
        t = None if msg.is_extended_id else self._tracks.get(msg.arbitration_id)
        if t is None:
            return RxResult("unknown_id")
        name = t.spec.name
        data = bytes(msg.data)
        if len(data) != t.spec.length:
            return RxResult("bad_length", name)
        if e2e.e2e_crc(t.spec.data_id, data) != data[0]:
            return RxResult("bad_crc", name)
        counter = data[1] & 0x0F
        if counter > e2e.COUNTER_MAX:
            return RxResult("bad_counter", name)
        raw = t.db_message.decode(data, decode_choices=False, scaling=False)
        for sig, lo, hi in t.ranges:
            if not lo <= raw[sig] <= hi:
                return RxResult("out_of_range", name)

        kind = "ok"
        # a declared outage (by check_timeouts(), or seen here by an earlier frame) holds until a
        # frame is accepted, even for a frame stamped before the last accepted one (as C's latch)
        outage = t.last_ok_ms is not None and (t.timed_out or now_ms - t.last_ok_ms >= t.spec.timeout_ms)
        if outage:
            self._mark_timeout(t)  # an outage that check_timeouts() did not see: count it once
        if t.last_counter is not None:
            delta = e2e.counter_delta(counter, t.last_counter)
            if delta == 0 or (outage and counter in t.ok_counters):
                # Even after an outage: a frame repeated verbatim (stuck node, cyclic "last value"),
                # or one of two repeated in turn, must never pass as new, or it refreshes the
                # fail-safe every RxTimeoutMs.
                return RxResult("counter_repeated", name)
            if not outage:  # after an outage any other counter starts the sequence over
                if delta > t.spec.max_delta_counter:
                    t.last_counter = counter  # resynchronise on it ...
                    t.sync_pending = True
                    return RxResult("counter_out_of_order", name)
                if t.sync_pending:  # ... and trust the sequence one frame later
                    t.last_counter, t.sync_pending = counter, False
                    return RxResult("counter_sync", name)
                if delta > 1:
                    kind = "counter_skipped"

        values = {s: raw[s] * scale + offset for s, scale, offset in t.scales}
        values["Counter"] = counter
        value = FROM_SIGNALS[name](values)
        t.last_counter = counter
        t.ok_counters = (*t.ok_counters[-1:], counter)
        t.last_ok_ms = now_ms
        t.sync_pending = False
        t.timed_out = False
        t.latest = value
        return RxResult(kind, name, value)

    # --- timeouts -------------------------------------------------------------------------
    def _mark_timeout(self, t: _Track):
        if not t.timed_out:
            t.timed_out = True
            t.timeouts += 1
            self.counts["timeout"] += 1

    def check_timeouts(self, now: float | None = None) -> list[str]:
        """Names of messages that timed out since the last call (each outage reported once).

        A message never received times out RxTimeoutMs after the receiver's first use."""
        now_ms = self._now_ms(now)
        out = []
        for name, t in self._by_name.items():
            since = t.last_ok_ms if t.last_ok_ms is not None else self._start_ms
            if not t.timed_out and now_ms - since >= t.spec.timeout_ms:
                self._mark_timeout(t)
                out.append(name)
        return out

    def is_fresh(self, name: str, now: float | None = None) -> bool:
        """True when ``name`` had an accepted frame within its timeout and no outage was declared
        since; a time before that frame is not fresh (as C, whose uint32 difference wraps there)."""
        t = self._by_name[name]
        return (t.last_ok_ms is not None and not t.timed_out
                and 0 <= self._now_ms(now) - t.last_ok_ms < t.spec.timeout_ms)

    def latest(self, name: str):
        """The last accepted value of ``name`` (a frames dataclass), or None."""
        return self._by_name[name].latest

    def age_s(self, name: str, now: float | None = None) -> float | None:
        t = self._by_name[name]
        return None if t.last_ok_ms is None else (self._now_ms(now) - t.last_ok_ms) / 1000.0

    @property
    def accepted(self) -> int:
        return sum(self.counts[k] for k in ACCEPTED)

    @property
    def rejected(self) -> int:
        return sum(self.counts[k] for k in REJECTED)

    def summary(self) -> dict:
        """Counts for logs and JSON: every kind appears, zero or not."""
        return {
            "frames": self.frames,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "kinds": {k: self.counts[k] for k in KINDS},
            "timeouts": {n: t.timeouts for n, t in self._by_name.items()},
            "by_message": {n: {k: t.counts[k] for k in KINDS if t.counts[k]} for n, t in self._by_name.items()},
        }
