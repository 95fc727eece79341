"""Full-image inference speed on the CPU: ONNX Runtime (what the robot runs) and torch eager.

    .venv/bin/python bench/bench_inference.py [--repeats 30] [--rounds 3] [--append docs/benchmarks.md]

Every model is a TraceNet with RANDOM weights (speed does not depend on them; BatchNorm statistics
are set from random frames so activations have a realistic scale and no denormals), exported by
export/graph.py exactly as `tracenet export` does (NHWC-uint8 BGR input, preprocessing in the
graph) and, for int8, quantised by export/quantize.py (QDQ u8s8, per channel) calibrated on 8
synthetic frames: fine for speed, meaningless for accuracy.

Each measurement runs in its own process (so its peak RSS, ru_maxrss, is that of one inference
process) through the runtime's own runtime.inference.ModelSession on a 628x314 BGR frame:
"1 core" = one intra-op thread with the process pinned to one core (os.sched_setaffinity),
"2 threads" = two threads on both cores.  Rounds interleave the models so load from other jobs
on a shared machine spreads over all of them; the table gives the median and p90 of all timed
frames pooled and the ratio to vgg16 measured in the same run.  GMAC are counted with forward
hooks on the Conv2d layers of TraceNet.infer at 314x628 (multiply-accumulates, not FLOPs).

On a shared machine the wall clock of a pinned process includes the time slices other jobs
take on that core; the process's CPU time per frame (time.process_time) does not, so the 1-core
columns give both and the targets are judged on CPU time (what a dedicated core would need).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

H, W = 314, 628
SECTION = "## Full-image inference: ONNX Runtime vs torch eager (bench/bench_inference.py)"
# "name@N": TraceNetConfig.trunk_blocks = N (efficientnet_lite0 without its last residual block(s));
# "+MODE": TraceNetConfig.photometric_norm = MODE (its statistics and affine run in the graph)
LIGHT = [("mobilenetv2", 1.0), ("mobilenetv2", 0.75), ("mobilenetv2", 0.5), ("efficientnet_lite0", 1.0),
         ("efficientnet_lite0@10", 1.0), ("efficientnet_lite0@10+standardise", 1.0), ("efficientnet_lite0@9", 1.0)]
BASELINE = ("vgg16", 1.0)
ROBOT = ("efficientnet_lite0@10+standardise", 1.0)  # what `make demo` trains: the targets are judged on it


# --- the measuring child: one process per (model, engine, threads) ----------------------------
def child(spec: dict) -> dict:
    import numpy as np

    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, set(cores[-spec["threads"]:]))  # the last core(s): core 0 takes more interrupts
    frame = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    if spec["engine"] == "ab":
        return _ab(spec, frame)
    if spec["engine"] == "onnxruntime":
        from runtime.inference import ModelSession

        sess = ModelSession(spec["path"], threads=spec["threads"], warmup_runs=3)
        run = lambda: sess.run(frame)  # noqa: E731
    else:
        import torch

        from train.dataset import to_tensor

        torch.set_num_threads(spec["threads"])
        net = _random_net(spec["backbone"], spec["width"])
        x = to_tensor([frame], net.cfg.mean, net.cfg.std)

        def run():
            with torch.no_grad():
                return net.infer(x)

        for _ in range(2):
            run()
    times, cpu = [], []
    deadline = time.perf_counter() + spec["max_s"]
    for _ in range(spec["repeats"]):
        t0, c0 = time.perf_counter(), time.process_time()
        run()
        times.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
        if time.perf_counter() > deadline and len(times) >= 3:
            break
    return {"ms": times, "cpu_ms": cpu, "rss_mb": peak_rss_mb(), "torch_loaded": "torch" in sys.modules,
            "cores": sorted(os.sched_getaffinity(0))}


def peak_rss_mb() -> float:
    """This process's peak RSS.  VmHWM, not ru_maxrss: Linux carries the parent's ru_maxrss over
    fork + exec, so a child of a big parent would report the parent's peak."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _ab(spec, frame) -> dict:
    """Two files of one net in one process, runs alternating: the in-graph preprocessing against
    the runtime's numpy preprocessing, with the machine's load shared fairly between them."""
    from runtime.inference import ModelSession

    a = ModelSession(spec["path"], threads=1, warmup_runs=3)
    b = ModelSession(spec["path_b"], threads=1, warmup_runs=3)
    ta, tb = [], []
    for _ in range(spec["repeats"]):
        for sess, times in ((a, ta), (b, tb)):
            c0 = time.process_time()
            sess.run(frame)
            times.append(1e3 * (time.process_time() - c0))
    return {"ms": ta, "ms_b": tb, "cpu_ms": [], "rss_mb": peak_rss_mb(), "torch_loaded": "torch" in sys.modules,
            "cores": sorted(os.sched_getaffinity(0))}


def _random_net(backbone, width):
    import torch

    from train.model import TraceNetConfig, build_model

    torch.manual_seed(0)
    spec, _, photometric = backbone.partition("+")
    name, _, blocks = spec.partition("@")
    net = build_model(TraceNetConfig(backbone=name, width_mult=width, trunk_blocks=int(blocks or 0),
                                     photometric_norm=photometric or "none"), load_pretrained=False)
    for m in net.modules():  # BatchNorm statistics of random frames: unit-scale activations
        if isinstance(m, torch.nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None
    net.train()
    with torch.no_grad():
        for _ in range(2):
            net.infer(torch.randn(2, 3, 224, 224))
    return net.eval()


# --- the parent: build the files, run the children, write the table --------------------------
def write_fp32(net, path: Path, layout: str = "NHWC-uint8", color: str = "BGR"):
    """Export a (random-weight) net as `tracenet export` would, to path; returns its layout."""
    import dataclasses

    import onnx

    from export import graph, metadata

    lay = net.layout((H, W), {"weights": "random (benchmark)"})
    lay = dataclasses.replace(lay, input=dataclasses.replace(lay.input, layout=layout, color=color))
    model = graph.build_graph(net, nhwc_uint8=layout == "NHWC-uint8", color=color)
    metadata.set_metadata(model, metadata.metadata_props(lay, metadata.grid_note(net, (H, W))))
    onnx.save(model, str(path))
    return lay


def build_files(folder: Path, variants, int8_for) -> dict:
    """{(backbone, width, precision, layout): path}, plus GMAC per (backbone, width)."""
    from export import quantize
    from export.verify import probe_frame

    files, gmac = {}, {}
    for backbone, width in variants:
        try:
            net = _random_net(backbone, width)
        except Exception as e:  # noqa: BLE001 - an optional backbone that is not there is skipped
            print(f"skip {backbone} x{width}: {e}", file=sys.stderr)
            continue
        gmac[(backbone, width)] = count_macs(net) / 1e9
        layouts = [("NHWC-uint8", "BGR")] + ([("NCHW-float", "RGB")] if (backbone, width) == LIGHT[0] else [])
        for lay_name, color in layouts:
            path = folder / f"{backbone}-{width:g}-fp32-{lay_name}.onnx"
            lay = write_fp32(net, path, lay_name, color)
            files[(backbone, width, "fp32", lay_name)] = path
            if (backbone, width) in int8_for and lay_name == "NHWC-uint8":
                q = folder / f"{backbone}-{width:g}-int8-{lay_name}.onnx"
                quantize.quantize(path, q, lay, [probe_frame((H, W), seed=i) for i in range(8)])
                files[(backbone, width, "int8", lay_name)] = q
        print(f"built {backbone} x{width:g}: {gmac[(backbone, width)]:.2f} GMAC", file=sys.stderr, flush=True)
        del net
    return files, gmac


def count_macs(net) -> int:
    """Multiply-accumulates of TraceNet.infer on one 314x628 frame (Conv2d layers: all of them)."""
    import torch

    total = 0

    def hook(m, inp, out):
        nonlocal total
        total += out.numel() // out.shape[0] * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    handles = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        net.infer(torch.zeros(1, 3, H, W))
    for h in handles:
        h.remove()
    return total


def run_child(spec: dict) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                          cwd=REPO, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child {spec} failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def ab(path_a, path_b, repeats: int, rounds: int) -> tuple:
    """CPU ms per frame of two files alternating in one pinned process, `rounds` processes:
    (times of a, times of b, load averages seen)."""
    a, b, loads = [], [], [os.getloadavg()[0]]
    for _ in range(rounds):
        out = run_child({"engine": "ab", "path": str(path_a), "path_b": str(path_b), "threads": 1, "repeats": repeats})
        a += out["ms"]
        b += out["ms_b"]
        loads.append(os.getloadavg()[0])
    return a, b, loads


def write_fp32_int8(net, folder: Path, name: str) -> tuple:
    """(fp32 path, int8 path) of net in folder: exported as write_fp32 does, int8 calibrated on
    8 synthetic frames."""
    from export import quantize
    from export.verify import probe_frame

    path, q = folder / f"{name}-fp32.onnx", folder / f"{name}-int8.onnx"
    lay = write_fp32(net, path)
    quantize.quantize(path, q, lay, [probe_frame((H, W), seed=i) for i in range(8)])
    return path, q


def ab_rows(files: dict, label: str, repeats: int, rounds: int) -> tuple:
    """Markdown rows of a baseline-vs-variant table, one per precision, from
    files {("base" | "variant", precision): path}: CPU ms median / p90 of each (alternating in one
    pinned process, `ab`), the difference, frames each.  Returns (rows, load averages seen)."""
    rows, loads = [], []
    for precision in sorted({p for _, p in files}, key=("fp32", "int8").index):
        base, var, seen = ab(files[("base", precision)], files[("variant", precision)], repeats, rounds)
        loads += seen
        a, b = percentile(base, 50), percentile(var, 50)
        rows.append(f"| {label} {precision} | {a:.1f} / {percentile(base, 90):.1f} | "
                    f"{b:.1f} / {percentile(var, 90):.1f} | {b - a:+.1f} ({100 * (b - a) / a:+.0f} %) | {len(base)} |")
    return rows, loads


def ab_main(argv, doc: str, script: str, build, net_label: str, variant: str, repeats: int = 60) -> int:
    """The whole of a baseline-vs-variant bench (bench_photometric.py, bench_mirror.py): parse
    --repeats / --rounds, build {("base" | "variant", precision): path} in a temporary folder
    with build(folder), time the pairs (ab_rows) and print the table with machine and command."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=repeats, help="frames per file and process")
    ap.add_argument("--rounds", type=int, default=3, help="processes per precision")
    args = ap.parse_args(argv)
    loads = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory(prefix=f"{Path(script).stem}-") as folder:
        rows, seen = ab_rows(build(Path(folder)), net_label, args.repeats, args.rounds)
        loads += seen
    cmd = f"python bench/{Path(script).name} " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"Machine: {cpu_line()}; load average {min(loads):.1f}..{max(loads):.1f}. {time.strftime('%Y-%m-%d')}.\n"
          f"Command: `{cmd.strip()}`\n\n"
          f"| file | plain (baseline): CPU ms median / p90 | {variant}: CPU ms median / p90 "
          "| difference | frames each |\n|---|---|---|---|---|\n" + "\n".join(rows))
    return 0


def percentile(xs, q):
    import numpy as np

    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def measure(args) -> tuple:
    variants = [BASELINE] + (LIGHT[:1] if args.quick else LIGHT)
    folder = Path(tempfile.mkdtemp(prefix="bench-inference-"))
    files, gmac = build_files(folder, variants, int8_for={LIGHT[0]} if args.quick else set(LIGHT))
    cases = []  # (label key, spec)
    for (backbone, width, precision, lay), path in files.items():
        if lay != "NHWC-uint8":  # the NCHW-float file only runs in the preprocessing A/B below
            continue
        for threads in (1, 2):
            cases.append(((backbone, width, precision, lay, "onnxruntime", threads),
                          {"engine": "onnxruntime", "path": str(path), "threads": threads}))
    for backbone, width in gmac:
        for threads in (1, 2):
            cases.append(((backbone, width, "fp32", "NCHW-float", "torch", threads),
                          {"engine": "torch", "backbone": backbone, "width": width, "threads": threads}))
    u8, fl = (files.get((*LIGHT[0], "fp32", lay)) for lay in ("NHWC-uint8", "NCHW-float"))
    if u8 and fl:
        cases.append((("preprocessing", "ab"), {"engine": "ab", "path": str(u8), "path_b": str(fl), "threads": 1}))
    samples = {key: {"ms": [], "ms_b": [], "cpu_ms": [], "rss_mb": 0.0, "torch_loaded": False} for key, _ in cases}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        for key, spec in cases:
            heavy = key[0] == "vgg16"
            spec = dict(spec, repeats=max(3, args.repeats // 6) if heavy else args.repeats,
                        max_s=20.0 if heavy else 10.0)
            out = run_child(spec)
            s = samples[key]
            s["ms"] += out["ms"]
            s["ms_b"] += out.get("ms_b", [])
            s["cpu_ms"] += out["cpu_ms"]
            s["rss_mb"] = max(s["rss_mb"], out["rss_mb"])
            s["torch_loaded"] |= out["torch_loaded"]
            print(f"round {r + 1}/{args.rounds} {key}: median {percentile(out['ms'], 50):.1f} ms "
                  f"(cores {out['cores']})", file=sys.stderr, flush=True)
        loads.append(os.getloadavg()[0])
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()
    return samples, gmac, loads


def cpu_line() -> str:
    name = platform.processor() or "unknown CPU"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
        name = fields.get("Model name", name).strip()
        flags = fields.get("Flags", "")
        isa = ", ".join(f for f in ("avx2", "avx512f", "avx512_vnni", "amx_int8") if f in flags.split())
        return f"{name}, {os.cpu_count()} logical CPUs ({isa})"
    except (OSError, subprocess.SubprocessError):
        return f"{name}, {os.cpu_count()} logical CPUs"


def render(samples, gmac, loads, command) -> str:
    import onnxruntime
    import torch

    def stat(*key):
        s = samples.get(key)
        if not s or not s["ms"]:
            return None
        return {"wall": percentile(s["ms"], 50), "wall90": percentile(s["ms"], 90), "cpu": percentile(s["cpu_ms"], 50),
                "cpu90": percentile(s["cpu_ms"], 90), "rss": s["rss_mb"], "n": len(s["ms"])}

    lines = ["| model | GMAC | engine | precision | 1 core: CPU ms/frame median / p90 | fps (CPU) | x vs vgg16 (CPU) "
             "| 1 core: wall median / p90 ms | 2 threads: wall median / p90 ms | peak RSS MB | frames |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for backbone, width in [BASELINE] + LIGHT:
        if (backbone, width) not in gmac:
            continue
        for engine, precision, lay in (("onnxruntime", "fp32", "NHWC-uint8"), ("onnxruntime", "int8", "NHWC-uint8"),
                                       ("torch", "fp32", "NCHW-float")):
            one, two = (stat(backbone, width, precision, lay, engine, t) for t in (1, 2))
            if not one:
                continue
            ref = stat("vgg16", 1.0, "fp32", lay, engine, 1)
            ratio = f"{ref['cpu'] / one['cpu']:.0f}x" if ref and backbone != "vgg16" else "1x"
            two_s = f"{two['wall']:.1f} / {two['wall90']:.1f}" if two else "-"
            lines.append(f"| {backbone} x{width:g} | {gmac[(backbone, width)]:.2f} | "
                         f"{'ONNX Runtime' if engine == 'onnxruntime' else 'torch eager'} | {precision} | "
                         f"{one['cpu']:.1f} / {one['cpu90']:.1f} | {1e3 / one['cpu']:.0f} | {ratio} | "
                         f"{one['wall']:.1f} / {one['wall90']:.1f} | {two_s} | "
                         f"{max(one['rss'], two['rss'] if two else 0):.0f} | {one['n']} |")
    pre = ""
    ab = samples.get(("preprocessing", "ab"))
    if ab and ab["ms"]:
        u8, fl = percentile(ab["ms"], 50), percentile(ab["ms_b"], 50)
        pre = (f"\nPreprocessing in the graph (mobilenetv2 x1 fp32, 1 core, CPU ms of ModelSession.run from the BGR "
               f"frame, the two files alternating in one process, {len(ab['ms'])} frames each): NHWC-uint8 BGR input "
               f"{u8:.1f} ms vs NCHW-float input + the runtime's numpy preprocessing {fl:.1f} ms: the folded graph "
               f"saves {fl - u8:.1f} ms per frame ({100 * (fl - u8) / fl:.0f} %).\n")
    base = stat("vgg16", 1.0, "fp32", "NHWC-uint8", "onnxruntime", 1)
    robot = ROBOT if ROBOT in gmac else LIGHT[0]  # --quick measures mobilenetv2 x1 only
    robot_name = f"{robot[0]} x{robot[1]:g}"
    fp, q = (stat(*robot, p, "NHWC-uint8", "onnxruntime", 1) for p in ("fp32", "int8"))
    checks = []
    if fp and base:
        best = min((x for x in (fp, q) if x), key=lambda x: x["cpu"])
        checks.append(f"- {robot_name} >= 50 fps on one core: fp32 {1e3 / fp['cpu']:.0f} fps"
                      + (f", int8 {1e3 / q['cpu']:.0f} fps" if q else "")
                      + f" of CPU time -> {'met' if best['cpu'] <= 20.0 else 'NOT met'} (median {best['cpu']:.1f} ms, "
                        f"target <= 20 ms); wall clock under this load: {best['wall']:.1f} ms median")
        checks.append(f"- >= 50x faster than vgg16 in the same run (1 core, ONNX Runtime, CPU time): fp32 "
                      f"{base['cpu'] / fp['cpu']:.0f}x" + (f", int8 {base['cpu'] / q['cpu']:.0f}x" if q else "")
                      + f" -> {'met' if base['cpu'] / best['cpu'] >= 50 else 'NOT met'}")
        eager = stat("vgg16", 1.0, "fp32", "NCHW-float", "torch", 1)
        if eager:
            checks.append(f"- against vgg16 in torch eager instead ({eager['cpu']:.0f} ms CPU, the issue's ~1 s figure): "
                          f"fp32 {eager['cpu'] / fp['cpu']:.0f}x" + (f", int8 {eager['cpu'] / q['cpu']:.0f}x" if q else ""))
        if q:
            checks.append(f"- int8 vs fp32 ({robot_name}, 1 core): {fp['cpu'] / q['cpu']:.2f}x faster")
        both = [f"{b} x{w:g} {p}" for b, w in LIGHT for p in ("fp32", "int8")
                if (x := stat(b, w, p, "NHWC-uint8", "onnxruntime", 1)) and x["cpu"] <= 20.0
                and base["cpu"] / x["cpu"] >= 50 and gmac.get((b, w), 9) <= 1.0]
        checks.append("- light variants meeting all three (<= 20 ms CPU on 1 core, >= 50x vgg16 ONNX Runtime, "
                      f"<= 1.0 GMAC): {', '.join(both) if both else 'none'}")
    if robot in gmac:
        g = gmac[robot]
        checks.append(f"- <= 1.0 GMAC per 628x314 frame: {robot_name} {g:.2f} GMAC -> {'met' if g <= 1.0 else 'NOT met'}")
    ort_torch = any(v["torch_loaded"] for k, v in samples.items() if len(k) > 4 and k[4] == "onnxruntime")
    return (f"{SECTION}\n\n"
            f"Machine: {cpu_line()}; load average {min(loads):.1f}..{max(loads):.1f} during the run (2 cores shared with "
            f"other jobs). ONNX Runtime {onnxruntime.__version__}, torch {torch.__version__}. {time.strftime('%Y-%m-%d')}.\n"
            f"Command: `{command}`\n\n"
            "Random weights (speed only); int8 = QDQ u8s8 per channel, calibrated on 8 synthetic frames, the first "
            "three convolutions left in float as `tracenet export --int8` does (export/quantize.py). One 628x314 "
            "BGR frame per run; ONNX Runtime through runtime.inference.ModelSession (uint8 frame in, preprocessing in "
            "the graph, no spinning), torch eager = TraceNet.infer on the normalised tensor, no_grad. "
            "**1 core** = one thread, process pinned to one core: *CPU ms* is the process's CPU time per frame "
            "(time.process_time), which time slices taken by other jobs do not inflate, so it is what a dedicated core "
            "would take; *wall* is the clock under this run's load. x vs vgg16 = vgg16's CPU ms / this CPU ms, same "
            f"engine, same run. Peak RSS = VmHWM of the inference process"
            f"{'' if ort_torch else ' (the ONNX Runtime processes import no torch)'}.\n\n"
            + "\n".join(lines) + "\n" + pre + "\nTargets:\n" + "\n".join(checks) + "\n")


def append_section(path: Path, text: str):
    """Replace this script's section in the Markdown file (or append it), atomically."""
    from runtime.drivelog import atomic_write_text

    old = path.read_text() if path.exists() else "# Benchmarks\n"
    if SECTION in old:
        head, rest = old.split(SECTION, 1)
        nxt = rest.find("\n## ")
        old = head.rstrip("\n") + ("\n\n" + rest[nxt + 1:] if nxt >= 0 else "")
    atomic_write_text(path, old.rstrip("\n") + "\n\n" + text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30, help="timed frames per process (vgg16: a sixth)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (one process per case each)")
    ap.add_argument("--quick", action="store_true", help="mobilenetv2 x1 and vgg16 only")
    ap.add_argument("--append", metavar="MD", help="write the section into this Markdown file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    samples, gmac, loads = measure(args)
    cmd = "python bench/bench_inference.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = render(samples, gmac, loads, cmd.strip())
    print(text)
    if args.append:
        append_section(Path(args.append), text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
