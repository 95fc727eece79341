"""Routes through the road graph: the reference path a run follows, and route planning.

A route is a list of node ids.  Its reference path is the centre line of its edges joined by
each node's maneuver arc (turns) or gentle fillet (kinks), sampled every few centimetres, so
that every later step (speed profile, lateral wander, truth) works in one coordinate: the
arc length s along the route.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world import RoadGraph, Maneuver

PATH_STEP_M = 0.05


@dataclass
class RouteManeuver:
    """One maneuver of a route with where it lies along the route (arc length, metres)."""

    index: int               # position of the node in the route's node list
    m: Maneuver
    s_start: float
    s_end: float

    @property
    def s_mid(self) -> float:
        return 0.5 * (self.s_start + self.s_end)


class RoutePath:
    """The reference path of a route: points (N, 2), arc length s (N,), heading (N,)."""

    def __init__(self, graph: RoadGraph, nodes: list, start_offset: float = 0.0,
                 end_offset: float = 0.0, name: str = "route"):
        if len(nodes) < 2:
            raise ValueError("a route needs at least two nodes")
        self.graph, self.nodes, self.name = graph, list(nodes), name
        pieces = [graph.pos(nodes[0])[None, :]]
        self.maneuvers: list[RouteManeuver] = []
        cursor = graph.pos(nodes[0]).copy()
        s = 0.0
        for i in range(1, len(nodes) - 1):
            m = graph.maneuver(nodes[i - 1], nodes[i], nodes[i + 1])
            if m.kind == "uturn":
                raise ValueError(f"route {name} makes a U-turn at node {nodes[i]}")
            s += float(np.linalg.norm(m.start - cursor))
            s0 = s
            pieces.append(_segment(cursor, m.start))
            pieces.append(m.arc)
            s += m.length
            self.maneuvers.append(RouteManeuver(i, m, s0, s))
            cursor = m.end.copy()
        pieces.append(_segment(cursor, graph.pos(nodes[-1])))
        pts = np.concatenate(pieces)
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]
        pts = pts[keep]
        # resample uniformly so lookups by s are a single division
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.r_[0.0, np.cumsum(seg)]
        self.total = float(cum[-1])
        n = int(math.floor(self.total / PATH_STEP_M)) + 1
        ss = np.linspace(0.0, self.total, n)
        self.s = ss
        self.xy = np.stack([np.interp(ss, cum, pts[:, 0]), np.interp(ss, cum, pts[:, 1])], axis=1)
        # scale the maneuvers' s to the measured polyline length (arcs are sampled chords)
        scale = self.total / max(s + float(np.linalg.norm(graph.pos(nodes[-1]) - cursor)), 1e-9)
        for rm in self.maneuvers:
            rm.s_start *= scale
            rm.s_end *= scale
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.start_offset = float(start_offset)
        self.end_offset = float(end_offset)
        if self.start_offset + self.end_offset >= self.total:
            raise ValueError(f"route {name} is shorter than its start and end offsets")

    @property
    def s_begin(self) -> float:
        return self.start_offset

    @property
    def s_finish(self) -> float:
        return self.total - self.end_offset

    def at(self, s):
        """Position (N, 2), heading (N,) and left normal (N, 2) at arc lengths s."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.total)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        return np.stack([x, y], axis=-1), h, np.stack([-np.sin(h), np.cos(h)], axis=-1)

    def edge_at(self, s: float) -> int:
        """Index i of the route edge (nodes[i], nodes[i+1]) the reference point at s is on."""
        i = 0
        for rm in self.maneuvers:
            if s >= rm.s_mid:
                i = rm.index
        return i

    def edge_width_at(self, s) -> np.ndarray:
        s = np.atleast_1d(s)
        bounds = np.array([rm.s_mid for rm in self.maneuvers])
        idx = np.searchsorted(bounds, s, side="right")
        widths = np.array([self.graph.edge(self.nodes[i], self.nodes[i + 1]).width
                           for i in range(len(self.nodes) - 1)])
        return widths[idx]

    def directed_edges(self) -> list:
        return list(zip(self.nodes[:-1], self.nodes[1:]))


def _segment(a, b, step=PATH_STEP_M):
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / step)) + 1)
    return np.linspace(a, b, n)


# --- planning -------------------------------------------------------------------------
def route_features(graph: RoadGraph, nodes: list) -> dict:
    """Counts of what a route does: turns by side and node type, straight passes of branches."""
    f = {"left_junction": 0, "right_junction": 0, "left_t": 0, "right_t": 0, "left_bend": 0,
         "right_bend": 0, "straight_past_branch": 0, "dead_end": 0}
    for i in range(1, len(nodes) - 1):
        m = graph.maneuver(nodes[i - 1], nodes[i], nodes[i + 1])
        kind = graph.node_kind(nodes[i])
        if m.kind == "straight":
            if kind in ("junction", "t_junction"):
                f["straight_past_branch"] += 1
        elif m.is_turn:
            where = {"junction": "junction", "t_junction": "t", "bend": "bend"}.get(kind)
            if where:
                f[f"{m.kind}_{where}"] += 1
    if graph.degree(nodes[-1]) == 1:
        f["dead_end"] = 1
    return f


def route_length(graph: RoadGraph, nodes: list) -> float:
    return float(sum(np.linalg.norm(graph.pos(b) - graph.pos(a)) for a, b in zip(nodes, nodes[1:])))


def random_walk(graph: RoadGraph, rng, start_edge: tuple, max_len: float, p_straight: float = 0.5) -> list:
    """A walk without reusing an edge and without U-turns, up to about max_len metres; where
    the road goes straight on it does so with probability p_straight."""
    a, b = start_edge
    nodes = [a, b]
    used = {frozenset((a, b))}
    length = float(np.linalg.norm(graph.pos(b) - graph.pos(a)))
    while length < max_len:
        options = [m for m in graph.maneuvers(nodes[-2], nodes[-1])
                   if frozenset((m.node, m.to)) not in used]
        if not options:
            break
        straight = [m for m in options if m.kind == "straight"]
        if straight and len(options) > 1 and rng.random() < p_straight:
            m = straight[0]
        else:
            m = options[int(rng.integers(len(options)))]
        used.add(frozenset((m.node, m.to)))
        nodes.append(m.to)
        length += float(np.linalg.norm(graph.pos(m.to) - graph.pos(m.node)))
        if graph.degree(m.to) == 1:
            break
    return nodes


def plan_route(graph: RoadGraph, rng, target_len: float, score_fn, attempts: int = 3000) -> list:
    """The best-scoring random walk (deterministic for a given rng state)."""
    directed = [(e.a, e.b) for e in graph.edges] + [(e.b, e.a) for e in graph.edges]
    directed.sort()
    best, best_score = None, -math.inf
    for _ in range(attempts):
        start = directed[int(rng.integers(len(directed)))]
        if graph.degree(start[0]) == 1 and graph.degree(start[1]) == 1:
            continue
        nodes = random_walk(graph, rng, start, target_len * 1.15, float(rng.uniform(0.2, 0.8)))
        if len(nodes) < 3:
            continue
        sc = score_fn(nodes)
        if sc > best_score:
            best, best_score = nodes, sc
    if best is None:
        raise ValueError("no route found in this road graph")
    return best
