"""The synthetic campus end to end: world -> routes -> runs -> rendered drive logs with truth.

    generate(out_dir, seed=0, small=False, demo_drives=None, vary_lighting=False)

writes out_dir/demo_00 ... demo_{N-1} (the demonstration route, driven N times), test_00 (a
route over unseen roads plus parts of the demonstration route in reverse, in other light) and
out_dir/world.json (the road graph, scenery outlines and routes, for top views).  Everything is
a function of the seed: the same seed gives byte-identical drive logs.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import time
from pathlib import Path

import numpy as np

from runtime.camera import Camera, yaw_to_quat
from runtime.drivelog import Poses, atomic_write_text, write_drive
from .appearance import DEMO_VARIED, lighting_for_drive
from .drives import DrivePlan, simulate_drive
from .routes import RoutePath
from .truth import frame_truth
from .world import World

FX = 320.0            # px: ~89 deg horizontal field of view at 628 px, so side branches show
JPEG_QUALITY = 90
DEFAULT_DEMO_DRIVES = 5
SMALL_DEMO_DRIVES = 2


def default_camera(width: int = 628, height: int = 314, fx: float = FX) -> Camera:
    k = np.array([[fx, 0.0, (width - 1) / 2], [0.0, fx, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(width, height, k, np.zeros(5), [0.3, 0.0, 1.2], [0.0, 0.12, 0.0])


def truth_rows(plan: DrivePlan, camera: Camera, paths: list) -> list:
    rows = []
    for t, s, xy, yaw, rel in zip(plan.frame_t, plan.frame_s, plan.frame_xy, plan.frame_yaw, paths):
        action, aff = frame_truth(plan.route, float(s), xy, float(yaw), camera)
        rows.append({"t": round(float(t), 6), "image": rel, "action": action, "affordances": aff})
    return rows


def frame_paths(n: int) -> list:
    return [f"images/{i:06d}.jpg" for i in range(n)]


def familiar_segments(plan: DrivePlan, demo_nodes) -> list:
    """Frame ranges of a run over roads the demonstration route drives (either way) or not."""
    fwd = {(a, b) for a, b in zip(demo_nodes, demo_nodes[1:])}
    rev = {(b, a) for a, b in fwd}
    nodes = plan.route.nodes
    labels = []
    for s in plan.frame_s:
        i = plan.route.edge_at(float(s))
        e = (nodes[i], nodes[i + 1])
        labels.append("demo_same_way" if e in fwd else "demo_reversed" if e in rev else "unseen")
    segs, start = [], 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            segs.append({"frames": [start, i - 1], "roads": labels[start]})
            start = i
    return segs


def write_drive_log(world: World, ground, plan: DrivePlan, out_dir, camera: Camera, light: dict,
                    meta_extra: dict | None = None, progress=None) -> Path:
    """Render a planned run into a drive log folder (written beside it, then renamed)."""
    import cv2

    from .render import Renderer

    cv2.setNumThreads(1)
    out_dir = Path(out_dir)
    tmp = out_dir.parent / f".{out_dir.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    renderer = Renderer(world, ground, camera, light, plan.seed)
    paths = frame_paths(len(plan))
    t0 = time.time()
    for i, (xy, yaw) in enumerate(zip(plan.frame_xy, plan.frame_yaw)):
        img = renderer.render(xy, float(yaw), i)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        (tmp / paths[i]).write_bytes(buf.tobytes())
        if progress and (i + 1) % 250 == 0:
            progress(f"  {plan.name}: {i + 1}/{len(plan)} frames ({(i + 1) / (time.time() - t0):.0f} fps)")
    rows = truth_rows(plan, camera, paths)
    poses = Poses(plan.pose_t, np.column_stack([plan.pose_xy, np.zeros(len(plan.pose_t))]),
                  yaw_to_quat(plan.pose_yaw))
    meta = {"name": plan.name, "route": plan.kind, "lighting": light["name"], "seed": int(plan.seed),
            "source": "tracenet synthetic campus", "frames": len(plan),
            "duration_s": round(float(plan.frame_t[-1] - plan.frame_t[0]), 3),
            "route_length_m": round(float(plan.route.s_finish - plan.route.s_begin), 2),
            "route_nodes": [int(n) for n in plan.route.nodes],
            "stops": [[round(s, 2), round(d, 2)] for s, d in plan.stops],
            "poses": "localisation output with noise; images and truth.jsonl use the true pose"}
    meta.update(meta_extra or {})
    write_drive(tmp, camera, poses, plan.frame_t, paths, truth=rows, meta=meta)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    os.replace(tmp, out_dir)
    if progress:
        progress(f"  {plan.name}: {len(plan)} frames, {plan.frame_t[-1]:.0f} s, light {light['name']} "
                 f"({len(plan) / max(time.time() - t0, 1e-9):.0f} fps)")
    return out_dir


# --- the whole campus -----------------------------------------------------------------
_JOB: dict = {}   # what a worker process holds: the world, its ground raster and every run


def _init_worker(world, camera, jobs, out, verbose):
    """Worker start (spawned, not forked: a fork can inherit OpenCV's thread pool mid-lock)."""
    import cv2

    from .ground import build_ground

    cv2.setNumThreads(1)
    _JOB.update(world=world, ground=build_ground(world), camera=camera, plans=jobs, out=out,
                progress=(lambda m: print(m, flush=True)) if verbose else None)


def _work(i: int) -> str:
    j = _JOB
    plan, light, extra = j["plans"][i]
    write_drive_log(j["world"], j["ground"], plan, j["out"] / plan.name, j["camera"], light, extra,
                    j["progress"])
    return plan.name


def plan_campus(seed: int = 0, small: bool = False, demo_drives: int | None = None,
                vary_lighting: bool = False, test_lighting: str = "dusk", alt_routes: int = 0):
    """World, routes and every run, without rendering: (world, [(plan, light, meta)], routes).

    alt_routes: that many more demonstration drives, alt_00.., each on its own route through the
    demo route's junctions taking other branches (layout.plan_alternative_routes).  Planned with
    their own random streams after everything else, so the world and the demo / test drives are
    the same as without them."""
    from .layout import make_campus, plan_alternative_routes

    world, demo_nodes, test_nodes = make_campus(seed, small)
    n_demo = demo_drives if demo_drives is not None else (SMALL_DEMO_DRIVES if small else DEFAULT_DEMO_DRIVES)
    if n_demo < 1:
        raise ValueError("--demo-drives must be at least 1")
    demo_route = RoutePath(world.graph, demo_nodes, *_offsets(world, demo_nodes, small), name="demo")
    test_route = RoutePath(world.graph, test_nodes, *_offsets(world, test_nodes, small), name="test")
    rng = np.random.default_rng([seed, 5])
    sun_azim0 = float(rng.uniform(0, 360))
    jobs = []
    for k in range(n_demo + 1):
        is_test = k == n_demo
        name = "test_00" if is_test else f"demo_{k:02d}"
        run_seed = int(np.random.default_rng([seed, 6, k]).integers(2 ** 31))
        run_rng = np.random.default_rng([seed, 7, k])
        preset = test_lighting if is_test else (DEMO_VARIED[k % len(DEMO_VARIED)] if vary_lighting else "day")
        light = lighting_for_drive(preset, run_rng)
        if not is_test:
            light["sun_azim"] = (sun_azim0 + run_rng.uniform(-40, 40)) % 360
        route = test_route if is_test else demo_route
        plan = simulate_drive(route, run_rng, name, "test" if is_test else "demo", preset, run_seed)
        extra = {"world_seed": int(seed), "drive_index": k}
        if is_test:
            extra["segments"] = familiar_segments(plan, demo_nodes)
        jobs.append((plan, light, extra))
    routes = {"demo": demo_nodes, "test": test_nodes}
    alts = plan_alternative_routes(world.graph, np.random.default_rng([seed, 9]), demo_nodes, test_nodes,
                                   alt_routes, small)
    for j, nodes in enumerate(alts):
        name = f"alt_{j:02d}"
        run_rng = np.random.default_rng([seed, 10, j])
        preset = DEMO_VARIED[j % len(DEMO_VARIED)] if vary_lighting else "day"
        light = lighting_for_drive(preset, run_rng)
        light["sun_azim"] = (sun_azim0 + run_rng.uniform(-40, 40)) % 360
        route = RoutePath(world.graph, nodes, *_offsets(world, nodes, small), name=name)
        plan = simulate_drive(route, run_rng, name, "alt", preset, int(run_rng.integers(2 ** 31)))
        jobs.append((plan, light, {"world_seed": int(seed), "drive_index": n_demo + 1 + j}))
        routes[name] = nodes
    return world, jobs, routes


def _offsets(world: World, nodes, small: bool = False) -> tuple:
    """Start a little way along the first edge; stop short of a dead end's kerb."""
    g = world.graph
    first = float(np.linalg.norm(g.pos(nodes[1]) - g.pos(nodes[0])))
    last = float(np.linalg.norm(g.pos(nodes[-1]) - g.pos(nodes[-2])))
    frac, cap = (0.45, 14.0) if small else (0.3, 10.0)
    start = min(frac * first, cap) if g.degree(nodes[0]) > 1 else 3.0
    end = 3.0 if g.degree(nodes[-1]) == 1 else min(frac * last, cap)
    return start, end


def _remove_stale_drives(out: Path, names: set) -> None:
    """Drop drives a previous run of the sim left here (e.g. demo_07 of an 8-drive world)."""
    import re

    import yaml

    for d in out.iterdir():
        if d.is_dir() and re.fullmatch(r"(demo|test|alt)_\d\d", d.name) and d.name not in names:
            try:
                meta = yaml.safe_load((d / "meta.yaml").read_text()) or {}
            except (OSError, yaml.YAMLError):
                continue
            if meta.get("source") == "tracenet synthetic campus":
                shutil.rmtree(d)


def generate(out_dir, seed: int = 0, small: bool = False, demo_drives: int | None = None,
             vary_lighting: bool = False, test_lighting: str = "dusk", workers: int = 2,
             progress=print, only=None, alt_routes: int = 0) -> dict:
    """Write the campus's drive logs and world.json under out_dir; returns a summary.

    only: names of the drives to write (e.g. ["test_00"]); the others are planned, not rendered,
    so what is written is identical to a full run's."""
    from .ground import build_ground

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    camera = default_camera()
    world, jobs, routes = plan_campus(seed, small, demo_drives, vary_lighting, test_lighting, alt_routes)
    all_jobs = jobs
    if only is not None:
        unknown = set(only) - {j[0].name for j in jobs}
        if unknown:
            raise ValueError(f"no drive named {', '.join(sorted(unknown))} in this campus")
        jobs = [j for j in jobs if j[0].name in set(only)]
    if progress:
        progress(f"campus seed {seed}: {len(world.graph.nodes)} nodes, {len(world.graph.edges)} roads, "
                 f"{len(world.buildings)} buildings, {len(world.cars)} parked cars, "
                 f"{len(world.driveways)} driveways; {len(jobs)} drives, "
                 f"{sum(len(j[0]) for j in jobs)} frames (world built in {time.time() - t0:.1f} s)")
    wj = world.to_dict()
    wj["routes"] = {k: [int(n) for n in v] for k, v in routes.items()}
    for plan, _, _ in all_jobs:
        if plan.name in ("demo_00", "test_00"):
            wj["routes"][plan.kind + "_path"] = plan.route.xy[::40].round(2).tolist()
    wj["camera"] = camera.to_dict()
    atomic_write_text(out / "world.json", json.dumps(wj))
    try:
        if workers > 1 and len(jobs) > 1:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker,
                          initargs=(world, camera, jobs, out, progress is not None)) as pool:
                # longest first, so the workers finish together
                order = sorted(range(len(jobs)), key=lambda i: -len(jobs[i][0]))
                for name in pool.imap_unordered(_work, order):
                    pass
        else:
            _JOB.update(world=world, ground=build_ground(world), camera=camera, plans=jobs, out=out,
                        progress=progress)
            for i in range(len(jobs)):
                _work(i)
    finally:
        _JOB.clear()
    if only is None:
        _remove_stale_drives(out, {j[0].name for j in jobs})
    summary = {"out": str(out), "seed": seed, "drives": [j[0].name for j in jobs],
               "frames": int(sum(len(j[0]) for j in jobs)), "seconds": round(time.time() - t0, 1)}
    if progress:
        progress(f"wrote {len(jobs)} drives, {summary['frames']} frames to {out} in {summary['seconds']} s")
    return summary
