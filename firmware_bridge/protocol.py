"""The TraceNet CAN protocol as loaded from firmware_bridge/tracenet.dbc (the one definition).

Names used across the Python API, the docs and the C code:
  DIRECTIONS  "straight", "left", "right", "stop" (raw 0..3)
  STATES      "starting", "running", "degraded", "fault" (raw 0..3)
  FAULTS      "camera_lost", "stale_frame", "model_error", "overrun", "can_error"
  DRIVABLE_BITS  straight=1, left=2, right=4 (the turn command's Drivable bitmask)
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

DBC_PATH = Path(__file__).with_name("tracenet.dbc")

DIRECTIONS = ("straight", "left", "right", "stop")
BRANCHES = ("straight", "left", "right")  # the three affordance directions, CLASSES order
STATES = ("starting", "running", "degraded", "fault")
FAULTS = ("camera_lost", "stale_frame", "model_error", "overrun", "can_error")
DRIVABLE_BITS = {"straight": 1, "left": 2, "right": 4}

# DBC signal name of each heartbeat fault bit.
FAULT_SIGNALS = {
    "camera_lost": "FaultCameraLost",
    "stale_frame": "FaultStaleFrame",
    "model_error": "FaultModelError",
    "overrun": "FaultOverrun",
    "can_error": "FaultCanError",
}
AFFORDANCE_MESSAGES = {b: f"Affordance{b.capitalize()}" for b in BRANCHES}

# Which side sends what: a Receiver on the controller listens to RUNTIME_TX, the runtime to CONTROLLER_TX.
RUNTIME_TX = ("TurnCommand", "AffordanceStraight", "AffordanceLeft", "AffordanceRight", "Heartbeat")
CONTROLLER_TX = ("NavigatorIntent",)


@dataclass(frozen=True)
class MessageSpec:
    """What the E2E layer needs about one message, read from the DBC's attributes."""

    name: str
    frame_id: int
    length: int
    data_id: int      # E2EDataID: folded into the CRC so a frame cannot pass as another message
    cycle_ms: int     # GenMsgCycleTime: nominal period
    timeout_ms: int   # RxTimeoutMs: a receiver reports a timeout after this long without a valid frame

    @property
    def max_delta_counter(self) -> int:
        """Largest counter step still accepted (frames lost in between): the frames that fit in
        one timeout. Beyond it the frame is out of order (a replay or a stale frame)."""
        return max(2, self.timeout_ms // self.cycle_ms) if self.cycle_ms else 2


@functools.lru_cache(maxsize=None)
def database():
    """The cantools database (loaded once, strict)."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH), strict=True)


def _attribute(message, name: str) -> int:
    try:
        return int(message.dbc.attributes[name].value)
    except KeyError:
        raise ValueError(f"{DBC_PATH}: message {message.name} has no {name} attribute") from None


@functools.lru_cache(maxsize=None)
def specs() -> dict[str, MessageSpec]:
    """Message name -> MessageSpec, in DBC order."""
    out = {}
    for m in database().messages:
        out[m.name] = MessageSpec(m.name, m.frame_id, m.length, _attribute(m, "E2EDataID"),
                                  int(m.cycle_time or 0), _attribute(m, "RxTimeoutMs"))
    return out


@functools.lru_cache(maxsize=None)
def name_by_id() -> dict[int, str]:
    """11-bit frame ID -> message name."""
    return {s.frame_id: s.name for s in specs().values()}


def spec(name: str) -> MessageSpec:
    try:
        return specs()[name]
    except KeyError:
        raise ValueError(f"unknown message {name!r}; known: {', '.join(specs())}") from None


def direction_code(direction: str) -> int:
    try:
        return DIRECTIONS.index(direction)
    except ValueError:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}") from None


def drivable_mask(drivable) -> int:
    """An int bitmask 0..7, or an iterable of branch names -> the Drivable bitmask."""
    if isinstance(drivable, int):
        if not 0 <= drivable <= 7:
            raise ValueError(f"drivable bitmask must be 0..7, got {drivable}")
        return drivable
    mask = 0
    for name in drivable:
        if name not in DRIVABLE_BITS:
            raise ValueError(f"drivable directions must be among {', '.join(DRIVABLE_BITS)}, got {name!r}")
        mask |= DRIVABLE_BITS[name]
    return mask


def drivable_names(mask: int) -> tuple[str, ...]:
    return tuple(name for name, bit in DRIVABLE_BITS.items() if mask & bit)
