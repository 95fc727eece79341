"""What leaving the first convolutions in float buys the robot's int8 file: the demo's net
(EfficientNet-Lite0, 10 blocks, per-frame photometric normalisation) quantised with every
convolution in int8 (the baseline, same run) and with the first export.quantize.FLOAT_CONVS in
float (what `tracenet export --int8` writes), timed alternating in one process on one pinned core.

    .venv/bin/python bench/bench_int8_head.py [--repeats 60] [--rounds 3] [--against K [K ...]]

`--against K ...` times, instead, other splits against the exported one (the baseline): the
first K convolutions in float, K = 0 being all-int8 (on a new CPU, to check FLOAT_CONVS is
still the fastest split there).

Random weights (speed only), calibrated on 8 synthetic frames, as in bench_inference.py.
Why it pays: the stem's 3-channel input and the first depthwise conv over the largest map are
where ONNX Runtime's int8 kernels are slowest, and its fp32 NCHWc kernels fuse conv + ReLU6.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_inference as bi  # noqa: E402  (the same machine line, random net, A/B child and percentiles)

NET = bi.ROBOT


def build(folder: Path, splits=None) -> dict:
    """{float_convs: int8 path} for each of splits (default 0 and FLOAT_CONVS)."""
    from export import quantize
    from export.verify import probe_frame

    fp32 = folder / "fp32.onnx"
    lay = bi.write_fp32(bi._random_net(*NET), fp32)
    frames = [probe_frame((bi.H, bi.W), seed=i) for i in range(8)]
    files = {}
    for k in splits if splits is not None else (0, quantize.FLOAT_CONVS):
        files[k] = folder / f"int8-float{k}.onnx"
        quantize.quantize(fp32, files[k], lay, frames, float_convs=k)
    return files


def main(argv=None) -> int:
    from export.quantize import FLOAT_CONVS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=60, help="frames per file and process")
    ap.add_argument("--rounds", type=int, default=3, help="processes")
    ap.add_argument("--against", type=int, nargs="+", metavar="K",
                    help="time these splits (first K convolutions in float) against the exported one")
    args = ap.parse_args(argv)
    if args.against:
        return against(args, argv)
    with tempfile.TemporaryDirectory(prefix="bench-int8-head-") as folder:
        files = build(Path(folder))
        all_int8, head_float, loads = bi.ab(files[0], files[FLOAT_CONVS], args.repeats, args.rounds)
    a, b = bi.percentile(all_int8, 50), bi.percentile(head_float, 50)
    cmd = "python bench/bench_int8_head.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"Machine: {bi.cpu_line()}; load average {min(loads):.1f}..{max(loads):.1f}. {time.strftime('%Y-%m-%d')}.\n"
          f"Command: `{cmd.strip()}`\n\n"
          f"| file ({NET[0]}) | all convolutions int8 (baseline): CPU ms median / p90 "
          f"| first {FLOAT_CONVS} in float: CPU ms median / p90 | difference | frames each |\n|---|---|---|---|---|\n"
          f"| int8 | {a:.1f} / {bi.percentile(all_int8, 90):.1f} | {b:.1f} / {bi.percentile(head_float, 90):.1f} | "
          f"{b - a:+.1f} ({100 * (b - a) / a:+.0f} %) | {len(all_int8)} |")
    return 0


def against(args, argv) -> int:
    """One row per K: the exported split (FLOAT_CONVS, baseline) and K alternating in one process."""
    from export.quantize import FLOAT_CONVS

    rows, loads = [], []
    with tempfile.TemporaryDirectory(prefix="bench-int8-head-") as folder:
        files = build(Path(folder), sorted({FLOAT_CONVS, *args.against}))
        for k in args.against:
            base, other, seen = bi.ab(files[FLOAT_CONVS], files[k], args.repeats, args.rounds)
            loads += seen
            a, b = bi.percentile(base, 50), bi.percentile(other, 50)
            rows.append(f"| {k} | {a:.1f} / {bi.percentile(base, 90):.1f} | {b:.1f} / {bi.percentile(other, 90):.1f} | "
                        f"{b - a:+.1f} ({100 * (b - a) / a:+.0f} %) | {len(base)} |")
    cmd = "python bench/bench_int8_head.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"Machine: {bi.cpu_line()}; load average {min(loads):.1f}..{max(loads):.1f}. {time.strftime('%Y-%m-%d')}.\n"
          f"Command: `{cmd.strip()}`\n\n"
          f"| first K convolutions in float ({NET[0]}, int8) | K = {FLOAT_CONVS} (exported, baseline): CPU ms median / p90 "
          f"| K: CPU ms median / p90 | difference | frames each |\n|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
