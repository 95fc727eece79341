"""Opening a CAN bus through python-can's own configuration.

``open_bus()`` with no arguments is ``can.Bus()``: python-can reads the interface and channel
from CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, $CAN_CONFIG, a config file (on Linux ~/can.conf,
/etc/can.conf, ~/.can, ~/.canrc: can.util.CONFIG_FILES) or the arguments given here, which win.
Tests use interface="virtual".
"""
from __future__ import annotations

from pathlib import Path

import can

BITRATE = 500_000  # the DBC's Baudrate


class BusError(ValueError):
    """The bus could not be opened (bad interface/channel/config): a one-line message."""


def open_bus(**kwargs) -> can.BusABC:
    """``can.Bus(**kwargs)`` minus None values; raises BusError with a readable message."""
    config = {k: v for k, v in kwargs.items() if v is not None}
    try:
        return can.Bus(**config)
    except (can.CanError, ImportError, NotImplementedError, OSError, ValueError, TypeError) as e:
        shown = ", ".join(f"{k}={v!r}" for k, v in config.items()) or "python-can configuration (env/config file)"
        raise BusError(f"cannot open CAN bus ({shown}): {type(e).__name__}: {e}") from e


def vcan_available(channel: str = "vcan0") -> tuple[bool, str]:
    """(True, "") when socketcan ``channel`` exists and is up, else (False, why not)."""
    if not hasattr(__import__("socket"), "AF_CAN"):
        return False, "this Python/OS has no AF_CAN sockets (socketcan needs Linux)"
    dev = Path("/sys/class/net") / channel
    if not dev.exists():
        has_module = Path("/sys/module/vcan").exists()
        hint = ("ip link add dev {0} type vcan && ip link set up {0}" if has_module
                else "the kernel has no vcan module loaded (modprobe vcan, then ip link add dev {0} type vcan)")
        return False, f"no {channel} interface: {hint.format(channel)}"
    try:
        flags = int((dev / "flags").read_text(), 16)
    except (OSError, ValueError):
        flags = 1
    if not flags & 1:
        return False, f"{channel} exists but is down (ip link set up {channel})"
    return True, ""
