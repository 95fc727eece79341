"""Road surface outlines in the world plane: the ribbons the ground raster and the scenery
placement both use (the road graph stays the one truth of what is drivable)."""
from __future__ import annotations

import numpy as np

from .world import RoadGraph, unit

DEAD_END_OVERRUN_M = 1.0   # the paving goes a little past a dead end's node, up to its kerb


def ribbon(poly: np.ndarray, width0: float, width1: float | None = None) -> np.ndarray:
    """Polygon of a strip of the given width (tapering to width1) around polyline poly (N, 2)."""
    poly = np.asarray(poly, dtype=float)
    width1 = width0 if width1 is None else width1
    d = np.gradient(poly, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    w = np.linspace(width0, width1, len(poly))[:, None] / 2
    return np.concatenate([poly + n * w, (poly - n * w)[::-1]])


def edge_segment(graph: RoadGraph, e) -> tuple:
    """The straight part of an edge: from node a (or its bend's tangent point) to node b."""
    ends = []
    for n, other in ((e.a, e.b), (e.b, e.a)):
        p = graph.pos(n).copy()
        if graph.degree(n) == 2:
            nb = [x for x in graph.neighbours(n) if x != other][0]
            m = graph.maneuver(other, n, nb)
            p = m.start.copy()
        elif graph.degree(n) == 1:
            p = p + unit(graph.pos(n) - graph.pos(other)) * DEAD_END_OVERRUN_M
        ends.append(p)
    return ends[0], ends[1]


def road_pieces(graph: RoadGraph) -> list:
    """(polygon, edge or None, kind) for every piece of road surface: each edge's straight
    part and each bend's (or kink's) curved ribbon."""
    out = []
    for e in sorted(graph.edges, key=lambda e: e.width):
        a, b = edge_segment(graph, e)
        out.append((ribbon(np.array([a, b]), e.width), e, "edge"))
    for n in graph.nodes:
        if graph.degree(n) != 2:
            continue
        a, b = graph.neighbours(n)
        m = graph.maneuver(a, n, b)
        if len(m.arc) < 2:
            continue
        ea, eb = graph.edge(a, n), graph.edge(n, b)
        wide = ea if ea.width >= eb.width else eb
        out.append((ribbon(m.arc, ea.width + 0.05, eb.width + 0.05), wide, "curve"))
    return out
