"""What the runtime's k-of-n filter does to the complete affordances the robot acts on.

    .venv/bin/python bench/bench_temporal.py MODEL.onnx DRIVE... [--every 2] [--filters 1/1,2/3,3/5,4/7]

Every frame of each drive goes through the exported file and the shared decoder once (as the
daemon sees them, in order); each k-of-n setting then replays those decoded frames through
runtime/temporal.py's TemporalFilter at the drive's frame times (the [filter] defaults for the
rest), and every N-th frame is scored against truth.jsonl as `tracenet evaluate` scores it.
"1/1" is the per-frame decoder itself, unfiltered: the baseline of the same run (the paper's
tables).
Prints a Markdown table per route group: direction / image-level accuracy, turning recall,
distance L1. Accuracy, not speed: the machine does not change the numbers.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runtime.config import FilterConfig  # noqa: E402
from runtime.decode import decode  # noqa: E402
from runtime.drivelog import read_drive  # noqa: E402
from runtime.temporal import TemporalFilter  # noqa: E402
from train.evaluate import _group, load_predictor, travel_m  # noqa: E402
from train.metrics import CompleteAffordanceScore, truth_switch_distance  # noqa: E402


def decoded_frames(predictor, drive) -> list:
    out = []
    for i in range(len(drive)):
        att, dist, _, layout = predictor(drive.image(i))
        out.append(decode(att, dist, layout))
    return out


def score(predictor, drives, decoded, every, k, n) -> dict:
    defaults = FilterConfig()
    s = CompleteAffordanceScore(predictor.classes, predictor.stride)
    for d in drives:
        switch = truth_switch_distance(travel_m(d), d.truth, predictor.classes)
        filt = TemporalFilter(predictor.classes, k, n, defaults.distance_alpha, defaults.reset_after_ms / 1000.0)
        for i, preds in enumerate(decoded[id(d)]):
            now = filt.update(preds, float(d.frame_times[i]))
            if (k, n) == (1, 1):   # the baseline: the decoder's own output, distances unsmoothed
                now = {p.direction: p for p in preds}
            if i % every == 0:
                s.add(d.truth[i], [replace(p, exists=now[p.direction].exists, distance_m=now[p.direction].distance_m)
                                   for p in preds], switch[i])
    return s.table()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("drives", nargs="+")
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--filters", default="1/1,2/3,3/5,4/7,5/7", help="k/n settings, comma-separated")
    args = ap.parse_args(argv)
    settings = [tuple(int(x) for x in f.split("/")) for f in args.filters.split(",")]
    predictor = load_predictor(args.model, 1)
    groups = {}
    for path in args.drives:
        d = read_drive(path)
        groups.setdefault(_group(d), []).append(d)
    decoded = {id(d): decoded_frames(predictor, d) for ds in groups.values() for d in ds}
    from bench_inference import cpu_line

    print(f"Machine: {cpu_line()}\n\nCommand: `python bench/bench_temporal.py {' '.join(sys.argv[1:] if argv is None else argv)}`\n")
    for group, drives in groups.items():
        print(f"**{group}** ({', '.join(d.name for d in drives)}, every {args.every}-th frame scored)\n")
        print("| filter | direction % | image % | turning recall % | distance m | vs per-frame (direction / image) |")
        print("|---|---:|---:|---:|---:|---|")
        base = None
        for k, n in settings:
            t = score(predictor, drives, decoded, args.every, k, n)
            row = (100 * t["direction_accuracy"], 100 * t["image_accuracy"])
            base = base or row
            name = "per frame (1-of-1, baseline)" if (k, n) == (1, 1) else f"{k}-of-{n}"
            print(f"| {name} | {row[0]:.1f} | {row[1]:.1f} | {100 * t['turning_recall']:.1f} | "
                  f"{t['distance_l1_m']:.2f} | {row[0] - base[0]:+.1f} / {row[1] - base[1]:+.1f} |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
