"""report.md for `tracenet demo`: tables beside the paper's numbers, pictures, timings."""
from __future__ import annotations

import json
import platform
import shutil
from pathlib import Path

from runtime.files import atomic_write_text


def _load(path):
    p = Path(path)
    return json.loads(p.read_text()) if p.exists() else None


def _rel(out: Path, p: Path) -> str:
    return str(Path(p).resolve().relative_to(out.resolve()))


def _cpu() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_report(out: Path, stages, small: bool, wall_s: float) -> Path:
    out = Path(out)
    md = [f"# TraceNet demo report{' (small)' if small else ''}", "",
          f"Machine: {_cpu()}, {shutil.os.cpu_count()} cores. Wall time of this run: {wall_s / 60:.1f} min "
          "(skipped stages cost nothing).", "",
          "| stage | seconds | |", "|---|---|---|"]
    for st in stages:
        md.append(f"| {st.name} | {'—' if st.skipped else f'{st.seconds:.0f}'} | "
                  f"{'up to date, skipped' if st.skipped else 'ran'} |")
    md.append("")

    quality = _load(out / "labels" / "quality.json")
    md += ["## 1. Labels inferred from trajectories", ""]
    if quality:
        md.append("Agreement of the inferred partial labels with the synthetic campus's truth:")
        md.append("")
        md.append("```")
        md.append(json.dumps(quality, indent=1)[:3000])
        md.append("```")
    for png in sorted((out / "labels").glob("*.png"))[:3]:
        md.append(f"![{png.stem}]({_rel(out, png)})")
    overlays = sorted((out / "labels").rglob("overlay*/*.png"))[:4]
    md += [f"![label overlay]({_rel(out, p)})" for p in overlays]
    md.append("")

    ev = out / "eval"
    md += ["## 2. Complete affordances (held-out demonstration drive = familiar; test route = unfamiliar)", ""]
    if (ev / "evaluation.md").exists():
        md.append((ev / "evaluation.md").read_text())
    for png in sorted(ev.glob("confusion-*.png")):
        md.append(f"![{png.stem}]({_rel(out, png)})")
    for png in sorted(ev.glob("*familiar-*.png"))[:6]:
        md.append(f"![{png.stem}]({_rel(out, png)})")
    md.append("")
    md.append("Pictures: top-left the frame with truth (thin) and predictions (thick); the other three the "
              "attention maps of each class (sigmoid), like the paper's Fig. 13.")
    md.append("")
    curves = out / "train" / "learning-curves.png"
    if curves.exists():
        md += ["## 3. Training", "", f"![learning curves]({_rel(out, curves)})", ""]

    bench = _load(out / "bench" / "bench.json")
    md += ["## 4. On-robot runtime bench (daemon process → CAN bus → simulated drive controller)", ""]
    if bench:
        md.append("```")
        md.append(json.dumps(bench, indent=1)[:4000])
        md.append("```")
    md.append("")
    path = out / "report.md"
    atomic_write_text(path, "\n".join(md) + "\n")
    return path


def summary_lines(out: Path):
    out = Path(out)
    ev = _load(out / "eval" / "evaluation.json") or {}
    for group in ("familiar", "unfamiliar"):
        if group in ev:
            t = ev[group]["complete"]
            yield (f"{group:10s}: direction-level {100 * t['direction_accuracy']:.1f} %, image-level "
                   f"{100 * t['image_accuracy']:.1f} %, turning recall {100 * t['turning_recall']:.1f} %, "
                   f"distance L1 {t['distance_l1_m']:.2f} m")
    bench = _load(out / "bench" / "bench.json")
    if bench:
        keys = [k for k in ("fps", "latency_ms_median", "latency_ms_p99", "frames_processed", "controller_frames")
                if k in bench]
        yield "bench     : " + ", ".join(f"{k} {bench[k]}" for k in keys)
