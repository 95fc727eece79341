"""The systemd notify protocol, without a dependency: one datagram per message to the AF_UNIX
socket named by $NOTIFY_SOCKET (a path, or an abstract socket when it starts with '@').

The daemon sends READY=1 once (model loaded and the first frame processed), WATCHDOG=1 only
while frames are processed on time, STATUS=<state, fps> about once a second and STOPPING=1 at
shutdown.  Outside systemd ($NOTIFY_SOCKET unset) every call is a no-op.
"""
from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None, env=os.environ):
        address = env.get("NOTIFY_SOCKET") if address is None else address
        self.address = None
        if address:
            self.address = "\0" + address[1:] if address.startswith("@") else address
        # one socket for the frame loop and the heartbeat thread (sendto is thread-safe)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) if self.address else None
        self.errors = 0
        # $WATCHDOG_USEC (and $WATCHDOG_PID, when set, naming this process) enable the watchdog
        usec, pid = env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID")
        self.watchdog_s = int(usec) / 1e6 if usec and usec.isdigit() and (not pid or pid == str(os.getpid())) \
            else None
        self._last_watchdog = None

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, text: str) -> bool:
        """Send one message (e.g. "READY=1\nSTATUS=running"); False if it could not be sent."""
        if self.sock is None:
            return False
        try:
            self.sock.sendto(text.encode(), self.address)
            return True
        except OSError:
            self.errors += 1  # systemd gone or socket full: never a reason to stop driving
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def watchdog(self, now: float) -> bool:
        """WATCHDOG=1, at most four times per watchdog interval (systemd needs one per interval)."""
        if self.address is None:
            return False
        interval = self.watchdog_s / 4 if self.watchdog_s else 0.5
        if self._last_watchdog is not None and now - self._last_watchdog < interval:
            return False
        self._last_watchdog = now
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self):
        if self.sock is not None:
            self.sock.close()
            self.sock = None
