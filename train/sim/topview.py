"""A top view of a campus from its world.json: roads, driveways, buildings, cars, routes.

    python -m train.sim.topview runs/campus/world.json docs/img/campus-top.png
"""
from __future__ import annotations

import json
import sys

import cv2
import numpy as np


def draw_top(world: dict, px_per_m: float = 3.0) -> np.ndarray:
    x0, y0, x1, y1 = world["bounds"]
    W, H = int((x1 - x0) * px_per_m), int((y1 - y0) * px_per_m)
    img = np.full((H, W, 3), (70, 120, 80), np.uint8)

    def px(pts):
        p = np.asarray(pts, float)
        return np.round(np.column_stack([(p[:, 0] - x0) * px_per_m, (y1 - p[:, 1]) * px_per_m]) * 16).astype(np.int32)

    nodes = {int(k): np.array(v) for k, v in world["nodes"].items()}
    for dw in world["driveways"]:
        if dw["lot"]:
            cv2.fillPoly(img, [px(dw["lot"])], (95, 95, 95), cv2.LINE_AA, 4)
        cv2.fillPoly(img, [px(dw["polygon"])], (150, 150, 150), cv2.LINE_AA, 4)
    for e in world["edges"]:
        a, b = nodes[e["a"]], nodes[e["b"]]
        cv2.line(img, tuple(px([a])[0]), tuple(px([b])[0]), (60, 60, 60), max(1, int(e["width"] * px_per_m)),
                 cv2.LINE_AA, 4)
    for bx in world["boxes"]:
        color = {"building": (120, 140, 200), "car": (230, 200, 40), "hedge": (30, 90, 30),
                 "wall": (180, 180, 180), "fence": (90, 90, 90)}.get(bx["kind"], (40, 40, 200))
        cv2.fillPoly(img, [px(bx["footprint"])], color, cv2.LINE_AA, 4)
    for x, y, r in world["trees"]:
        c = px([[x, y]])[0]
        cv2.circle(img, tuple(c), int(r * px_per_m * 16), (40, 80, 40), 1, cv2.LINE_AA, 4)
    for name, color in (("demo_path", (255, 80, 0)), ("test_path", (0, 0, 255))):
        path = world.get("routes", {}).get(name)
        if path:
            cv2.polylines(img, [px(path)], False, color, 2, cv2.LINE_AA, 4)
    kinds = world.get("node_kinds", {})
    for k, p in nodes.items():
        c = tuple(int(v / 16) for v in px([p])[0])
        cv2.putText(img, f"{k}{'' if kinds.get(str(k)) != 'dead_end' else ' end'}", (c[0] + 3, c[1] - 3),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(img, "demo route", (8, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 80, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "test route", (8, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1, cv2.LINE_AA)
    return img


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m train.sim.topview WORLD_JSON OUT_PNG", file=sys.stderr)
        return 2
    with open(argv[0]) as f:
        world = json.load(f)
    cv2.imwrite(argv[1], draw_top(world))
    return 0


if __name__ == "__main__":
    sys.exit(main())
