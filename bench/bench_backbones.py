"""Backbone costs at the full frame (628 x 314): parameters, GMACs and torch eager latency on ONE thread.

    .venv/bin/python bench/bench_backbones.py [--repeats 20] [--append docs/benchmarks.md]

MACs are counted with forward hooks on Conv2d / Linear (out elements x in_channels/groups x
kernel area), so no extra dependency.  Latency: eval mode, no_grad, torch.set_num_threads(1),
3 warm-up runs, median of --repeats.  The export helper measures ONNX Runtime separately.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from runtime.errors import TraceNetError  # noqa: E402
from train.model import TraceNetConfig, build_model  # noqa: E402

H, W = 314, 628
VARIANTS = [("vgg16", 1.0), ("mobilenetv2", 1.0), ("mobilenetv2", 0.75), ("mobilenetv2", 0.5),
            ("efficientnet_lite0", 1.0)]
SECTION = "## Backbones: parameters, GMACs, torch eager latency (bench/bench_backbones.py)"


def count_macs(module: torch.nn.Module, x: torch.Tensor) -> int:
    total = 0

    def hook(m, inp, out):
        nonlocal total
        if isinstance(m, torch.nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
            total += out.numel() // out.shape[0] * k
        elif isinstance(m, torch.nn.Linear):
            total += out.numel() // out.shape[0] * m.in_features

    handles = [m.register_forward_hook(hook) for m in module.modules()
               if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    with torch.no_grad():
        module(x)
    for h in handles:
        h.remove()
    return total


def latency_ms(fn, x, repeats: int) -> tuple:
    """(median, min) milliseconds per call."""
    with torch.no_grad():
        for _ in range(3):
            fn(x)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(x)
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times)


def cpu_name() -> str:
    from tracenet.machine import cpu_model

    return cpu_model()


def measure(repeats: int):
    torch.set_num_threads(1)
    x = torch.randn(1, 3, H, W)
    rows = []
    for name, width in VARIANTS:
        try:
            torch.manual_seed(0)
            net = build_model(TraceNetConfig(backbone=name, width_mult=width)).eval()
        except TraceNetError as e:
            print(f"skip {name}: {e}", file=sys.stderr)
            continue
        reps = max(3, repeats // 4) if name == "vgg16" else repeats
        pad = torch.nn.functional.pad(x, (0, 0, net.pad_top(H), 0))
        row = dict(name=name, width=width, out_channels=net.backbone.out_channels,
                   params_backbone=sum(p.numel() for p in net.backbone.parameters()),
                   params_model=sum(p.numel() for p in net.parameters()),
                   gmac_backbone=count_macs(net.backbone, pad) / 1e9,
                   gmac_infer=count_macs(_Infer(net), x) / 1e9,
                   repeats=reps)
        row["ms_backbone"], row["min_backbone"] = latency_ms(net.backbone, pad, reps)
        row["ms_infer"], row["min_infer"] = latency_ms(net.infer, x, reps)
        rows.append(row)
        print(f"{name} x{width}: {row['gmac_infer']:.2f} GMAC, {row['ms_infer']:.1f} ms", file=sys.stderr)
    return rows


class _Infer(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, x):
        return self.net.infer(x)


def table(rows) -> str:
    lines = ["| backbone | width | C | params backbone / TraceNet | GMAC backbone / TraceNet.infer | "
             "ms backbone / TraceNet.infer (1 thread, median) | min ms infer | fps (median infer) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['name']} | {r['width']:g} | {r['out_channels']} | "
                     f"{r['params_backbone'] / 1e6:.2f} M / {r['params_model'] / 1e6:.2f} M | "
                     f"{r['gmac_backbone']:.2f} / {r['gmac_infer']:.2f} | "
                     f"{r['ms_backbone']:.1f} / {r['ms_infer']:.1f} | {r['min_infer']:.1f} | "
                     f"{1e3 / r['ms_infer']:.1f} |")
    return "\n".join(lines)


def section(rows, command: str) -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{SECTION}\n\n"
            f"Input 1x3x{H}x{W} (TraceNet pads 6 rows on top -> 320x628 for the backbone), fp32, torch "
            f"{torch.__version__} eager, 1 thread. Machine: {cpu_name()}, {os.cpu_count()} logical CPUs, "
            f"load average {load:.1f} while measuring (shared machine: latencies are upper bounds).\n"
            f"Command: `{command}`\n\n{table(rows)}\n")


def append_section(path: str, text: str):
    """Replace this script's section in the Markdown file (or append it), atomically."""
    old = open(path).read() if os.path.exists(path) else "# Benchmarks\n"
    if SECTION in old:
        head, rest = old.split(SECTION, 1)
        nxt = rest.find("\n## ")
        old = head.rstrip("\n") + ("\n\n" + rest[nxt + 1:] if nxt >= 0 else "")
    new = old.rstrip("\n") + "\n\n" + text
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(new)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--append", metavar="MD", help="write the table into this Markdown file")
    args = ap.parse_args(argv)
    rows = measure(args.repeats)
    text = section(rows, "python " + " ".join(["bench/bench_backbones.py"] + (argv if argv is not None else sys.argv[1:])))
    print(text)
    if args.append:
        append_section(args.append, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
