"""Command selection from the navigator's intent (the idea of CAL's conditional affordances):
the wanted direction if drivable, else straight if drivable, else stop."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    direction: str  # straight / left / right / stop
    distance_m: float  # to the commanded direction's attention centre (0 for stop)
    confidence: float  # its filtered probability (0 for stop)
    drivable: tuple  # every direction that is drivable now, in classes order
    valid: bool = True  # False: no usable prediction behind it (the controller treats it as none)
    reason: str = ""  # why a stop was chosen ("" when driving)


def select_command(filtered: dict, wanted: str) -> Command:
    """filtered: {direction: temporal.Filtered}; wanted: the navigator's intent (a direction or stop)."""
    drivable = tuple(d for d, f in filtered.items() if f.exists)
    if wanted == "stop":  # the navigator asks to stop (at the goal, say): that is not ours to overrule
        return Command("stop", 0.0, 0.0, drivable, True, "navigator wants stop")
    for choice in (wanted, "straight"):
        f = filtered.get(choice)
        if f is not None and f.exists:
            return Command(choice, f.distance_m, f.probability, drivable)
    return Command("stop", 0.0, 0.0, drivable, True, "nothing drivable")


def stop_command(reason: str) -> Command:
    """An explicit, valid stop: the controller stops at once instead of waiting for its timeout."""
    return Command("stop", 0.0, 0.0, (), True, reason)
