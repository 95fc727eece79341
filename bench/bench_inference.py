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
LIGHT = [("mobilenetv2", 1.0), ("mobilenetv2", 0.75), ("mobilenetv2", 0.5), ("efficientnet_lite0", 1.0)]
BASELINE = ("vgg16", 1.0)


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
    times = []
    deadline = time.perf_counter() + spec["max_s"]
    for _ in range(spec["repeats"]):
        t0 = time.perf_counter()
        run()
        times.append(1e3 * (time.perf_counter() - t0))
        if time.perf_counter() > deadline and len(times) >= 3:
            break
    return {"ms": times, "rss_mb": peak_rss_mb(), "torch_loaded": "torch" in sys.modules,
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
            t0 = time.perf_counter()
            sess.run(frame)
            times.append(1e3 * (time.perf_counter() - t0))
    return {"ms": ta, "ms_b": tb, "rss_mb": peak_rss_mb(), "torch_loaded": "torch" in sys.modules,
            "cores": sorted(os.sched_getaffinity(0))}


def _random_net(backbone, width):
    import torch

    from train.model import TraceNetConfig, build_model

    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone=backbone, width_mult=width), load_pretrained=False)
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
def build_files(folder: Path, variants, int8_for) -> dict:
    """{(backbone, width, precision, layout): path}, plus GMAC per (backbone, width)."""
    import dataclasses

    import onnx
    import torch

    from export import graph, metadata, quantize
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
            lay = net.layout((H, W), {"weights": "random (benchmark)"})
            lay = dataclasses.replace(lay, input=dataclasses.replace(lay.input, layout=lay_name, color=color))
            model = graph.build_graph(net, nhwc_uint8=lay_name == "NHWC-uint8", color=color)
            metadata.set_metadata(model, metadata.metadata_props(lay, metadata.grid_note(net, (H, W))))
            path = folder / f"{backbone}-{width:g}-fp32-{lay_name}.onnx"
            onnx.save(model, str(path))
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
    samples = {key: {"ms": [], "ms_b": [], "rss_mb": 0.0, "torch_loaded": False} for key, _ in cases}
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

    def stat(key):
        s = samples.get(key)
        return (percentile(s["ms"], 50), percentile(s["ms"], 90), s["rss_mb"], len(s["ms"])) if s and s["ms"] else None

    base = {t: stat(("vgg16", 1.0, "fp32", "NHWC-uint8", "onnxruntime", t)) for t in (1, 2)}
    lines = ["| model | GMAC | engine | precision | 1 core: median / p90 ms | fps | x vs vgg16 | "
             "2 threads: median / p90 ms | x vs vgg16 | peak RSS MB | frames |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    order = [BASELINE] + LIGHT
    for backbone, width in order:
        if (backbone, width) not in gmac:
            continue
        for engine, precision, lay in (("onnxruntime", "fp32", "NHWC-uint8"), ("onnxruntime", "int8", "NHWC-uint8"),
                                       ("torch", "fp32", "NCHW-float")):
            one = stat((backbone, width, precision, lay, engine, 1))
            two = stat((backbone, width, precision, lay, engine, 2))
            if not one:
                continue
            ref1 = base[1] if engine == "onnxruntime" else stat(("vgg16", 1.0, "fp32", "NCHW-float", "torch", 1))
            ref2 = base[2] if engine == "onnxruntime" else stat(("vgg16", 1.0, "fp32", "NCHW-float", "torch", 2))
            x1 = f"{ref1[0] / one[0]:.0f}x" if ref1 and backbone != "vgg16" else "1x"
            x2 = f"{ref2[0] / two[0]:.0f}x" if ref2 and two and backbone != "vgg16" else "1x"
            two_s = f"{two[0]:.1f} / {two[1]:.1f}" if two else "-"
            lines.append(f"| {backbone} x{width:g} | {gmac[(backbone, width)]:.2f} | "
                         f"{'ONNX Runtime' if engine == 'onnxruntime' else 'torch eager'} | {precision} | "
                         f"{one[0]:.1f} / {one[1]:.1f} | {1e3 / one[0]:.0f} | {x1} | {two_s} | {x2} | "
                         f"{max(one[2], two[2] if two else 0):.0f} | {one[3]} |")
    # the folded preprocessing: the same net, fed by the runtime either way, runs alternating
    pre = ""
    ab = samples.get(("preprocessing", "ab"))
    if ab and ab["ms"]:
        u8, fl = percentile(ab["ms"], 50), percentile(ab["ms_b"], 50)
        pre = (f"\nPreprocessing in the graph (mobilenetv2 x1, fp32, 1 core, ModelSession.run from the BGR frame, "
               f"the two files alternating in one process, {len(ab['ms'])} frames each): NHWC-uint8 BGR input "
               f"{u8:.1f} ms vs NCHW-float input with the runtime's numpy preprocessing {fl:.1f} ms: "
               f"{fl - u8:+.1f} ms per frame ({100 * (fl - u8) / fl:+.0f} %) for the folded graph.\n")
    f_u8 = stat((*LIGHT[0], "fp32", "NHWC-uint8", "onnxruntime", 1))
    light1 = stat((*LIGHT[0], "int8", "NHWC-uint8", "onnxruntime", 1))
    light1_fp = f_u8
    checks = []
    if light1_fp and base[1]:
        best = min(x for x in (light1, light1_fp) if x)
        checks.append(f"- light model (mobilenetv2 x1) >= 50 fps on one core: fp32 {1e3 / light1_fp[0]:.0f} fps"
                      + (f", int8 {1e3 / light1[0]:.0f} fps" if light1 else "")
                      + f" -> {'met' if best[0] <= 20.0 else 'NOT met'} (median {best[0]:.1f} ms, target <= 20 ms)")
        checks.append(f"- >= 50x faster than vgg16 in the same run (1 core, ONNX Runtime): fp32 "
                      f"{base[1][0] / light1_fp[0]:.0f}x" + (f", int8 {base[1][0] / light1[0]:.0f}x" if light1 else "")
                      + f" -> {'met' if base[1][0] / best[0] >= 50 else 'NOT met'}")
    if LIGHT[0] in gmac:
        g = gmac[LIGHT[0]]
        checks.append(f"- <= 1.0 GMAC per 628x314 frame: mobilenetv2 x1 {g:.2f} GMAC -> {'met' if g <= 1.0 else 'NOT met'}")
    rss_note = ("Peak RSS is the whole inference process: ONNX Runtime processes import no torch"
                if not any(v["torch_loaded"] for k, v in samples.items() if len(k) > 4 and k[4] == "onnxruntime")
                else "Peak RSS is the whole inference process")
    return (f"{SECTION}\n\n"
            f"Machine: {cpu_line()}; load average {min(loads):.1f}..{max(loads):.1f} during the run (shared with "
            f"other jobs: medians are pessimistic, ratios within the run are the robust numbers). "
            f"ONNX Runtime {onnxruntime.__version__}, torch {torch.__version__}. {time.strftime('%Y-%m-%d')}.\n"
            f"Command: `{command}`\n\n"
            f"Random weights (speed only); int8 = QDQ u8s8 per channel, calibrated on 8 synthetic frames. Input "
            f"628x314 BGR frame, one image per run; ONNX Runtime through runtime.inference.ModelSession "
            f"(uint8 frame in, preprocessing in the graph), torch eager = TraceNet.infer on the normalised tensor. "
            f"x vs vgg16 = vgg16's median / this median, same engine and threads, same run. {rss_note}.\n\n"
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
