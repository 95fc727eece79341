"""report.md for `tracenet demo`: tables beside the paper's numbers, pictures, timings."""
from __future__ import annotations

import json
from pathlib import Path

from runtime.files import atomic_write_text
from tracenet.machine import describe


def _load(path):
    p = Path(path)
    return json.loads(p.read_text()) if p.exists() else None


def _rel(out: Path, p: Path) -> str:
    return str(Path(p).resolve().relative_to(out.resolve()))




def write_report(out: Path, stages, small: bool, wall_s: float) -> Path:
    out = Path(out)
    md = [f"# TraceNet demo report{' (small)' if small else ''}", "",
          f"Machine: {describe(load=False)}. Wall time of this run: {wall_s / 60:.1f} min "
          "(skipped stages cost nothing).", "",
          "| stage | seconds | |", "|---|---|---|"]
    for st in stages:
        md.append(f"| {st.name} | {'—' if st.skipped else f'{st.seconds:.0f}'} | "
                  f"{'up to date, skipped' if st.skipped else 'ran'} |")
    md.append("")

    report = _load(out / "labels" / "labels-report.json") or {}
    quality = report.get("quality")
    md += ["## 1. Labels inferred from trajectories", ""]
    if quality:
        a = quality["all"]
        md += [f"{a['labelled']} of {a['frames']} frames labelled ({100 * a['labelled_fraction']:.1f} %; "
               f"{100 * a['labelled_of_labelable']:.1f} % of the frames whose truth action is visible). "
               "Against the synthetic campus's truth (targets: agreement ≥ 97 %, centre within 16 px ≥ 90 %):", "",
               "| class | frames | agreement with truth action % | centre within 16 px % | px median | distance median m |",
               "|---|---|---|---|---|---|"]
        for name, q in [*quality["per_class"].items(), ("all", a)]:
            md.append(f"| {name} | {q['labelled']} | {100 * q['agreement']:.1f} | {100 * q['within_cell']:.1f} | "
                      f"{q['px_median']:.1f} | {q['dist_median']:.2f} |")
        md.append("")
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

    md += ["## 4. On-robot runtime bench (daemon process → CAN bus → simulated drive controller)", ""]
    if (out / "bench" / "bench.md").exists():
        md.append((out / "bench" / "bench.md").read_text())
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
        steady = bench.get("steady", {})
        parts = [f"frames processed {bench.get('frames_processed')}"]
        parts += [f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}" for k, v in steady.items()
                  if not isinstance(v, (dict, list))][:6]
        ctrl = bench.get("controller", {})
        if isinstance(ctrl, dict):
            parts += [f"controller {k} {v}" for k, v in ctrl.items() if isinstance(v, (int, float))][:4]
        yield "bench     : " + ", ".join(parts)
