"""The pictures in docs/synthetic-campus.md: frames with truth drawn, a top view, lighting.

    python -m train.sim.figures docs/img [--seed 0]

Frames are picked from the truth itself (a 4-way crossing with all three directions in view,
the top bar of a T, the test drive at dusk), rendered without writing a whole campus.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np


def _pick(rows, want, dmin, dmax):
    for i, r in enumerate(rows):
        vis = {a["direction"]: a for a in r["affordances"] if a["visible"]}
        if set(d["direction"] for d in r["affordances"]) == want and set(vis) == want and \
                all(dmin <= vis[k]["distance_m"] <= dmax for k in want if k != "straight"):
            return i
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="render the synthetic campus's documentation pictures")
    ap.add_argument("out", help="folder for the PNGs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from runtime.overlay import draw_affordances, put_text
    from .appearance import DEMO_VARIED, lighting_for_drive
    from .campus import default_camera, frame_paths, plan_campus, truth_rows
    from .ground import build_ground
    from .render import Renderer
    from .topview import draw_top

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cam = default_camera()
    world, jobs, routes = plan_campus(args.seed)
    ground = build_ground(world)

    def frame(plan, light, i, rows):
        img = Renderer(world, ground, cam, light, plan.seed).render(plan.frame_xy[i], float(plan.frame_yaw[i]), i)
        draw_affordances(img, rows[i]["affordances"], "truth")
        put_text(img, f"{plan.name} #{i} action={rows[i]['action']} ({light['name']})", (6, cam.height - 8),
                 (255, 255, 255))
        return img

    demo, dlight, _ = jobs[0]
    test, tlight, _ = jobs[-1]
    drows = truth_rows(demo, cam, frame_paths(len(demo)))
    trows = truth_rows(test, cam, frame_paths(len(test)))
    picks = [("sim-demo-junction.png", demo, dlight, drows, _pick(drows, {"straight", "left", "right"}, 7, 12)),
             ("sim-demo-t.png", demo, dlight, drows, _pick(drows, {"left", "right"}, 6, 11)),
             ("sim-test-dusk.png", test, tlight, trows,
              _pick(trows, {"straight", "left", "right"}, 6, 12) or _pick(trows, {"straight", "right"}, 5, 12))]
    for name, plan, light, rows, i in picks:
        if i is None:
            print(f"no frame found for {name}", file=sys.stderr)
            continue
        cv2.imwrite(str(out / name), frame(plan, light, i, rows))
        print(f"{out / name}: {plan.name} frame {i}")
    # one place under every lighting preset
    i = picks[0][4] or 0
    tiles = []
    for k, preset in enumerate(DEMO_VARIED + ("dusk",)):
        light = lighting_for_drive(preset, np.random.default_rng([args.seed, 99, k]))
        tiles.append(cv2.resize(frame(demo, light, i, drows), (cam.width // 2, cam.height // 2),
                                interpolation=cv2.INTER_AREA))
    grid = np.vstack([np.hstack(tiles[r * 3:r * 3 + 3]) for r in range(2)])
    cv2.imwrite(str(out / "sim-lighting.png"), grid)
    wj = world.to_dict()
    wj["routes"] = {"demo_path": demo.route.xy[::40].tolist(), "test_path": test.route.xy[::40].tolist()}
    top = draw_top(wj, px_per_m=2.5)
    cv2.imwrite(str(out / "sim-campus-top.png"), top)
    print(f"{out / 'sim-lighting.png'}, {out / 'sim-campus-top.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
