"""What `tracenet export --mirror-average` costs on the robot: the demo's net (EfficientNet-Lite0,
10 blocks, `--photometric-norm standardise`) exported plain and mirror-averaged, fp32 and int8,
timed alternating in one process on one pinned core (bench_inference's A/B child: the machine's
load falls on both files alike).

    .venv/bin/python bench/bench_mirror.py [--repeats 40] [--rounds 3]

Random weights (speed only), int8 calibrated on 8 synthetic frames, as in bench_inference.py.
Prints a Markdown table: machine, command, the plain file (the baseline, same run) against the
mirror-averaged one, CPU ms per frame median / p90 and the difference.  What it buys in
accuracy is measured with `tracenet evaluate` on the exported files (docs/benchmarks.md).
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_inference as bi  # noqa: E402  (the same machine line, random net, child and percentiles)

NET = ("efficientnet_lite0@10", 1.0)


def build(folder: Path) -> dict:
    """{("base" | "variant", precision): path}: one random net, plain and mirror-averaged."""
    net = bi._random_net(*NET)
    net.cfg.photometric_norm = "standardise"  # the demo's preprocessing
    files = {}
    for key, mirror in (("base", False), ("variant", True)):
        net.mirror_average = mirror  # the exported network reads it; the weights stay the same
        files[(key, "fp32")], files[(key, "int8")] = bi.write_fp32_int8(net, folder, key)
    return files


def main(argv=None) -> int:
    return bi.ab_main(argv, __doc__, __file__, build, NET[0], "`--mirror-average`", repeats=40)


if __name__ == "__main__":
    sys.exit(main())
