"""tracenet bench: the runtime daemon, a simulated drive controller and a CAN bus between them,
each its own process, on a drive log's frames at the camera rate (runtime/bench.py)."""
from tracenet.commands import finite_float

HELP = "bench the runtime daemon against a simulated drive controller over a loopback CAN bus"
DESCRIPTION = ("Run `tracenet run` as its own process on a drive log at the camera rate, the simulated drive "
               "controller in another, and firmware_bridge's loopback CAN bridge (127.0.0.1) between them. Reports "
               "frames processed/dropped, fps, frame-to-CAN latency, the commanded direction against the drive's "
               "truth, CPU and RSS; pulls the camera for a while to show the stop and the recovery.")


def add_arguments(p):
    p.add_argument("--model", help="ONNX model (default: a tiny test model, built with onnx from tests/)")
    p.add_argument("--drive", help="drive log to play (default: a generated one the tiny model can read)")
    p.add_argument("--seconds", type=finite_float, default=20.0, help="run time after READY=1 (default %(default)s)")
    p.add_argument("--pull-at", type=finite_float, default=None,
                   help="pull the camera this many seconds after READY (default: half-way; negative: never)")
    p.add_argument("--pull-for", type=finite_float, default=2.0, help="seconds the camera stays pulled (default 2)")
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime inference threads (default 1)")
    p.add_argument("--heavy", action="store_true",
                   help="tiny model with a realistic compute load (~0.5 GMAC per 628x314 frame)")
    p.add_argument("--out", default="runs/bench", help="output folder (default %(default)s)")


def run(args) -> int:
    from pathlib import Path

    from runtime.bench import BenchOptions, run_bench

    if args.seconds <= 0:
        raise ValueError(f"--seconds must be positive, got {args.seconds}")
    if args.threads < 1:
        raise ValueError(f"--threads must be at least 1, got {args.threads}")
    # the default pull (half-way, as run_bench does) is checked like an explicit one
    pull_at = args.seconds / 2 if args.pull_at is None else args.pull_at
    if pull_at >= 0 and args.pull_for <= 0:
        raise ValueError(f"--pull-for must be positive, got {args.pull_for:g}")
    if pull_at >= 0 and pull_at + args.pull_for >= args.seconds:
        raise ValueError("--pull-at + --pull-for must end before --seconds")
    run_bench(BenchOptions(Path(args.out), args.model, args.drive, args.seconds, args.pull_at, args.pull_for,
                           args.threads, args.heavy))
    print((Path(args.out) / "bench.md").read_text())
    return 0
