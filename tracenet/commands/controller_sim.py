"""tracenet controller-sim: a simulated drive controller on any python-can bus."""
import os
import sys

from tracenet.commands import check_output_file, finite_float

HELP = "simulated drive controller: validate the runtime's CAN frames, fail-safe, send the navigator intent"
DESCRIPTION = (
    "Listen to the runtime's frames on a CAN bus, validate them (length, E2E CRC, counter, timeouts), "
    "apply the fail-safe (no valid turn command for 200 ms, or heartbeat fault -> stop), send the "
    "navigator intent every 100 ms and print what the drive controller would do. The bus comes from "
    "--interface/--channel or python-can's own configuration (CAN_INTERFACE, CAN_CHANNEL, ~/can.conf or "
    "/etc/can.conf). "
    "On exit (after --duration, Ctrl-C or SIGTERM) prints frames received/rejected by kind.")


def add_arguments(p):
    p.add_argument("--interface",
                   help="python-can interface (virtual, socketcan, remote, ...); default: python-can config")
    p.add_argument("--channel", help="channel (vcan0, a virtual channel name, ws://127.0.0.1:PORT/ for remote)")
    p.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (the protocol uses 500000)")
    p.add_argument("--can-context", metavar="NAME",
                   help="python-can config section / CAN_*_NAME environment suffix to read the bus from")
    p.add_argument("--intent", default="straight", choices=("straight", "left", "right", "stop"),
                   help="direction wanted at the next junction (default straight)")
    p.add_argument("--duration", type=finite_float, metavar="S", help="stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--log", metavar="FILE", help="write every event (decisions, rejections, timeouts) as JSON lines")
    p.add_argument("--candump", metavar="FILE.log", help="record every frame (received and sent) as a candump .log")
    p.add_argument("--summary-json", metavar="FILE", help="write the final counts as JSON")
    p.add_argument("--quiet", action="store_true", help="do not print decisions as they change")


def _write_atomic(path, text):
    import os
    import tempfile

    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{os.path.basename(path)}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)



def _finish(partial: str, final: str, finished: bool) -> None:
    """Give a complete output its name; keep an incomplete one as it is, and say so."""
    if finished:
        os.replace(partial, final)
    else:
        print(f"kept {partial}: the run failed, so it holds what came before the error", file=sys.stderr)


def run(args) -> int:
    import json
    import signal
    import threading

    from firmware_bridge.bus import open_bus
    from firmware_bridge.controller import DriveController

    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if args.bitrate is not None and args.bitrate <= 0:
        raise ValueError(f"--bitrate must be positive (the protocol uses 500000), got {args.bitrate}")
    for option, path in (("--log", args.log), ("--candump", args.candump), ("--summary-json", args.summary_json)):
        check_output_file(option, path)
    import can

    bus = open_bus(interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                   config_context=args.can_context)
    recorder = log = None
    stop = threading.Event()
    log_tmp = f"{args.log}.partial" if args.log else None
    finished = False
    previous = None
    try:
        # inside the try: off the main thread signal.signal raises, and the bus must still be shut
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        recorder = can.Logger(f"{args.candump}.partial.log") if args.candump else None
        log = open(log_tmp, "w") if log_tmp else None
        ctl = DriveController(bus, intent=args.intent, log=log, echo=None if args.quiet else print, recorder=recorder)
        print(f"controller-sim on {bus.channel_info}, intent {args.intent}"
              + (f", for {args.duration:g} s" if args.duration else ", Ctrl-C to stop"), flush=True)
        try:
            summary = ctl.run(args.duration, stop_event=stop)
        except KeyboardInterrupt:
            summary = ctl.summary()
        finished = True
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        bus.shutdown()
        # a run that failed keeps its outputs under .partial: complete-looking names would hide
        # that the log stops where the error struck
        if log is not None:
            log.close()
            _finish(log_tmp, args.log, finished)
        if recorder is not None:
            recorder.stop()
            _finish(f"{args.candump}.partial.log", args.candump, finished)

    kinds = {k: v for k, v in summary["kinds"].items() if v}
    print(f"received {summary['received']} frames: {summary['accepted']} accepted, {summary['rejected']} rejected")
    for kind, n in kinds.items():
        print(f"  {kind:22s} {n}")
    timeouts = {k: v for k, v in summary["timeouts"].items() if v}
    if timeouts:
        print("  timeouts: " + ", ".join(f"{k} {v}" for k, v in timeouts.items()))
    print(f"sent {summary['sent'].get('sent', 0)} navigator intents, {summary['sent'].get('errors', 0)} send errors; "
          f"final decision: {summary['decision']['drive']} ({summary['decision']['reason']})")
    if args.summary_json:
        _write_atomic(args.summary_json, json.dumps(summary, indent=2) + "\n")
    return 0
