"""Worlds from an explicit road graph (tests, examples): a straight road, a T-junction, a bend...

    world = world_from_graph({0: (0, 0), 1: (100, 0)}, [(0, 1, 6.0)])
    plan = plan_run(world, [0, 1])
    rows = run_truth(world, plan)             # truth.jsonl rows, no rendering
    render_run(world, plan, "out/straight")   # a full drive log

Scenery is only what is passed in (driveways, boxes, trees), so a test controls what is drawn.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .appearance import lighting_for_drive
from .drives import DrivePlan, simulate_drive
from .routes import RoutePath
from .world import Driveway, Edge, RoadGraph, World


def world_from_graph(nodes: dict, edges, driveways=(), boxes=(), trees=(), seed: int = 0,
                     surface: str = "asphalt", margin: float = 40.0) -> World:
    """edges: Edge objects or (a, b, width[, surface]) tuples; driveways: (4, 2) polygons or
    Driveway objects."""
    es = []
    for k, e in enumerate(edges):
        if isinstance(e, Edge):
            es.append(e)
        else:
            a, b, w = e[:3]
            es.append(Edge(k, int(a), int(b), float(w), e[3] if len(e) > 3 else surface))
    graph = RoadGraph(nodes, es)
    pts = np.array(list(graph.nodes.values()))
    bounds = (float(pts[:, 0].min() - margin), float(pts[:, 1].min() - margin),
              float(pts[:, 0].max() + margin), float(pts[:, 1].max() + margin))
    world = World(graph, seed=seed, bounds=bounds)
    world.style = {"grass": (60, 120, 95), "kerb": (175, 180, 180), "pavement": (150, 155, 160)}
    for d in driveways:
        world.driveways.append(d if isinstance(d, Driveway) else Driveway(np.asarray(d, float), "concrete"))
    for b in boxes:
        (world.cars if b.kind == "car" else world.buildings if b.kind == "building" else world.hedges).append(b)
    world.trees.extend(trees)
    return world


def plan_run(world: World, route_nodes, seed: int = 0, start_offset: float = 5.0, end_offset: float = 5.0,
             kind: str = "demo", lighting: str = "day", name: str = "run", max_stops: int = 0,
             wander: float = 0.4) -> DrivePlan:
    route = RoutePath(world.graph, route_nodes, start_offset, end_offset, name=kind)
    rng = np.random.default_rng([seed, 21])
    return simulate_drive(route, rng, name, kind, lighting, seed, max_stops=max_stops, wander=wander)


def run_truth(world: World, plan: DrivePlan, camera=None) -> list:
    from .campus import default_camera, frame_paths, truth_rows

    camera = camera or default_camera()
    return truth_rows(plan, camera, frame_paths(len(plan)))


def render_run(world: World, plan: DrivePlan, out_dir, camera=None, lighting: str | dict = "day",
               progress=None) -> Path:
    """Render the run into a complete drive log (images, poses, camera.yaml, truth, meta)."""
    from .campus import default_camera, write_drive_log
    from .ground import build_ground

    camera = camera or default_camera()
    light = lighting if isinstance(lighting, dict) else lighting_for_drive(lighting, np.random.default_rng([plan.seed, 22]))
    return write_drive_log(world, build_ground(world), plan, out_dir, camera, light, progress=progress)
