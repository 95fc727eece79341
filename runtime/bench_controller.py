"""The bench's drive-controller process: firmware_bridge's simulated DriveController on a python-can
bus, recording the arrival time (time.monotonic, one clock for every process on the machine) of
each accepted frame and of each change of decision, so the bench can measure frame-to-controller
latency and fault-to-stop time.  The intent follows a schedule, to exercise every branch.

    python -m runtime.bench_controller --channel ws://127.0.0.1:PORT/ --out events.jsonl \
        --intents straight:3,left:3,right:3

Runs until SIGTERM/SIGINT; prints "ready" once its bus is open.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time


def parse_schedule(text: str):
    out = []
    for part in text.split(","):
        name, _, secs = part.partition(":")
        out.append((name.strip(), float(secs or 1e9)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.bench_controller")
    p.add_argument("--interface", default="remote")
    p.add_argument("--channel", required=True)
    p.add_argument("--out", required=True, help="JSON lines: one per accepted frame and per decision change")
    p.add_argument("--intents", default="straight", help="direction:seconds,... cycled (default straight)")
    args = p.parse_args(argv)

    from firmware_bridge.bus import open_bus
    from firmware_bridge.controller import DriveController
    from firmware_bridge.frames import Heartbeat, TurnCommand

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    schedule = parse_schedule(args.intents)
    bus = open_bus(interface=args.interface, channel=args.channel)
    ctl = DriveController(bus, intent=schedule[0][0])
    out = open(args.out, "w", buffering=1 << 16)
    print("ready", flush=True)
    step, step_end = 0, time.monotonic() + schedule[0][1]
    last_decision = None
    try:
        while not stop.is_set():
            msg = bus.recv(0.005)
            now = time.monotonic()
            if now >= step_end:
                step = (step + 1) % len(schedule)
                ctl.set_intent(schedule[step][0])
                step_end = now + schedule[step][1]
            if msg is not None:
                r = ctl.handle(msg, now)
                if r.ok and isinstance(r.value, TurnCommand):
                    v = r.value
                    out.write(json.dumps({"t": now, "turn": v.direction, "counter": v.counter, "valid": v.valid,
                                          "drivable": v.drivable, "intent": ctl.intent}) + "\n")
                elif r.ok and isinstance(r.value, Heartbeat):
                    out.write(json.dumps({"t": now, "heartbeat": r.value.state, "faults": list(r.value.faults)})
                              + "\n")
                elif not r.ok:
                    out.write(json.dumps({"t": now, "rejected": r.kind}) + "\n")
            d = ctl.tick(now)
            if (d.drive, d.reason) != last_decision:
                last_decision = (d.drive, d.reason)
                out.write(json.dumps({"t": now, "decision": d.drive, "reason": d.reason}) + "\n")
    finally:
        out.close()
        bus.shutdown()
        print(json.dumps(ctl.summary()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
