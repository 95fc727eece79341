"""Generation speed of the synthetic campus (docs/benchmarks.md, "Synthetic campus").

    .venv/bin/python bench/bench_sim.py [--small] [--seed S] [--workers N] [--out DIR] [--keep]

Generates the default world (5 demonstration drives + 1 test drive) into a temporary folder
and prints frames, wall time, frames per second and the machine's load, which matters here:
the CPU is shared.  Target: the default world in <= 5 minutes on a 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", help="where to write (default: a temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the generated world")
    args = ap.parse_args(argv)

    from train.sim.campus import generate

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_sim_")) / "campus"
    load0 = os.getloadavg()
    t0 = time.time()
    cpu0 = os.times()
    summary = generate(out, seed=args.seed, small=args.small, workers=args.workers,
                       progress=lambda m: print(m, flush=True))
    wall = time.time() - t0
    cpu1 = os.times()
    load1 = os.getloadavg()
    result = {
        "world": "small" if args.small else "default",
        "seed": args.seed,
        "workers": args.workers,
        "frames": summary["frames"],
        "drives": len(summary["drives"]),
        "wall_s": round(wall, 1),
        "fps": round(summary["frames"] / wall, 1),
        "children_cpu_s": round((cpu1.children_user + cpu1.children_system)
                                - (cpu0.children_user + cpu0.children_system), 1),
        "cpus": os.cpu_count(),
        "load_before": [round(x, 2) for x in load0],
        "load_after": [round(x, 2) for x in load1],
        "python": platform.python_version(),
        "target_s": 300,
    }
    print(json.dumps(result))
    print(f"| {result['world']} | {result['drives']} | {result['frames']} | {result['workers']} | "
          f"{result['wall_s']} s | {result['fps']} | {load0[0]:.1f} -> {load1[0]:.1f} |")
    if not args.keep and not args.out:
        shutil.rmtree(out.parent, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
