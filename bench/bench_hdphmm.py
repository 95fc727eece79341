"""Benchmark of trajectory labelling (train/labels): scale, sampler recovery, campus targets.

    nice .venv/bin/python bench/bench_hdphmm.py [--quick] [--rendered DIR] [--append docs/benchmarks.md]

1. Scale (the paper's): 21 scripted drives x 10,000 poses over one ~1.3 km route, drives
   covering different parts of it, 5 of them the other way round; features + synchronisation +
   sticky HDP-HMM segmentation timed on one core.
2. Sampler: recovery of generated 3- and 5-regime sequences; Gibbs sweeps per second.
3. The synthetic campus (train.sim; frames left blank, which labelling never reads): labels of the
   demonstration drives against truth.jsonl, both features; with --rendered DIR also a rendered
   campus folder (demo_* drive logs).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: set before numpy loads its BLAS

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from train.labels import hdphmm as H  # noqa: E402
from train.labels import scripted as S  # noqa: E402
from train.labels.features import FeatureParams, drive_tracks  # noqa: E402
from train.labels.pipeline import LabelParams, label_drives, segment  # noqa: E402

BEGIN, END = "<!-- bench_hdphmm -->", "<!-- /bench_hdphmm -->"


def one_core():
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        return True
    except (AttributeError, OSError):
        return False


def scale_route(rng, length=1300.0):
    segs, total = [], 0.0
    while total < length:
        straight = float(rng.uniform(25, 90))
        segs.append(("straight", straight))
        kind = "left" if rng.random() < 0.5 else "right"
        radius, angle = float(rng.uniform(4, 12)), float(rng.uniform(45, 110))
        segs.append((kind, radius, angle))
        total += straight + radius * np.radians(angle)
    segs.append(("straight", 40.0))
    return S.build_route(tuple(segs))


def bench_scale(n_drives=21, n_poses=10_000, sweeps=200, seed=0):
    rng = np.random.default_rng(seed)
    route = scale_route(rng)
    back = route.reversed()
    drives = []
    for i in range(n_drives):
        r = back if i % 4 == 3 else route
        a = float(rng.uniform(0, 0.2)) * r.length
        b = r.length - float(rng.uniform(0, 0.2)) * r.length
        drives.append(S.drive(r, rng, s_from=a, s_to=b, n_poses=n_poses, pose_hz=20.0, uneven=0.3,
                              stops=[a + 100.0], frame_hz=1.0))
    poses = [len(d.poses) for d in drives]
    params = LabelParams(hmm=replace(H.HMMConfig(), sweeps=sweeps, burn_in=sweeps // 2), seed=seed)
    t0 = time.perf_counter()
    tracks = []
    for i, d in enumerate(drives):
        tracks += drive_tracks(i, d.poses.t, d.poses.p, d.poses.q, params.features)[0]
    t1 = time.perf_counter()
    seg = segment(tracks, params, log=None)
    t2 = time.perf_counter()
    chains = seg.reference.chains()
    return {
        "route_m": route.length, "drives": n_drives, "poses": int(np.sum(poses)),
        "poses_per_drive": f"{min(poses)}-{max(poses)}", "samples": int(sum(len(t) for t in tracks)),
        "nodes": len(seg.reference), "chains": len(chains), "features_s": t1 - t0, "sync_s": seg.seconds_sync,
        "hmm_s": seg.seconds_hmm, "total_s": t2 - t0, "sweeps": sweeps, "sweeps_per_s": seg.hmm.sweeps_per_s,
        "states": len(seg.states), "classes": sorted({s.stage for s in seg.states}),
    }


regimes = S.regime_sequence
best_agreement = S.relabelled_agreement


def bench_recovery(seeds=3, T=3000):
    rows = []
    for means, sd in (((-1.0, 0.0, 1.0), 0.3), ((-2.0, -1.0, 0.0, 1.0, 2.0), 0.25)):
        for L in (10, 30):
            agree, states, sps = [], [], []
            for s in range(seeds):
                y, z = regimes(means, sd, T, np.random.default_rng(500 + s))
                res = H.fit([y], H.HMMConfig(L=L, sweeps=150, burn_in=100), H.NIX2Prior.from_data(y, 0.02), seed=s)
                agree.append(best_agreement(res.z[0], z, len(means)))
                states.append(len(res.used_states()))
                sps.append(res.sweeps_per_s)
            rows.append({"regimes": len(means), "L": L, "T": T, "agreement_min": min(agree),
                         "states": states, "sweeps_per_s": float(np.median(sps))})
    return rows


def bench_campus(root, names, feature):
    params = LabelParams(features=replace(FeatureParams(), feature=feature))
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        rep = label_drives([str(root / n) for n in names], out, params, log=None, figures=False)
        secs = time.perf_counter() - t0
    q = rep["quality"]
    return {"feature": feature, "drives": len(names), "frames": rep["frames"], "seconds": secs,
            "all": q["all"], "per_class": q["per_class"], "unlabelled": rep["unlabelled"],
            "states": [(round(s["mean"], 3), s["stage"]) for s in rep["states"]]}


def fmt_campus(title, rows):
    out = [f"**{title}**", "",
           "| feature | drives | frames | labelled (all) | labelled (truth action visible) | agreement | ≤16 px | px median / p90 | distance error median / p90 | unlabelled |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        a = r["all"]
        out.append(f"| {r['feature']} | {r['drives']} | {r['frames']} | {100 * a['labelled_fraction']:.1f}% | "
                   f"{100 * a['labelled_of_labelable']:.1f}% | {100 * a['agreement']:.1f}% | {100 * a['within_cell']:.1f}% | "
                   f"{a['px_median']:.1f} / {a['px_p90']:.1f} | {a['dist_median']:.2f} / {a['dist_p90']:.2f} m | "
                   + ", ".join(f"{k} {v}" for k, v in sorted(r["unlabelled"].items())) + " |")
    out += ["", "| feature | class | labelled | agreement | ≤16 px | px median / p90 | distance error p90 |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        for c, st in r["per_class"].items():
            out.append(f"| {r['feature']} | {c} | {st['labelled']} | {100 * st['agreement']:.1f}% | {100 * st['within_cell']:.1f}% | "
                       f"{st['px_median']:.1f} / {st['px_p90']:.1f} | {st['dist_p90']:.2f} m |")
    out += [""] + [f"States ({r['feature']}): " + ", ".join(f"{m:+.3f} {s}" for m, s in r["states"]) for r in rows] + [""]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller scale run (5 drives x 2,000 poses)")
    ap.add_argument("--rendered", type=Path, help="also label a rendered campus folder (its demo_* drives)")
    ap.add_argument("--append", type=Path, help="write the results section into this markdown file")
    args = ap.parse_args()
    pinned = one_core()
    lines = [BEGIN, "## Trajectory labelling: sticky HDP-HMM (bench/bench_hdphmm.py)", "",
             f"`nice .venv/bin/python bench/bench_hdphmm.py{' --quick' if args.quick else ''} --append docs/benchmarks.md`; "
             f"{platform.processor() or platform.machine()}, {'pinned to one core' if pinned else 'one thread'}, "
             f"Python {platform.python_version()}, numpy {np.__version__}; load average "
             f"{os.getloadavg()[0]:.1f} at the start (a shared machine: times are upper bounds).", ""]

    print("scale ...", file=sys.stderr)
    sc = bench_scale(*((5, 2000) if args.quick else (21, 10_000)))
    lines += ["**Scale** (target: 21 drives x 10,000 poses synchronised and segmented in <= 60 s on one core)", "",
              "| drives | poses | route | track samples | reference nodes (chains) | features | sync | HDP-HMM (sweeps) | total | sweeps/s |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
              f"| {sc['drives']} | {sc['poses']:,} ({sc['poses_per_drive']} each) | {sc['route_m']:.0f} m | {sc['samples']:,} | "
              f"{sc['nodes']:,} ({sc['chains']}) | {sc['features_s']:.1f} s | {sc['sync_s']:.1f} s | "
              f"{sc['hmm_s']:.1f} s ({sc['sweeps']}) | **{sc['total_s']:.1f} s** | {sc['sweeps_per_s']:.1f} |", "",
              f"It found {sc['states']} states: {', '.join(sc['classes'])}.", ""]

    print("recovery ...", file=sys.stderr)
    rec = bench_recovery(2 if args.quick else 3)
    lines += ["**Sampler recovery** (generated regimes, segments 50-200 long, 150 sweeps, 100 burn-in; "
              "agreement after the best one-to-one relabelling; target >= 95 %)", "",
              "| regimes | L | T | min agreement over seeds | states found | sweeps/s |", "|---:|---:|---:|---:|---|---:|"]
    lines += [f"| {r['regimes']} | {r['L']} | {r['T']} | {100 * r['agreement_min']:.1f}% | {r['states']} | {r['sweeps_per_s']:.0f} |"
              for r in rec] + [""]

    try:
        from train.labels.campus_logs import write_campus_logs
    except ImportError:
        write_campus_logs = None
    if write_campus_logs is not None:
        for small in (False, True):
            print(f"campus small={small} ...", file=sys.stderr)
            with tempfile.TemporaryDirectory() as tmp:
                logs = write_campus_logs(tmp, seed=0, small=small)
                demos = sorted(n for n in logs if n.startswith("demo_"))
                rows = [bench_campus(Path(tmp), demos, f) for f in ("angular_speed", "curvature")]
            lines += fmt_campus(f"Synthetic campus, seed 0, {'small' if small else 'default'} world, demo drives "
                                f"(targets: agreement >= 97 %, <= 16 px >= 90 %, labelled >= 95 %)", rows)
    if args.rendered:
        demos = sorted(p.name for p in args.rendered.iterdir() if p.name.startswith("demo_"))
        rows = [bench_campus(args.rendered, demos, "angular_speed")]
        lines += fmt_campus(f"Rendered campus {args.rendered}", rows)
    lines.append(END)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.append:
        old = args.append.read_text() if args.append.exists() else ""
        if BEGIN in old and END in old:
            new = old[:old.index(BEGIN)] + text + old[old.index(END) + len(END) + 1:]
        else:
            new = old.rstrip("\n") + "\n\n" + text
        from runtime.drivelog import atomic_write_text

        atomic_write_text(args.append, new)


if __name__ == "__main__":
    main()
