"""The procedural campus: an irregular street grid thinned into T-junctions and bends, with
dead-end stubs, then scenery (buildings, driveways and parking lots, parked cars, hedges,
trees, lamp posts) placed on a coarse occupancy raster so nothing sits on a road.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .shapes import road_pieces
from .world import Box, Driveway, Edge, RoadGraph, Tree, World, unit

SURFACES = ("asphalt", "asphalt", "worn_asphalt", "concrete", "paving")
OCC_RES = 0.5   # m per cell of the placement raster


# --- the road graph ---------------------------------------------------------------------

def edge_frame(g, e):
    """A road's ends a, b, its length, unit direction d (a -> b) and left normal nrm."""
    a, b = g.pos(e.a), g.pos(e.b)
    d = unit(b - a)
    return a, b, float(np.linalg.norm(b - a)), d, np.array([-d[1], d[0]])

def _angles_ok(graph: RoadGraph) -> bool:
    """No maneuver near the straight/turn threshold or a U-turn; at most one branch per side."""
    for n in graph.nodes:
        for frm in graph.neighbours(n):
            sides = []
            for m in graph.maneuvers(frm, n):
                deg = abs(math.degrees(m.theta))
                if 20 < deg < 45:
                    return False
                sides.append(m.kind)
            if len(sides) != len(set(sides)):
                return False
            # a dead-end-free node must still be passable (no node where every way is a U-turn)
            if graph.degree(n) >= 2 and not sides:
                return False
    return True


def _connected(nodes, edges) -> bool:
    adj = {n: [] for n in nodes}
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    start = next(iter(nodes))
    seen, stack = {start}, [start]
    while stack:
        for m in adj[stack.pop()]:
            if m not in seen:
                seen.add(m)
                stack.append(m)
    return len(seen) == len(nodes)


def campus_graph(rng, small: bool) -> RoadGraph:
    nx, ny = (3, 3) if small else (6, 5)
    lo, hi = (22.0, 27.0) if small else (24.0, 34.0)
    for _attempt in range(200):
        xs = np.r_[0.0, np.cumsum(rng.uniform(lo, hi, nx - 1))]
        ys = np.r_[0.0, np.cumsum(rng.uniform(lo, hi, ny - 1))]
        nodes = {}
        for j in range(ny):
            for i in range(nx):
                nodes[j * nx + i] = (xs[i] + rng.uniform(-3, 3), ys[j] + rng.uniform(-3, 3))
        row_w = rng.choice([4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0], ny)
        col_w = rng.choice([4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0], nx)
        cand = []
        for j in range(ny):
            for i in range(nx - 1):
                cand.append((j * nx + i, j * nx + i + 1, float(row_w[j])))
        for j in range(ny - 1):
            for i in range(nx):
                cand.append((j * nx + i, (j + 1) * nx + i, float(col_w[i])))
        # thin the grid: T-junctions and bends appear where edges go
        keep = list(cand)
        order = rng.permutation(len(cand))
        target_removed = int(round(len(cand) * (0.15 if small else 0.12)))
        removed = 0
        for k in order:
            if removed >= target_removed:
                break
            e = cand[k]
            trial = [x for x in keep if x is not e]
            deg = {}
            for a, b, _ in trial:
                deg[a] = deg.get(a, 0) + 1
                deg[b] = deg.get(b, 0) + 1
            if min(deg.get(n, 0) for n in nodes) < 2:
                continue
            if not _connected(nodes, [(a, b) for a, b, _ in trial]):
                continue
            keep = trial
            removed += 1
        # dead-end stubs off the boundary
        n_stubs = 1 if small else 2
        boundary = [(i, j) for j in range(ny) for i in range(nx)
                    if (i in (0, nx - 1)) != (j in (0, ny - 1))]
        picks = rng.permutation(len(boundary))[:n_stubs]
        nid = max(nodes) + 1
        for k in picks:
            i, j = boundary[k]
            out = np.array([-1.0 if i == 0 else 1.0 if i == nx - 1 else 0.0,
                            -1.0 if j == 0 else 1.0 if j == ny - 1 else 0.0])
            base = np.array(nodes[j * nx + i])
            length = rng.uniform(24, 32)
            nodes[nid] = tuple(base + out * length + rng.uniform(-2, 2, 2) * out[::-1])
            keep.append((j * nx + i, nid, float(rng.choice([4.5, 5.0, 5.5]))))
            nid += 1
        edges = []
        for k, (a, b, w) in enumerate(keep):
            edges.append(Edge(k, a, b, w, str(rng.choice(SURFACES))))
        g = RoadGraph(nodes, edges)
        kinds = [g.node_kind(n) for n in g.nodes]
        if _angles_ok(g) and "bend" in kinds and "t_junction" in kinds and \
                (small or "junction" in kinds) and "dead_end" in kinds:
            return g
    raise RuntimeError("could not lay out a campus road graph")


# --- routes -----------------------------------------------------------------------------
def plan_demo_route(graph: RoadGraph, rng, small: bool) -> list:
    from .routes import plan_route, route_features, route_length

    target = 50.0 if small else 230.0

    def score(nodes):
        f = route_features(graph, nodes)
        length = route_length(graph, nodes)
        lefts = f["left_junction"] + f["left_t"] + f["left_bend"]
        rights = f["right_junction"] + f["right_t"] + f["right_bend"]
        if small:
            return 10 * min(lefts, 1) + 10 * min(rights, 1) + 4 * min(f["straight_past_branch"], 1) \
                - abs(length - target) / 5
        kinds = ["left_junction", "right_junction", "left_t", "right_t", "left_bend", "right_bend"]
        have = sum(1 for k in kinds if f[k] > 0)
        return 12 * have + 7 * min(f["straight_past_branch"], 6) + 5 * f["dead_end"] \
            + min(lefts, 4) + min(rights, 4) - abs(length - target) / 6 - max(length - target, 0) / 2
    return plan_route(graph, rng, target, score, attempts=1500 if small else 4000)


def plan_test_route(graph: RoadGraph, rng, demo: list, small: bool) -> list:
    from .routes import plan_route, route_features

    target = 40.0 if small else 180.0
    fwd = {(a, b) for a, b in zip(demo, demo[1:])}
    rev = {(b, a) for a, b in fwd}

    def score(nodes):
        pairs = list(zip(nodes, nodes[1:]))
        lengths = [float(np.linalg.norm(graph.pos(b) - graph.pos(a))) for a, b in pairs]
        total = sum(lengths)
        same = sum(l for p, l in zip(pairs, lengths) if p in fwd)
        back = sum(l for p, l in zip(pairs, lengths) if p in rev)
        unseen = total - same - back
        f = route_features(graph, nodes)
        lefts = f["left_junction"] + f["left_t"] + f["left_bend"]
        rights = f["right_junction"] + f["right_t"] + f["right_bend"]
        frac_back = back / max(total, 1e-9)
        return unseen / 10 - same / 2 + 25 * (0.2 <= frac_back <= 0.5) + 10 * frac_back + 6 * min(lefts, 2) \
            + 6 * min(rights, 2) + 2 * min(f["straight_past_branch"], 3) - abs(total - target) / 6 \
            - max(total - target, 0) / 2
    return plan_route(graph, rng, target, score, attempts=1500 if small else 4000)


def plan_alternative_routes(graph: RoadGraph, rng, demo: list, test: list, n: int, small: bool) -> list:
    """n more demonstration routes through the demo route's junctions that take *other* branches
    there (approaching them the way the demo route does), and stay off the test route's own roads
    so that the test route stays unfamiliar.  Each route favours (junction, exit) branches the
    earlier ones did not already take, so a crossroads gets both of its other exits.  [] for n = 0."""
    from .routes import plan_route, route_length

    target = 50.0 if small else 230.0
    demo_next = {(a, b): c for a, b, c in zip(demo, demo[1:], demo[2:])}  # approach -> the demo's exit
    demo_edges = {frozenset(p) for p in zip(demo, demo[1:])}
    test_only = {frozenset(p) for p in zip(test, test[1:])} - demo_edges

    def branches(nodes) -> set:
        """(approach, junction, exit) steps where the route leaves a demo junction another way."""
        return {(a, b, c) for a, b, c in zip(nodes, nodes[1:], nodes[2:])
                if (a, b) in demo_next and demo_next[(a, b)] != c and graph.degree(b) >= 3}

    taken, routes = set(), []
    for _ in range(n):
        def score(nodes):
            branch = branches(nodes)
            new = len(branch - taken)
            forbidden = sum(1 for p in zip(nodes, nodes[1:]) if frozenset(p) in test_only)
            return 15 * new + 4 * len(branch) - 60 * forbidden - abs(route_length(graph, nodes) - target) / 6
        nodes = plan_route(graph, rng, target, score, attempts=1500 if small else 4000)
        taken |= branches(nodes)
        routes.append(nodes)
    return routes


# --- scenery ----------------------------------------------------------------------------
class Occupancy:
    """Coarse raster of what is taken (roads and their verges, buildings, driveways)."""

    def __init__(self, bounds, res=OCC_RES):
        self.x0, self.y0, x1, y1 = bounds
        self.res = res
        self.grid = np.zeros((int((y1 - self.y0) / res) + 1, int((x1 - self.x0) / res) + 1), np.uint8)

    def _px(self, poly):
        p = (np.asarray(poly) - [self.x0, self.y0]) / self.res
        return np.round(p).astype(np.int32)

    def mark(self, poly, value=1):
        cv2.fillPoly(self.grid, [self._px(poly)], value)

    def free(self, poly) -> bool:
        mask = np.zeros_like(self.grid)
        cv2.fillPoly(mask, [self._px(poly)], 1)
        return not np.any(self.grid[mask > 0])

    def value_at(self, x, y) -> int:
        i, j = int(round((y - self.y0) / self.res)), int(round((x - self.x0) / self.res))
        if 0 <= i < self.grid.shape[0] and 0 <= j < self.grid.shape[1]:
            return int(self.grid[i, j])
        return 255


def _rect(cx, cy, yaw, length, width):
    return Box("tmp", cx, cy, yaw, length, width, 0, 1, (0, 0, 0)).footprint()


def _color(rng, base, spread):
    return tuple(int(np.clip(b + rng.uniform(-spread, spread), 0, 255)) for b in base)


BUILDING_COLORS = [(70, 80, 150), (90, 110, 170), (150, 160, 170), (170, 185, 200), (120, 150, 190),
                   (200, 200, 195), (110, 120, 130), (80, 100, 120), (160, 175, 210)]
CAR_COLORS = [(40, 40, 40), (200, 200, 200), (230, 230, 230), (60, 60, 160), (140, 70, 30),
              (30, 30, 120), (120, 120, 120), (40, 90, 40), (20, 130, 200), (90, 60, 50)]


def place_scenery(world: World, rng, route_nodes: list) -> None:
    g = world.graph
    occ = Occupancy(world.bounds)
    pieces = road_pieces(g)
    verge = np.zeros_like(occ.grid)
    for poly, e, _ in pieces:
        cv2.fillPoly(verge, [occ._px(poly)], 1)
    for n in g.nodes:  # junction squares
        w = max(e.width for e in g.incident(n))
        c = g.pos(n)
        cv2.circle(verge, tuple(int(v) for v in np.round((c - [occ.x0, occ.y0]) / occ.res)),
                   int(w / occ.res), 1, -1)
    road_only = verge.copy()
    verge = cv2.dilate(verge, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))  # ~2 m verge
    occ.grid = verge.copy()

    # driveways and parking lots along edges, away from the nodes
    for e in g.edges:
        a, b, length, d, nrm = edge_frame(g, e)
        margin_a = (max(x.width for x in g.incident(e.a)) / 2 + 9) if g.degree(e.a) >= 3 else 13
        margin_b = (max(x.width for x in g.incident(e.b)) / 2 + 9) if g.degree(e.b) >= 3 else 13
        if g.degree(e.a) == 1 or g.degree(e.b) == 1:
            continue
        free_len = length - margin_a - margin_b
        if free_len < 5:
            continue
        n_dw = int(rng.integers(0, 3 if free_len > 25 else 2))
        for _ in range(n_dw):
            t = margin_a + rng.uniform(0, free_len)
            side = rng.choice([-1.0, 1.0])
            width = rng.uniform(3.0, 4.8)
            depth = rng.uniform(6.0, 11.0)
            mouth = a + d * t + nrm * side * (e.width / 2 - 0.3)
            centre = mouth + nrm * side * depth / 2
            poly = _rect(centre[0], centre[1], math.atan2(nrm[1], nrm[0]), depth, width)
            lot = None
            lot_centre = mouth + nrm * side * (depth + 7.5)
            lot_poly = _rect(lot_centre[0], lot_centre[1], math.atan2(d[1], d[0]),
                             rng.uniform(14, 22), 15.0)
            probe = _rect(centre[0] + nrm[0] * side * 1.5, centre[1] + nrm[1] * side * 1.5,
                          math.atan2(nrm[1], nrm[0]), depth - 3.0, width + 2)
            if not occ.free(probe):
                continue
            if rng.random() < 0.6 and occ.free(lot_poly):
                lot = lot_poly
                occ.mark(lot_poly, 2)
                # cars in the lot
                ld = d
                for k in range(int(rng.integers(1, 6))):
                    off = rng.uniform(-6, 6)
                    cpos = lot_centre + ld * off + nrm * side * rng.choice([-4.5, 4.5])
                    _park(world, _car(rng, cpos, math.atan2(nrm[1], nrm[0])))
            occ.mark(probe, 2)
            world.driveways.append(Driveway(poly, str(rng.choice(["asphalt", "concrete", "paving", "worn_asphalt"])), lot))

    # parked cars along wide roads, some just before a branch so they hide it
    for e in g.edges:
        if e.width < 6.5 or g.degree(e.a) == 1 or g.degree(e.b) == 1:
            continue
        a, b, length, d, nrm = edge_frame(g, e)
        for end, sgn in ((e.a, 1.0), (e.b, -1.0)):
            if g.degree(end) < 3 or rng.random() > 0.55:
                continue
            # the side where a branch leaves this end
            node = g.pos(end)
            branches = [o for o in g.neighbours(end) if o not in (e.a, e.b)]
            for o in branches:
                bd = unit(g.pos(o) - node)
                side = np.sign(bd @ nrm)
                if side == 0:
                    continue
                w_br = g.edge(end, o).width
                along = w_br / 2 + rng.uniform(1.0, 2.5) + 2.25
                pos = node + d * sgn * along + nrm * side * (e.width / 2 - 1.05)
                car_yaw = math.atan2(d[1], d[0]) + (0 if rng.random() < 0.5 else math.pi)
                _park(world, _car(rng, pos, car_yaw))
                break
        # a row of parallel-parked cars somewhere along the middle
        if rng.random() < 0.5 and length > 40:
            side = rng.choice([-1.0, 1.0])
            t0 = rng.uniform(14, length - 26)
            for k in range(int(rng.integers(1, 4))):
                t = t0 + k * rng.uniform(5.0, 6.5)
                if t > length - 14:
                    break
                pos = a + d * t + nrm * side * (e.width / 2 - 1.05)
                if occ.value_at(*(pos + nrm * side * 1.5)) == 2:
                    continue  # a driveway mouth
                _park(world, _car(rng, pos, math.atan2(d[1], d[0]) + (math.pi if side > 0 else 0)))

    # hedges and walls beside some roads, broken for branches and driveways
    for e in g.edges:
        if rng.random() > 0.45:
            continue
        a, b, length, d, nrm = edge_frame(g, e)
        side = rng.choice([-1.0, 1.0])
        off = e.width / 2 + rng.uniform(1.8, 3.0)
        kind = rng.choice(["hedge", "hedge", "wall", "fence"])
        h = {"hedge": rng.uniform(0.8, 1.6), "wall": rng.uniform(0.7, 1.3), "fence": rng.uniform(1.0, 1.5)}[kind]
        color = {"hedge": _color(rng, (40, 95, 50), 15), "wall": _color(rng, (150, 160, 175), 30),
                 "fence": _color(rng, (90, 90, 90), 20)}[kind]
        t = 10.0
        while t < length - 10.0:
            seg = rng.uniform(4, 9)
            mid = a + d * (t + seg / 2) + nrm * side * off
            fp = _rect(mid[0], mid[1], math.atan2(d[1], d[0]), seg, 0.6 if kind == "hedge" else 0.25)
            if occ.free(fp) and np.all(road_only[np.clip(occ._px(fp)[:, 1], 0, road_only.shape[0] - 1),
                                                 np.clip(occ._px(fp)[:, 0], 0, road_only.shape[1] - 1)] == 0):
                world.hedges.append(Box(kind, mid[0], mid[1], math.atan2(d[1], d[0]), seg,
                                        0.6 if kind == "hedge" else 0.25, 0.0, h, color))
            t += seg
    for hb in world.hedges:
        occ.mark(hb.footprint(), 3)

    # buildings: rejection sampling on what is left, aligned with the nearest road
    x0, y0, x1, y1 = world.bounds
    edge_dirs = [(0.5 * (g.pos(e.a) + g.pos(e.b)), unit(g.pos(e.b) - g.pos(e.a))) for e in g.edges]
    tries = 2500
    for _ in range(tries):
        cx, cy = rng.uniform(x0 + 8, x1 - 8), rng.uniform(y0 + 8, y1 - 8)
        mid = min(edge_dirs, key=lambda md: np.linalg.norm(md[0] - [cx, cy]))
        yaw = math.atan2(mid[1][1], mid[1][0]) + rng.uniform(-0.05, 0.05)
        length, width = rng.uniform(10, 34), rng.uniform(8, 18)
        fp = _rect(cx, cy, yaw, length + 6, width + 6)   # keep a yard around it
        if not occ.free(fp):
            continue
        floors = int(rng.integers(1, 6))
        h = floors * rng.uniform(3.0, 3.6) + rng.uniform(0.3, 1.2)
        color = _color(rng, BUILDING_COLORS[int(rng.integers(len(BUILDING_COLORS)))], 20)
        world.buildings.append(Box("building", cx, cy, yaw, length, width, 0.0, h, color,
                                   int(rng.integers(0, 4))))
        occ.mark(_rect(cx, cy, yaw, length + 2, width + 2), 4)

    # trees: avenues along some roads and scattered ones on the lawns
    for e in g.edges:
        if rng.random() > 0.5:
            continue
        a, b, length, d, nrm = edge_frame(g, e)
        step = rng.uniform(7, 12)
        for side in (-1.0, 1.0):
            off = e.width / 2 + rng.uniform(2.5, 4.0)
            for t in np.arange(rng.uniform(6, 10), length - 6, step):
                p = a + d * t + nrm * side * off
                if occ.value_at(*p) in (0, 1) and verge_ok(road_only, occ, p, 2.0):
                    world.trees.append(_tree(rng, p))
    for _ in range(int((x1 - x0) * (y1 - y0) / 250)):
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if occ.value_at(*p) == 0:
            world.trees.append(_tree(rng, p))
    # a tree line around the edge of the world closes the horizon
    per = 2 * ((x1 - x0) + (y1 - y0))
    for k in range(int(per / 6)):
        t = k * 6 + rng.uniform(-2, 2)
        p = _perimeter_point(world.bounds, t, inset=rng.uniform(3, 8))
        if occ.value_at(*p) == 0:
            world.trees.append(_tree(rng, p, big=True))

    # lamp posts along some roads; bollards closing the dead ends
    for e in g.edges:
        if rng.random() > 0.4:
            continue
        a, b, length, d, nrm = edge_frame(g, e)
        side = rng.choice([-1.0, 1.0])
        for t in np.arange(8, length - 8, rng.uniform(18, 26)):
            p = a + d * t + nrm * side * (e.width / 2 + 0.8)
            if road_only[min(max(int(round((p[1] - occ.y0) / occ.res)), 0), road_only.shape[0] - 1),
                         min(max(int(round((p[0] - occ.x0) / occ.res)), 0), road_only.shape[1] - 1)] == 0:
                world.posts.append(Box("post", p[0], p[1], 0.0, 0.15, 0.15, 0.0, rng.uniform(3.5, 5.0),
                                       (60, 60, 60)))
    for n in g.nodes:
        if g.degree(n) != 1:
            continue
        o = g.neighbours(n)[0]
        d = unit(g.pos(n) - g.pos(o))
        nrm = np.array([-d[1], d[0]])
        w = g.edge(n, o).width
        end = g.pos(n) + d * 1.6
        for k in np.linspace(-w / 2 + 0.4, w / 2 - 0.4, max(3, int(w / 1.3))):
            p = end + nrm * k
            world.posts.append(Box("bollard", p[0], p[1], 0.0, 0.2, 0.2, 0.0, 0.9, (40, 40, 200)))
        wall_c = end + d * 1.5
        world.hedges.append(Box("hedge", wall_c[0], wall_c[1], math.atan2(d[1], d[0]), 1.0, w + 6, 0.0,
                                rng.uniform(1.2, 2.0), _color(rng, (40, 95, 50), 15)))

    # surface patches (repairs, stains) on the roads
    for poly, e, _ in pieces:
        if e is None:
            continue
        for _ in range(int(rng.integers(0, 4))):
            k = int(rng.integers(0, len(poly) // 2))
            c = 0.5 * (poly[k] + poly[len(poly) - 1 - k]) + rng.uniform(-1.5, 1.5, 2)
            world.patches.append((_rect(c[0], c[1], rng.uniform(0, math.pi), rng.uniform(1, 4),
                                        rng.uniform(0.8, 2.5)), str(rng.choice(["dark", "light"]))))


def verge_ok(road_only, occ, p, clearance):
    r = int(clearance / occ.res)
    i, j = int(round((p[1] - occ.y0) / occ.res)), int(round((p[0] - occ.x0) / occ.res))
    win = road_only[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1]
    return not np.any(win)


def _perimeter_point(bounds, t, inset):
    x0, y0, x1, y1 = bounds
    w, h = x1 - x0, y1 - y0
    t = t % (2 * (w + h))
    if t < w:
        return np.array([x0 + t, y0 + inset])
    t -= w
    if t < h:
        return np.array([x1 - inset, y0 + t])
    t -= h
    if t < w:
        return np.array([x1 - t, y1 - inset])
    t -= w
    return np.array([x0 + inset, y1 - t])


def _park(world: World, car: Box) -> bool:
    """Add a parked car unless it would overlap one already there."""
    for other in world.cars:
        if math.hypot(other.cx - car.cx, other.cy - car.cy) < 0.5 * (other.length + car.length) + 0.4:
            return False
    world.cars.append(car)
    return True


def _car(rng, pos, yaw) -> Box:
    color = _color(rng, CAR_COLORS[int(rng.integers(len(CAR_COLORS)))], 12)
    return Box("car", float(pos[0]), float(pos[1]), float(yaw), rng.uniform(3.9, 4.7), rng.uniform(1.7, 1.9),
               0.0, rng.uniform(1.4, 1.6), color, int(rng.integers(0, 3)))


def _tree(rng, p, big=False) -> Tree:
    crown = rng.uniform(2.5, 4.5) if big else rng.uniform(1.5, 3.2)
    return Tree(float(p[0]), float(p[1]), rng.uniform(1.8, 3.5) * (1.3 if big else 1.0), rng.uniform(0.12, 0.25),
                crown, _color(rng, (45, 105, 60), 25))


def make_campus(seed: int, small: bool = False):
    """(World, demo route nodes, test route nodes) for a seed."""
    rng = np.random.default_rng([seed, 1])
    graph = campus_graph(rng, small)
    demo = plan_demo_route(graph, rng, small)
    test = plan_test_route(graph, rng, demo, small)
    pts = np.array(list(graph.nodes.values()))
    margin = 35.0
    bounds = (float(pts[:, 0].min() - margin), float(pts[:, 1].min() - margin),
              float(pts[:, 0].max() + margin), float(pts[:, 1].max() + margin))
    world = World(graph, seed=seed, bounds=bounds)
    world.style = {
        "grass": _color(rng, (60, 120, 95), 18),
        "kerb": _color(rng, (175, 180, 180), 15),
        "pavement": _color(rng, (150, 155, 160), 20),
    }
    place_scenery(world, rng, [demo, test])
    return world, demo, test
