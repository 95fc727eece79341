"""Bench: the runtime's targets (issue 7), measured with `tracenet bench` (runtime/bench.py).

    nice .venv/bin/python bench/bench_runtime.py [--seconds 30] [--soak-seconds 600] [--model M.onnx]
                                                 [--append docs/benchmarks.md]

Targets, at 628x314 with ONE inference thread and a 25 fps camera: >= 25 fps with no dropped
frames, capture-to-CAN latency p99 <= 40 ms, fault-to-stop at the controller <= 100 ms,
RSS <= 400 MB, and a soak (default 10 minutes) with no growth in memory or latency.

Models: the tiny colour model of tests/model_factory.py (the plumbing alone), its "heavy" variant
(~0.5 GMAC per frame, a stand-in for the light TraceNet until an export exists), and --model
(a real `tracenet export`).  Each row is one `tracenet bench` run: the daemon, the simulated
drive controller and the loopback CAN bridge as three processes, the camera pulled for 2 s.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from runtime.bench import BenchOptions, generated_drive, run_bench  # noqa: E402

MARK_BEGIN, MARK_END = "<!-- bench_runtime: begin -->", "<!-- bench_runtime: end -->"


def conv_gmacs(path, height=314, width=628) -> float:
    """Multiply-accumulates of the Conv nodes of an ONNX model at this input size.  The shapes come
    from one ONNX Runtime run with every Conv output exposed (exported graphs pad to the stride
    with shapes computed at run time, which static shape inference cannot follow)."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper

    m = onnx.load(str(path))
    weights = {t.name: list(t.dims) for t in m.graph.initializer}
    convs = [n for n in m.graph.node if n.op_type == "Conv" and n.input[1] in weights]
    known = {o.name for o in m.graph.output}
    for n in convs:
        if n.output[0] not in known:
            m.graph.output.append(helper.make_tensor_value_info(n.output[0], TensorProto.FLOAT, None))
    sess = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    nhwc = inp.type == "tensor(uint8)"
    x = np.zeros((1, height, width, 3) if nhwc else (1, 3, height, width), np.uint8 if nhwc else np.float32)
    outs = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {inp.name: x})))
    macs = sum(outs[n.output[0]].size * int(np.prod(weights[n.input[1]][1:])) for n in convs)
    return macs / 1e9


def machine() -> str:
    from tracenet.machine import describe

    return describe(load=True)


def latency_thirds(out: Path):
    """p99 capture->bus latency (ms) and RSS in each third of a run, to see growth."""
    frames = [json.loads(x) for x in (out / "frames.jsonl").read_text().splitlines() if x.strip()]
    lat = np.array([f["sent"] - f["capture"] for f in frames]) * 1e3
    return [float(np.quantile(part, 0.99)) for part in np.array_split(lat[len(lat) // 20:], 3)]


def row(name, gmac, r, thirds=None):
    s, f = r["steady"], r["fault"]
    return {"model": name, "gmac": gmac, "fps": s["fps"], "frames": s["frames"], "dropped": s["dropped"],
            "bus_median": s["latency_to_bus_ms"]["median"], "bus_p99": s["latency_to_bus_ms"]["p99"],
            "ctl_p99": s["latency_to_controller_ms"]["p99"],
            "compute_median": r["daemon_stats"]["compute"]["median_ms"],
            "stop_ms": (f or {}).get("stop_at_controller_ms"), "recover_ms": (f or {}).get("driving_again_after_ms"),
            "rss_peak": r["rss_mb"]["peak"], "rss_first": r["rss_mb"]["first_third_median"],
            "rss_last": r["rss_mb"]["last_third_median"], "rss_slope": r["rss_mb"]["second_half_slope_mb_per_min"],
            "cpu": r["cpu_percent"], "cpu_ms_per_frame": 10 * r["cpu_percent"] / max(s["fps"], 1e-9),
            "seconds": r["run_s"],
            "truth": r["truth"]["settled_agree"], "exit_ms": r["shutdown"]["exit_s"] * 1e3,
            "last": r["shutdown"]["last_command_at_controller"], "p99_thirds": thirds}


def verdict(x):
    fails = []
    if not x["fps"] >= 24.9:
        fails.append("fps")
    if x["dropped"]:
        fails.append("dropped")
    if not x["bus_p99"] <= 40:
        fails.append("p99")
    if x["stop_ms"] is not None and not x["stop_ms"] <= 100:
        fails.append("stop")
    if not x["rss_peak"] <= 400:
        fails.append("rss")
    return "all met" if not fails else "missed: " + ", ".join(fails)


def markdown(rows, soak, args) -> str:
    lines = [MARK_BEGIN, "## Runtime daemon (bench/bench_runtime.py)", "",
             f"`nice .venv/bin/python bench/bench_runtime.py --seconds {args.seconds:g} --soak-seconds "
             f"{args.soak_seconds:g}`. Each row is one `tracenet bench` run: `tracenet run` as its own "
             "process (as systemd starts it, READY/WATCHDOG over a real notify socket), the simulated drive "
             "controller in a second process, firmware_bridge's loopback python-can-remote bridge (127.0.0.1) "
             "between them, a generated 628x314 25 fps drive log, ONE inference thread, the camera pulled for "
             f"2 s half-way. Machine: {machine()}; Python {platform.python_version()}.", "",
             "| model | GMAC/frame | fps | frames / dropped | capture→bus median / p99 ms | capture→controller p99 ms "
             "| inference+decode median ms | pull→stop at controller ms | replug→driving ms | RSS peak MB | "
             "CPU % (ms CPU/frame) | truth agreement | verdict |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for x in rows:
        lines.append(f"| {x['model']} | {x['gmac']:.2f} | {x['fps']:.2f} | {x['frames']} / {x['dropped']} | "
                     f"{x['bus_median']:.1f} / {x['bus_p99']:.1f} | {x['ctl_p99']:.1f} | {x['compute_median']:.1f} | "
                     f"{_f(x['stop_ms'])} | {_f(x['recover_ms'])} | {x['rss_peak']:.0f} | {x['cpu']:.0f} "
                     f"({x['cpu_ms_per_frame']:.1f}) | "
                     f"{100 * x['truth']:.1f} % | {verdict(x)} |")
    if soak:
        t = soak["p99_thirds"]
        lines += ["", f"Soak: {soak['model']}, {soak['seconds'] / 60:.1f} min, {soak['frames']} frames, "
                  f"{soak['dropped']} dropped, {soak['fps']:.2f} fps. RSS median first / last third "
                  f"{soak['rss_first']:.1f} / {soak['rss_last']:.1f} MB (peak {soak['rss_peak']:.0f} MB), slope over "
                  f"the second half {soak['rss_slope']:+.3f} MB/min; capture→bus p99 per third "
                  f"{t[0]:.1f} / {t[1]:.1f} / {t[2]:.1f} ms; daemon CPU {soak['cpu']:.0f} % of one core "
                  f"({soak['cpu_ms_per_frame']:.1f} ms of CPU per frame); SIGTERM→exit {soak['exit_ms']:.0f} ms, "
                  f"last command {soak['last']}. Verdict: {verdict(soak)}"
                  + (", no growth" if abs(soak['rss_slope']) < 0.1 and t[2] < 1.5 * t[0] + 2 else ", GROWTH") + "."]
    lines += ["", "Latencies run from the frame's capture time (for a drive log: the moment it came due) to the "
              "turn command's send returning (bus) and to its arrival in the controller process; they include "
              "the JPEG decode, the resize, inference, the shared decoder, the filter and building the E2E "
              "frames. The GMAC column counts Conv layers only. On this shared 2-core machine other jobs run "
              "beside the bench, so tails are upper bounds.", MARK_END, ""]
    return "\n".join(lines)


def _f(v):
    return "-" if v is None else f"{v:.0f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="length of each target run (default 30)")
    p.add_argument("--soak-seconds", type=float, default=600.0, help="soak length; 0 skips it (default 600)")
    p.add_argument("--soak-model", choices=("tiny", "heavy", "given"), default="heavy")
    p.add_argument("--model", help="a real exported model to bench as well")
    p.add_argument("--out", default=str(REPO / "runs" / "bench-runtime"))
    p.add_argument("--append", metavar="MD", help="replace (or add) this bench's section in a markdown file")
    args = p.parse_args()
    out = Path(args.out)
    runs = [("tiny colour model (plumbing)", None, False), ("tiny + heavy convs (light-model stand-in)", None, True)]
    if args.model:
        runs.append((f"{Path(args.model).name}", Path(args.model), False))
    if not (out / "drive" / "images.txt").exists():
        generated_drive(out / "drive")  # one drive for every run
    rows, paths = [], {}
    for i, (name, model, heavy) in enumerate(runs):
        d = out / f"run{i}"
        print(f"== {name}: {args.seconds:g} s", flush=True)
        r = run_bench(BenchOptions(d, model, out / "drive", args.seconds, None, 2.0, 1, heavy))
        paths[name] = Path(r["model"])
        rows.append(row(name, conv_gmacs(r["model"]), r))
        print(json.dumps(rows[-1]), flush=True)
    soak = None
    if args.soak_seconds > 0:
        which = {"tiny": runs[0], "heavy": runs[1], "given": runs[-1]}[args.soak_model]
        print(f"== soak: {which[0]}, {args.soak_seconds:g} s", flush=True)
        t0 = time.time()
        r = run_bench(BenchOptions(out / "soak", paths[which[0]], out / "drive", args.soak_seconds, -1, 2.0, 1,
                                   which[2], sample_s=2.0))
        soak = row(which[0], conv_gmacs(r["model"]), r, latency_thirds(out / "soak"))
        print(json.dumps(soak), f"({time.time() - t0:.0f} s)", flush=True)
    md = markdown(rows, soak, args)
    print(md)
    (out / "results.json").write_text(json.dumps({"rows": rows, "soak": soak}, indent=1))
    if args.append:
        path = Path(args.append)
        text = path.read_text() if path.exists() else "# Benchmarks\n"
        if MARK_BEGIN in text and MARK_END in text:
            a, b = text.index(MARK_BEGIN), text.index(MARK_END) + len(MARK_END)
            text = text[:a] + md.rstrip("\n") + text[b:]
        else:
            text = text.rstrip("\n") + "\n\n" + md
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
