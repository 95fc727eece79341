"""What one training step of the demo's net costs on this CPU, and whether bf16 autocast or
torch.compile would buy more steps inside the 20-minute budget.

    .venv/bin/python bench/bench_train_step.py [--repeats 5] [--batch 32] [--threads 2] [--vgg16]

One step = forward + backward + AdamW on `--batch` random 224 x 224 views (the demo recipe:
EfficientNet-Lite0 cut to 10 blocks, first 3 frozen, channels_last, --photometric-norm
standardise).  `--vgg16` adds the paper's backbone trained whole (nothing pretrained here to
freeze) with the same heads and step, and what the demo's 500 steps would take with it.  The
variants run interleaved in one process, so the machine's load falls on all alike; the first
step of each is warm-up (oneDNN primitive creation; for torch.compile, the compilation,
reported on its own).  Prints a Markdown table: machine, command, the fp32 eager
step (the trainer's, the baseline of the same run) against each variant, median / min seconds
and the ratio of medians.  No data loading: `tracenet train` adds view sampling and augmentation
on the main thread.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


DEMO_STEPS = 500   # tracenet demo: 10 epochs x 50 steps


def build(batch: int, backbone: str = "efficientnet_lite0", frozen_blocks: int = 3):
    import torch

    from train.model.config import TraceNetConfig
    from train.model.tracenet import build_model
    from train.trainer import freeze

    torch.manual_seed(0)
    extra = {"trunk_blocks": 10} if backbone == "efficientnet_lite0" else {}
    cfg = TraceNetConfig(backbone=backbone, pretrained=None, photometric_norm="standardise", **extra)
    model = build_model(cfg).to(memory_format=torch.channels_last)
    frozen = freeze(model, frozen_blocks)
    model.train()
    for b in frozen:
        b.eval()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    x = torch.randn(batch, 3, 224, 224).contiguous(memory_format=torch.channels_last)  # (N, 3, 224, 224)
    stats = torch.rand(batch, 2, 3)                                                    # (N, 2, 3) frame mean / std
    return model, opt, x, stats


def make_step(model, opt, x, stats, bf16: bool):
    import torch

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(x, stats)
            loss = sum(out[k].float().square().mean() for k in ("ml", "distance", "top1"))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed steps per variant (after one warm-up)")
    ap.add_argument("--batch", type=int, default=32, help="views per step (the demo: 32)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (this machine: 2 cores)")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant (~1 min to compile)")
    ap.add_argument("--vgg16", action="store_true", help="add the paper's vgg16 backbone, fp32 eager (~25 s a step on 2 cores)")
    args = ap.parse_args(argv)
    import torch

    from tracenet.machine import describe

    torch.set_num_threads(args.threads)
    machine = describe()
    model, opt, x, stats = build(args.batch)
    variants = {"fp32 eager (the trainer's step, baseline)": make_step(model, opt, x, stats, False),
                "bf16 autocast": make_step(model, opt, x, stats, True)}
    compile_s = None
    if not args.no_compile:
        t = time.perf_counter()
        variants["torch.compile (inductor), fp32"] = make_step(torch.compile(model), opt, x, stats, False)
        variants["torch.compile (inductor), fp32"]()  # compiles
        compile_s = time.perf_counter() - t
    vgg = "vgg16, trained whole, fp32 eager"
    if args.vgg16:
        variants[vgg] = make_step(*build(args.batch, "vgg16", 0), False)
    times = {name: [] for name in variants}
    for name, step in variants.items():
        step()  # warm-up
    for _ in range(args.repeats):
        for name, step in variants.items():
            t = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - t)
    base = statistics.median(next(iter(times.values())))
    cmd = "python bench/bench_train_step.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"Machine: {machine}, {os.getloadavg()[0]:.1f} at the end; torch {torch.__version__}, "
          f"{args.threads} threads. {time.strftime('%Y-%m-%d')}.\nCommand: `{cmd.strip()}`\n")
    print(f"| step ({args.batch} views of 224 x 224, fwd + bwd + AdamW) | median s | min s | vs baseline |\n"
          "|---|---:|---:|---:|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {med:.2f} | {min(ts):.2f} | {base / med:.2f}x |")
    if compile_s is not None:
        print(f"\ntorch.compile: {compile_s:.0f} s to compile (the first step).")
    if args.vgg16:
        v = statistics.median(times[vgg])
        print(f"\n{DEMO_STEPS} steps (the demo's schedule), steps alone: the demo's net {DEMO_STEPS * base / 60:.0f} min, "
              f"vgg16 {DEMO_STEPS * v / 3600:.1f} h ({v / base:.0f}x).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
