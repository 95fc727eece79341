"""What `tracenet train --centre-head` costs on the robot: the demo's net (EfficientNet-Lite0,
10 blocks, `--photometric-norm standardise`) exported without and with the centre head (a second
1x1-conv attention head and the per-class shift of `tracenet.centre_fuse`), fp32 and int8,
timed alternating in one process on one pinned core (bench_inference's A/B child).

    .venv/bin/python bench/bench_centre_head.py [--repeats 60] [--rounds 3]

Random weights (speed only), int8 calibrated on 8 synthetic frames, as in bench_inference.py.
Prints a Markdown table: machine, command, the plain file (the baseline, same run) against the
one with the centre head, CPU ms per frame median / p90 and the difference.
"""
from __future__ import annotations

import copy
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_inference as bi  # noqa: E402  (the same machine line, random net, child and percentiles)

NET = ("efficientnet_lite0@10", 1.0)


def build(folder: Path) -> dict:
    """{("base" | "variant", precision): path}: one random net, without and with a centre head."""
    from train.model.heads import AttentionHead

    net = bi._random_net(*NET)
    net.cfg.photometric_norm = "standardise"  # the demo's preprocessing
    with_head = copy.deepcopy(net)
    with_head.cfg = replace(net.cfg, centre_head=True)
    with_head.centre = AttentionHead(net.backbone.out_channels, net.cfg.num_classes, net.cfg.att_hidden).eval()
    files = {}
    for key, model in (("base", net), ("variant", with_head)):
        files[(key, "fp32")], files[(key, "int8")] = bi.write_fp32_int8(model, folder, key)
    return files


def main(argv=None) -> int:
    return bi.ab_main(argv, __doc__, __file__, build, NET[0], "`--centre-head`")


if __name__ == "__main__":
    sys.exit(main())
