"""The synthetic campus's world: a road graph with turn geometry, and the scenery around it.

The road graph is the single source of truth for what is drivable: nodes are junctions
(degree >= 3), bends or kinks (degree 2) and dead ends (degree 1); edges are straight road
segments with a width and a surface.  A *maneuver* is what a vehicle does at a node when it
arrives along one edge and leaves along another: "straight" (the road goes on, |turn| < 30 deg),
"left" or "right" (a circular turning arc tangent to both centre lines), or "uturn" (never
driven).  Driveways, parking lots, buildings and parked cars are scenery only: they are drawn
but are not in the graph, so they never appear in the ground truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

STRAIGHT_MAX_DEG = 30.0   # |turn angle| below this continues straight (a kink, not a turn)
UTURN_MIN_DEG = 150.0     # above this a maneuver would be a U-turn: not a drivable direction
ARC_STEP_M = 0.25         # spacing of the poses sampled along a turning arc


@dataclass
class Edge:
    id: int
    a: int
    b: int
    width: float            # metres, kerb to kerb
    surface: str = "asphalt"

    def other(self, n: int) -> int:
        return self.b if n == self.a else self.a


@dataclass
class Maneuver:
    """Driving through `node`, arriving from node `frm` and leaving towards node `to`."""

    node: int
    frm: int
    to: int
    kind: str                # straight / left / right / uturn
    theta: float             # signed turn angle, radians, left positive
    radius: float            # of the arc (inf for an exact straight)
    tangent: float           # distance from the node to where the arc starts / ends
    start: np.ndarray        # (2,) arc start on the incoming centre line
    end: np.ndarray          # (2,) arc end on the outgoing centre line
    arc: np.ndarray          # (M, 2) poses along the arc, start to end

    @property
    def is_turn(self) -> bool:
        return self.kind in ("left", "right")

    @property
    def length(self) -> float:
        return 0.0 if not math.isfinite(self.radius) else self.radius * abs(self.theta)


def unit(v):
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def signed_angle(d1, d2) -> float:
    """Angle from direction d1 to d2, radians, counter-clockwise (left) positive."""
    return math.atan2(d1[0] * d2[1] - d1[1] * d2[0], d1[0] * d2[0] + d1[1] * d2[1])


def classify_turn(theta: float) -> str:
    deg = abs(math.degrees(theta))
    if deg < STRAIGHT_MAX_DEG:
        return "straight"
    if deg > UTURN_MIN_DEG:
        return "uturn"
    return "left" if theta > 0 else "right"


def fillet(corner, d1, d2, radius, step=ARC_STEP_M):
    """Circular arc of `radius` tangent to the line arriving at `corner` along d1 and the line
    leaving it along d2.  Returns (start, end, tangent length, points (M, 2))."""
    theta = signed_angle(d1, d2)
    corner = np.asarray(corner, dtype=float)
    if abs(theta) < 1e-6 or not math.isfinite(radius):
        return corner.copy(), corner.copy(), 0.0, corner[None, :].copy()
    tangent = radius * math.tan(abs(theta) / 2)
    start = corner - d1 * tangent
    end = corner + d2 * tangent
    sign = 1.0 if theta > 0 else -1.0
    normal = np.array([-d1[1], d1[0]]) * sign       # towards the arc's centre
    centre = start + normal * radius
    phi0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
    length = radius * abs(theta)
    n = max(2, int(math.ceil(length / step)) + 1)
    phi = phi0 + sign * np.linspace(0.0, abs(theta), n)
    pts = centre + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    pts[0], pts[-1] = start, end
    return start, end, tangent, pts


class RoadGraph:
    """Nodes (id -> (x, y)) and straight edges; all turn geometry comes from here."""

    def __init__(self, nodes: dict, edges: list):
        self.nodes = {int(k): np.asarray(v, dtype=float) for k, v in nodes.items()}
        self.edges = list(edges)
        self._adj: dict[int, list[Edge]] = {n: [] for n in self.nodes}
        for e in self.edges:
            self._adj[e.a].append(e)
            self._adj[e.b].append(e)
        self._maneuver_cache: dict = {}

    def pos(self, n: int) -> np.ndarray:
        return self.nodes[n]

    def degree(self, n: int) -> int:
        return len(self._adj[n])

    def incident(self, n: int) -> list:
        return self._adj[n]

    def neighbours(self, n: int) -> list:
        return [e.other(n) for e in self._adj[n]]

    def edge(self, a: int, b: int) -> Edge:
        for e in self._adj[a]:
            if e.other(a) == b:
                return e
        raise KeyError(f"no edge between nodes {a} and {b}")

    def direction(self, a: int, b: int) -> np.ndarray:
        return unit(self.nodes[b] - self.nodes[a])

    def turn_radius(self, frm: int, n: int, to: int, kind: str) -> float:
        """Radius a small robot drives: tight at junctions, sweeping at bends, huge at kinks."""
        w_in, w_out = self.edge(frm, n).width, self.edge(n, to).width
        theta = abs(signed_angle(self.direction(frm, n), self.direction(n, to)))
        room = 0.42 * min(np.linalg.norm(self.nodes[n] - self.nodes[frm]),
                          np.linalg.norm(self.nodes[to] - self.nodes[n]))
        if kind == "straight":
            r = 30.0
        elif self.degree(n) >= 3:
            r = float(np.clip(0.25 * (w_in + w_out) + 1.5, 3.5, 6.0))
        else:  # a bend of the road itself: a sweeping curve
            r = float(np.clip(1.3 * (w_in + w_out), 7.0, 12.0))
        if theta > 1e-6:  # keep the arc on this pair of edges
            r = min(r, room / math.tan(theta / 2))
        return r

    def maneuver(self, frm: int, n: int, to: int) -> Maneuver:
        key = (frm, n, to)
        m = self._maneuver_cache.get(key)
        if m is None:
            d1, d2 = self.direction(frm, n), self.direction(n, to)
            theta = signed_angle(d1, d2)
            kind = classify_turn(theta)
            r = self.turn_radius(frm, n, to, kind) if kind != "uturn" else 0.0
            if kind == "uturn":
                c = self.nodes[n]
                m = Maneuver(n, frm, to, kind, theta, 0.0, 0.0, c.copy(), c.copy(), c[None].copy())
            else:
                start, end, tangent, arc = fillet(self.nodes[n], d1, d2, r)
                m = Maneuver(n, frm, to, kind, theta, r, tangent, start, end, arc)
            self._maneuver_cache[key] = m
        return m

    def maneuvers(self, frm: int, n: int) -> list:
        """Every way on from node n for a vehicle arriving from frm (U-turns left out)."""
        out = [self.maneuver(frm, n, to) for to in self.neighbours(n) if to != frm]
        return [m for m in out if m.kind != "uturn"]

    def node_kind(self, n: int) -> str:
        d = self.degree(n)
        if d == 1:
            return "dead_end"
        if d == 2:
            a, b = self.neighbours(n)
            return "bend" if self.maneuver(a, n, b).is_turn else "kink"
        return "t_junction" if d == 3 else "junction"

    def to_dict(self) -> dict:
        return {
            "nodes": {str(k): [float(v[0]), float(v[1])] for k, v in self.nodes.items()},
            "edges": [{"id": e.id, "a": e.a, "b": e.b, "width": e.width, "surface": e.surface}
                      for e in self.edges],
        }


# --- scenery --------------------------------------------------------------------------
@dataclass
class Box:
    """An upright box: buildings, parked cars, hedges, walls, posts."""

    kind: str
    cx: float
    cy: float
    yaw: float
    length: float            # along yaw
    width: float
    z0: float
    z1: float
    color: tuple             # BGR albedo 0..255
    style: int = 0           # per-kind variant (window pattern, car model, ...)

    def footprint(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hl, hw = self.length / 2, self.width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + np.array([self.cx, self.cy])


@dataclass
class Tree:
    x: float
    y: float
    trunk_h: float
    trunk_r: float
    crown_r: float
    color: tuple


@dataclass
class Driveway:
    """An opening in the kerb onto a short paved stub: looks like a branch, is not a route."""

    polygon: np.ndarray      # (4, 2) the stub
    surface: str
    lot: np.ndarray | None = None   # (4, 2) a parking area at its end, if any


@dataclass
class World:
    graph: RoadGraph
    seed: int = 0
    buildings: list = field(default_factory=list)
    cars: list = field(default_factory=list)
    hedges: list = field(default_factory=list)
    posts: list = field(default_factory=list)
    trees: list = field(default_factory=list)
    driveways: list = field(default_factory=list)
    patches: list = field(default_factory=list)     # (polygon, kind) surface repairs / stains
    bounds: tuple = (0.0, 0.0, 1.0, 1.0)             # x0, y0, x1, y1 of the ground raster
    style: dict = field(default_factory=dict)        # seeded colours of grass, kerbs, ...

    def boxes(self) -> list:
        return self.buildings + self.cars + self.hedges + self.posts

    def to_dict(self) -> dict:
        d = self.graph.to_dict()
        d["node_kinds"] = {str(n): self.graph.node_kind(n) for n in self.graph.nodes}
        d["bounds"] = [float(b) for b in self.bounds]
        d["driveways"] = [{"polygon": dw.polygon.round(3).tolist(), "surface": dw.surface,
                           "lot": None if dw.lot is None else dw.lot.round(3).tolist()}
                          for dw in self.driveways]
        d["boxes"] = [{"kind": b.kind, "footprint": b.footprint().round(3).tolist(),
                       "height": round(b.z1, 3)} for b in self.boxes()]
        d["trees"] = [[round(t.x, 3), round(t.y, 3), round(t.crown_r, 3)] for t in self.trees]
        return d
