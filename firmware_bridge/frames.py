"""One function per TraceNet CAN frame, built from the DBC's signal names with cantools.

Build: ``turn_command``, ``affordance``/``affordances``, ``heartbeat``, ``navigator_intent``
return a protected ``can.Message`` (counter + E2E CRC already written). Continuous values
saturate at the DBC limits (a 900 m distance is sent as 655.35 m); names that are not in the
protocol and NaN raise ValueError, because they are bugs in the caller.

Parse: ``parse_turn_command``, ``parse_affordance``, ``parse_heartbeat``,
``parse_navigator_intent`` and ``parse`` (by ID) decode one frame into a frozen dataclass.
They do not check CRC or counter: that is the Receiver's job (firmware_bridge.receiver).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import can

from . import e2e
from .protocol import (AFFORDANCE_MESSAGES, BRANCHES, DIRECTIONS, FAULT_SIGNALS, FAULTS, STATES, database,
                       direction_code, drivable_mask, drivable_names, name_by_id, spec)


class FrameError(ValueError):
    """A frame that cannot be one of ours (wrong ID or length)."""


@dataclass(frozen=True, slots=True)
class TurnCommand:
    direction: str          # straight / left / right / stop
    distance_m: float       # to the commanded direction's attention centre
    confidence: float       # 0..1
    drivable: int           # bitmask straight=1, left=2, right=4
    valid: bool
    counter: int = 0

    @property
    def drivable_directions(self) -> tuple[str, ...]:
        return drivable_names(self.drivable)


@dataclass(frozen=True, slots=True)
class Affordance:
    direction: str          # straight / left / right (which frame it came in)
    exists: bool
    probability: float
    distance_m: float
    bearing_deg: float      # positive to the left
    counter: int = 0


@dataclass(frozen=True, slots=True)
class Heartbeat:
    state: str              # starting / running / degraded / fault
    faults: tuple[str, ...]  # subset of FAULTS, in FAULTS order
    rate_hz: float
    counter: int = 0


@dataclass(frozen=True, slots=True)
class NavigatorIntent:
    direction: str
    counter: int = 0


def _clamped(name: str, value, message: str, signal: str) -> float:
    value = float(value)
    if math.isnan(value):
        raise ValueError(f"{message}.{signal} ({name}) is NaN")
    sig = database().get_message_by_name(message).get_signal_by_name(signal)
    return min(max(value, sig.minimum), sig.maximum)


def quantise(value: float, scale: float, offset: float = 0.0) -> int:
    """Physical value -> raw integer exactly as cantools' C encoders with --use-round do:
    C round() of (value - offset) / scale, i.e. halves away from zero. Python's own round()
    (which cantools' Python encoder uses) sends halves to even, so 12.345 m would become raw
    1234 in Python and 1235 in C; quantising here keeps both sides byte-identical."""
    q = value / scale if offset == 0 else (value - offset) / scale
    a = abs(q)
    whole = math.floor(a)
    raw = whole + 1 if a - whole >= 0.5 else whole
    return int(raw) if q >= 0 else -int(raw)


def _build(message: str, signals: dict, counter: int) -> can.Message:
    s = spec(message)
    db_message = database().get_message_by_name(message)
    raw = {"Crc": 0, "Counter": 0}
    for name, value in signals.items():
        sig = db_message.get_signal_by_name(name)
        raw[name] = quantise(value, sig.scale, sig.offset) if sig.scale != 1 or sig.offset != 0 else int(value)
    data = bytearray(db_message.encode(raw, scaling=False, strict=True))
    e2e.protect(s.data_id, data, counter)
    return can.Message(arbitration_id=s.frame_id, data=data, is_extended_id=False, dlc=s.length)


def turn_command(direction: str, distance_m: float, confidence: float, drivable, valid: bool,
                 counter: int) -> can.Message:
    """The runtime's turn command (drivable: bitmask 0..7 or names like ("straight", "left"))."""
    return _build("TurnCommand", {
        "Direction": direction_code(direction),
        "Valid": 1 if valid else 0,
        "Distance": _clamped("distance_m", distance_m, "TurnCommand", "Distance"),
        "Confidence": _clamped("confidence", confidence, "TurnCommand", "Confidence"),
        "Drivable": drivable_mask(drivable),
    }, counter)


def affordance(direction: str, exists: bool, probability: float, distance_m: float, bearing_deg: float,
               counter: int) -> can.Message:
    """One branch of the complete affordances (one frame per direction: 0x110, 0x111, 0x112)."""
    if direction not in AFFORDANCE_MESSAGES:
        raise ValueError(f"affordance direction must be one of {', '.join(BRANCHES)}, got {direction!r}")
    name = AFFORDANCE_MESSAGES[direction]
    return _build(name, {
        "Exists": 1 if exists else 0,
        "Probability": _clamped("probability", probability, name, "Probability"),
        "Distance": _clamped("distance_m", distance_m, name, "Distance"),
        "Bearing": _clamped("bearing_deg", bearing_deg, name, "Bearing"),
    }, counter)


def affordances(branches: Mapping, counters) -> list[can.Message]:
    """All three affordance frames, straight/left/right.

    ``branches`` maps a direction to an Affordance or a mapping with exists, probability,
    distance_m, bearing_deg; a missing direction is sent as not existing. ``counters`` is one
    int for all three or a mapping direction -> counter.
    """
    out = []
    for d in BRANCHES:
        b = branches.get(d)
        if b is None:
            fields = {"exists": False, "probability": 0.0, "distance_m": 0.0, "bearing_deg": 0.0}
        elif isinstance(b, Affordance):
            fields = {"exists": b.exists, "probability": b.probability, "distance_m": b.distance_m,
                      "bearing_deg": b.bearing_deg}
        else:
            fields = {k: b[k] for k in ("exists", "probability", "distance_m", "bearing_deg")}
        counter = counters[d] if isinstance(counters, Mapping) else counters
        out.append(affordance(d, counter=counter, **fields))
    return out


def _fault_names(faults) -> tuple[str, ...]:
    names = [k for k, v in faults.items() if v] if isinstance(faults, Mapping) else list(faults)
    for n in names:
        if n not in FAULT_SIGNALS:
            raise ValueError(f"fault must be one of {', '.join(FAULTS)}, got {n!r}")
    return tuple(f for f in FAULTS if f in names)


def heartbeat(state: str, faults, rate_hz: float, counter: int) -> can.Message:
    """The runtime heartbeat (faults: names from FAULTS, or a mapping name -> bool)."""
    if state not in STATES:
        raise ValueError(f"heartbeat state must be one of {', '.join(STATES)}, got {state!r}")
    active = _fault_names(faults)
    signals = {sig: int(f in active) for f, sig in FAULT_SIGNALS.items()}
    signals["State"] = STATES.index(state)
    signals["Rate"] = _clamped("rate_hz", rate_hz, "Heartbeat", "Rate")
    return _build("Heartbeat", signals, counter)


def navigator_intent(direction: str, counter: int) -> can.Message:
    """The controller's (or planner's) wanted direction at the next junction."""
    return _build("NavigatorIntent", {"Direction": direction_code(direction)}, counter)


# --- parsing -------------------------------------------------------------------------------

def _decode(message: str, msg: can.Message) -> dict:
    s = spec(message)
    if msg.arbitration_id != s.frame_id or msg.is_extended_id:
        raise FrameError(f"frame 0x{msg.arbitration_id:X} is not {message} (0x{s.frame_id:X})")
    if len(msg.data) != s.length:
        raise FrameError(f"{message} must be {s.length} bytes, got {len(msg.data)}")
    return database().get_message_by_name(message).decode(bytes(msg.data), decode_choices=False, scaling=True)


def _turn_command(v) -> TurnCommand:
    return TurnCommand(DIRECTIONS[v["Direction"]], float(v["Distance"]), float(v["Confidence"]),
                       int(v["Drivable"]), bool(v["Valid"]), int(v["Counter"]))


def _affordance(direction: str):
    def build(v) -> Affordance:
        return Affordance(direction, bool(v["Exists"]), float(v["Probability"]), float(v["Distance"]),
                          float(v["Bearing"]), int(v["Counter"]))
    return build


def _heartbeat(v) -> Heartbeat:
    return Heartbeat(STATES[v["State"]], tuple(f for f, sig in FAULT_SIGNALS.items() if v[sig]),
                     float(v["Rate"]), int(v["Counter"]))


def _navigator_intent(v) -> NavigatorIntent:
    return NavigatorIntent(DIRECTIONS[v["Direction"]], int(v["Counter"]))


# Message name -> builds its dataclass from decoded (scaled, choices as raw codes) signal values.
FROM_SIGNALS = {
    "TurnCommand": _turn_command,
    **{name: _affordance(d) for d, name in AFFORDANCE_MESSAGES.items()},
    "Heartbeat": _heartbeat,
    "NavigatorIntent": _navigator_intent,
}


def parse_turn_command(msg: can.Message) -> TurnCommand:
    return _turn_command(_decode("TurnCommand", msg))


def parse_affordance(msg: can.Message) -> Affordance:
    name = message_name(msg.arbitration_id)
    if name not in FROM_SIGNALS or not name.startswith("Affordance"):
        raise FrameError(f"frame 0x{msg.arbitration_id:X} is not an affordance frame")
    return FROM_SIGNALS[name](_decode(name, msg))


def parse_heartbeat(msg: can.Message) -> Heartbeat:
    return _heartbeat(_decode("Heartbeat", msg))


def parse_navigator_intent(msg: can.Message) -> NavigatorIntent:
    return _navigator_intent(_decode("NavigatorIntent", msg))


PARSERS = {
    "TurnCommand": parse_turn_command,
    "AffordanceStraight": parse_affordance,
    "AffordanceLeft": parse_affordance,
    "AffordanceRight": parse_affordance,
    "Heartbeat": parse_heartbeat,
    "NavigatorIntent": parse_navigator_intent,
}


def message_name(frame_id: int) -> str | None:
    """DBC message name for an 11-bit ID, or None when the ID is not in the protocol."""
    return name_by_id().get(frame_id)


def parse(msg: can.Message):
    """Decode any TraceNet frame into its dataclass (no E2E checks)."""
    name = message_name(msg.arbitration_id) if not msg.is_extended_id else None
    if name is None:
        raise FrameError(f"frame 0x{msg.arbitration_id:X} is not in tracenet.dbc")
    return PARSERS[name](msg)


def __getattr__(name):
    # Transmitter lives in its own module; re-exported here lazily so that
    # ``from firmware_bridge.frames import Transmitter`` works without an import cycle.
    if name in ("Transmitter", "RollingCounter"):
        from . import transmitter

        return getattr(transmitter, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
