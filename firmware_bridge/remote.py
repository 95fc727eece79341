"""A loopback-only CAN bridge between processes on one machine (no vcan needed).

python-can-remote serves a python-can bus over a websocket; each client connection gets its
own bus on the server's (virtual, by default) channel, so every client sees every other
client's frames. Its own default host is 0.0.0.0: here the host must be a loopback address
(127.0.0.1 unless told otherwise) and anything else is refused.

    with LoopbackBridge() as bridge:             # in-process, a server thread
        a = bridge.client(); b = bridge.client()  # can.Bus(interface="remote", channel=bridge.url)

    proc, url = spawn_loopback_bridge()          # a subprocess: python -m firmware_bridge.remote
    bus = open_bus(interface="remote", channel=url)

Clients in other processes: ``tracenet controller-sim --interface remote --channel ws://127.0.0.1:PORT/``.
"""
from __future__ import annotations

import argparse
import ipaddress
import itertools
import os
import select
import subprocess
import sys
import threading

from .bus import open_bus

LOOPBACK = "127.0.0.1"
_names = itertools.count()


def check_loopback(host: str) -> str:
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"the CAN bridge binds only to a loopback address (e.g. 127.0.0.1), not {host!r}")
    return host


class LoopbackBridge:
    """python-can-remote's RemoteServer on a loopback address, served from a daemon thread."""

    def __init__(self, host: str = LOOPBACK, port: int = 0, interface: str = "virtual", channel: str | None = None,
                 **bus_config):
        from can_remote.server import RemoteServer

        check_loopback(host)
        channel = channel or f"tracenet-bridge-{os.getpid()}-{next(_names)}"
        self.server = RemoteServer(host, port, interface=interface, channel=channel, **bus_config)
        self.host, self.port = self.server.server_address[:2]
        self.url = f"ws://{self.host}:{self.port}/"
        self._thread = threading.Thread(target=self.server.serve_forever, name="can-bridge", daemon=True)
        self._thread.start()

    def client(self, **kwargs):
        """A python-can bus connected to this bridge."""
        return open_bus(interface="remote", channel=self.url, **kwargs)

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self._thread.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def spawn_loopback_bridge(port: int = 0, interface: str = "virtual", channel: str | None = None,
                          timeout_s: float = 20.0) -> tuple[subprocess.Popen, str]:
    """Start ``python -m firmware_bridge.remote`` and return (process, ws:// URL).

    The caller terminates the process (``proc.terminate(); proc.wait()``)."""
    cmd = [sys.executable, "-m", "firmware_bridge.remote", "--port", str(port), "--interface", interface]
    if channel:
        cmd += ["--channel", channel]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline().strip() if ready else ""
    if not line.startswith("ws://"):
        proc.kill()
        proc.wait()
        raise OSError(f"CAN bridge did not start within {timeout_s:.0f} s (got {line!r})")
    return proc, line


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m firmware_bridge.remote",
                                description="Serve a python-can bus on a loopback websocket (python-can-remote).")
    p.add_argument("--host", default=LOOPBACK, help="loopback address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=0, help="TCP port (default: any free one; the URL is printed)")
    p.add_argument("--interface", default="virtual", help="python-can interface behind the bridge")
    p.add_argument("--channel", default=None, help="its channel")
    args = p.parse_args(argv)
    try:
        bridge = LoopbackBridge(args.host, args.port, args.interface, args.channel)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(bridge.url, flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
