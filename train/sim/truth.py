"""Complete ground-truth affordances from the road graph (drive-log spec, truth.jsonl).

Nothing here looks at the trajectory: the route plan says only *where on the graph* the
vehicle is (which edge it is on, or which turning arc it is driving) and which way the run
itself chose (the demonstrated action).  Every drivable direction comes from the graph:

- turns: each turning maneuver of the node ahead (and of nodes reached by going straight on)
  whose arc starts within MAX_DIST (straight line) of the base; listed until the vehicle has
  passed the node (or, for the route's own turn, while it drives the arc: distance 0).
  (u, v) = centroid of the arc poses within MAX_DIST that project into the image; distance =
  to the arc pose whose projection is nearest that centroid.
- straight: the centre line going on ahead with no turn (through junctions that have a
  straight continuation, stopping at a bend's arc, a junction with no way straight on, or a dead
  end) reaches MAX_DIST straight-line distance from the base; (u, v) is the projection of that
  centre-line point and distance_m its straight-line distance (= MAX_DIST).
"""
from __future__ import annotations

import math

import numpy as np

from .routes import RoutePath
from .world import Maneuver, RoadGraph

MAX_DIST = 15.0
CLASSES = ("straight", "left", "right")
CHAIN_LIMIT_M = 60.0   # how far along the graph to look for arcs that start within MAX_DIST


def _project(camera, pts_xy, p_xy, q):
    pts = np.column_stack([pts_xy, np.zeros(len(pts_xy))])
    return camera.project_world(pts, np.array([p_xy[0], p_xy[1], 0.0]), q)


def _turn_entry(camera, m: Maneuver, p_xy, q, on_arc: bool, max_dist: float) -> dict:
    d = np.linalg.norm(m.arc - p_xy, axis=1)
    near = d <= max_dist
    entry = {"direction": m.kind}
    if near.any():
        uv, ok = _project(camera, m.arc[near], p_xy, q)
        if ok.any():
            uv_ok = uv[ok]
            c = uv_ok.mean(axis=0)
            j = int(np.argmin(np.linalg.norm(uv_ok - c, axis=1)))
            dist = 0.0 if on_arc else float(d[near][ok][j])
            entry.update(visible=True, u=round(float(c[0]), 2), v=round(float(c[1]), 2),
                         distance_m=round(dist, 3))
            return entry
    dist = 0.0 if on_arc else float(np.linalg.norm(m.start - p_xy))
    entry.update(visible=False, distance_m=round(dist, 3))
    return entry


def _point_at_distance(poly: np.ndarray, p_xy, r: float):
    """First point along polyline `poly` at straight-line distance r from p (None if never)."""
    if len(poly) < 2:
        return None
    for a, b in zip(poly[:-1], poly[1:]):
        da, db = np.linalg.norm(a - p_xy), np.linalg.norm(b - p_xy)
        if da < r <= db:
            # |a + t (b - a) - p| = r, the root in [0, 1]
            d, f = b - a, a - p_xy
            qa, qb, qc = d @ d, 2 * f @ d, f @ f - r * r
            disc = max(qb * qb - 4 * qa * qc, 0.0)
            t = (-qb + math.sqrt(disc)) / (2 * qa)
            return a + np.clip(t, 0.0, 1.0) * d
    return None


def _walk_straight(graph: RoadGraph, start_xy, frm: int, node: int, p_xy, max_dist):
    """Follow the road straight on from start_xy (heading frm -> node).

    Returns (centre-line polyline of the straight way on, turning maneuvers met on the way whose
    arcs start within max_dist, the first node's included)."""
    poly = [np.asarray(start_xy, dtype=float)]
    turns = []
    length = 0.0
    while True:
        ms = graph.maneuvers(frm, node)
        turns += [m for m in ms if m.is_turn and np.linalg.norm(m.start - p_xy) <= max_dist]
        straight = [m for m in ms if m.kind == "straight"]
        if graph.degree(node) == 2 and ms and not straight:
            poly.append(ms[0].start)  # a bend: straight driving ends where the curve begins
            break
        length += float(np.linalg.norm(graph.pos(node) - poly[-1]))
        poly.append(graph.pos(node))
        if not straight or length > CHAIN_LIMIT_M:
            break  # dead end, or a junction with no way straight on (top bar of a T)
        frm, node = node, straight[0].to
    return np.array(poly), turns


def _straight_entry(camera, poly, p_xy, q, max_dist):
    pt = _point_at_distance(poly, p_xy, max_dist)
    if pt is None:
        return None
    uv, ok = _project(camera, pt[None, :], p_xy, q)
    entry = {"direction": "straight"}
    if ok[0]:
        entry.update(visible=True, u=round(float(uv[0, 0]), 2), v=round(float(uv[0, 1]), 2))
    else:
        entry.update(visible=False)
    entry["distance_m"] = round(float(np.linalg.norm(pt - p_xy)), 3)
    return entry


def _closest_on_segment(a, b, p):
    d = b - a
    t = float(np.clip((p - a) @ d / max(d @ d, 1e-12), 0.0, 1.0))
    return a + t * d


def frame_truth(route: RoutePath, s: float, p_xy, yaw: float, camera, max_dist: float = MAX_DIST):
    """(action, affordances) for a vehicle at true position p_xy, heading yaw, route position s."""
    from runtime.camera import yaw_to_quat

    graph = route.graph
    p_xy = np.asarray(p_xy, dtype=float)
    q = yaw_to_quat(yaw)
    nodes = route.nodes

    # where on the graph: the first route maneuver not yet passed
    nxt = None
    for rm in route.maneuvers:
        passed = s > rm.s_end if rm.m.is_turn else s >= rm.s_mid
        if not passed:
            nxt = rm
            break

    entries = []
    if nxt is not None and nxt.m.is_turn and s >= nxt.s_start:
        # on the route's own turning arc: that turn, at distance 0, and what lies beyond it
        m = nxt.m
        entries.append(_turn_entry(camera, m, p_xy, q, True, max_dist))
        after = nodes[nxt.index + 1]
        _, turns = _walk_straight(graph, m.end, m.node, after, p_xy, max_dist)
        entries += [_turn_entry(camera, t, p_xy, q, False, max_dist) for t in turns]
    else:
        i = nxt.index if nxt is not None else len(nodes) - 1   # the node ahead
        frm, node = nodes[i - 1], nodes[i]
        start = _closest_on_segment(graph.pos(frm), graph.pos(node), p_xy)
        # every turn of the node ahead (until it is passed) and beyond whose arc starts in reach
        poly, turns = _walk_straight(graph, start, frm, node, p_xy, max_dist)
        entries += [_turn_entry(camera, t, p_xy, q, False, max_dist) for t in turns]
        st = _straight_entry(camera, poly, p_xy, q, max_dist)
        if st is not None:
            entries.append(st)

    # one entry per direction, in class order: the nearest one that projects into the image, else
    # the nearest (the spec: visible false only where *nothing* of the direction is in the image)
    best = {}
    for e in entries:
        k = e["direction"]
        if k not in best or (not e["visible"], e["distance_m"]) < (not best[k]["visible"], best[k]["distance_m"]):
            best[k] = e
    affordances = [best[k] for k in CLASSES if k in best]
    return demonstrated_action(route, s, p_xy, max_dist), affordances


def demonstrated_action(route: RoutePath, s: float, p_xy, max_dist: float = MAX_DIST) -> str:
    """What the run itself does here: its next turn if that arc starts within reach (or it is
    on the arc), else straight."""
    for rm in route.maneuvers:
        if not rm.m.is_turn or s > rm.s_end:
            continue
        if s >= rm.s_start or np.linalg.norm(rm.m.start - np.asarray(p_xy)) <= max_dist:
            return rm.m.kind
        return "straight"
    return "straight"
