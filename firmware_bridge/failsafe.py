"""The drive controller's stop rule (C twin: firmware_bridge/c/tracenet_failsafe.c).

Stop when no valid turn command (accepted by the Receiver and Valid set) arrived for the
TurnCommand RxTimeoutMs (200 ms), or when the last accepted heartbeat said "fault" (latched
until a heartbeat with another state arrives). Reasons, in the order they are tested:
"heartbeat_fault", "no_command", "command_timeout", "commanded_stop"; "command" when driving.
Time is integer milliseconds so that Python and C agree to the millisecond at the boundary.
"""
from __future__ import annotations

from dataclasses import dataclass

from .frames import Heartbeat, TurnCommand
from .protocol import spec

REASONS = ("command", "heartbeat_fault", "no_command", "command_timeout", "commanded_stop")


@dataclass(frozen=True, slots=True)
class Decision:
    drive: str                       # straight / left / right / stop
    reason: str                      # one of REASONS
    command: TurnCommand | None = None  # the valid command being followed (or that ran out)


class FailSafe:
    def __init__(self, command_timeout_ms: int | None = None):
        self.command_timeout_ms = spec("TurnCommand").timeout_ms if command_timeout_ms is None else command_timeout_ms
        self.last_valid_ms: int | None = None
        self.command: TurnCommand | None = None
        self.heartbeat_fault = False
        self.expired = False  # latched by decide() until the next valid command, as in C

    def on_turn_command(self, now_ms: int, command: TurnCommand):
        """An accepted turn command; an invalid one does not refresh the timer."""
        if command.valid:
            self.last_valid_ms = now_ms
            self.command = command
            self.expired = False

    def on_heartbeat(self, heartbeat: Heartbeat):
        self.heartbeat_fault = heartbeat.state == "fault"

    def decide(self, now_ms: int) -> Decision:
        # Latch the timeout first (also under a heartbeat fault): once expired, a tick stamped
        # earlier (an interrupt's stamp against the loop's clock) must not drive the command again.
        if self.last_valid_ms is not None and now_ms - self.last_valid_ms >= self.command_timeout_ms:
            self.expired = True
        if self.heartbeat_fault:
            return Decision("stop", "heartbeat_fault", self.command)
        if self.last_valid_ms is None:
            return Decision("stop", "no_command")
        if self.expired:
            return Decision("stop", "command_timeout", self.command)
        if self.command.direction == "stop":
            return Decision("stop", "commanded_stop", self.command)
        return Decision(self.command.direction, "command", self.command)
