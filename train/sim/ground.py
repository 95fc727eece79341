"""The top-down ground raster of the world: lawn, pavements, driveways, lots, roads, kerbs.

Built once per world (seconds), at RES metres per pixel, as an albedo image (BGR float 0..1)
plus a mask of paved road (for wet sheen).  Each road piece gets its own surface and a seeded
tint, so the same kind of road looks a little different on every segment.  Row i, column j
of the raster is the world point (x0 + j * res, y0 + i * res).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .appearance import noise_field
from .shapes import ribbon, road_pieces
from .world import World, unit

RES = 0.1   # m per pixel

SURFACE_BASE = {  # BGR albedo 0..1
    "asphalt": (0.27, 0.27, 0.27),
    "worn_asphalt": (0.37, 0.38, 0.39),
    "concrete": (0.55, 0.57, 0.57),
    "paving": (0.36, 0.40, 0.52),
    "paving_grey": (0.47, 0.48, 0.48),
}


@dataclass
class GroundRaster:
    albedo: np.ndarray       # (H, W, 3) float32 BGR 0..1
    road: np.ndarray         # (H, W) float32 1 on road surface (wet sheen)
    x0: float
    y0: float
    res: float

    def px(self, pts):
        return (np.asarray(pts, dtype=float) - [self.x0, self.y0]) / self.res


def _hash2(i, j, salt):
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (salt * 83492791)
    return ((h % 10007) / 10007.0).astype(np.float32)


def _poly_px(ground, poly):
    return np.round(ground.px(poly) * 16).astype(np.int32)  # shift=4 sub-pixel


def _fill(mask, ground, poly, value=1):
    cv2.fillPoly(mask, [_poly_px(ground, poly)], value, lineType=cv2.LINE_8, shift=4)


def _region(ground, poly):
    """(row slice, column slice, mask of the polygon inside that window) or None."""
    p = ground.px(poly)
    jx0, iy0 = np.floor(p.min(axis=0)).astype(int) - 1
    jx1, iy1 = np.ceil(p.max(axis=0)).astype(int) + 2
    H, W = ground.road.shape
    jx0, iy0, jx1, iy1 = max(jx0, 0), max(iy0, 0), min(jx1, W), min(iy1, H)
    if jx1 <= jx0 or iy1 <= iy0:
        return None
    mask = np.zeros((iy1 - iy0, jx1 - jx0), np.uint8)
    local = np.round((p - [jx0, iy0]) * 16).astype(np.int32)
    cv2.fillPoly(mask, [local], 1, lineType=cv2.LINE_8, shift=4)
    sel = mask > 0
    if not sel.any():
        return None
    return slice(iy0, iy1), slice(jx0, jx1), sel


def _paint_surface(ground, fields, poly, surface, rng, axis=None):
    """Paint one paved polygon with a surface; axis = (origin, direction) aligns slabs/bricks."""
    reg = _region(ground, poly)
    if reg is None:
        return
    rs, cs, sel = reg
    iy0, jx0 = rs.start, cs.start
    iy1, jx1 = rs.stop, cs.stop
    fine, med, coarse = (f[iy0:iy1, jx0:jx1][sel] for f in fields)
    base_name = surface
    if surface == "paving" and rng.random() < 0.4:
        base_name = "paving_grey"
    base = np.array(SURFACE_BASE[base_name], np.float32) * rng.uniform(0.88, 1.12)
    base *= rng.uniform(0.96, 1.04, 3).astype(np.float32)  # a tint of its own
    shade = 1.0 + 0.04 * fine + 0.05 * med + 0.05 * coarse
    if axis is not None:
        ii, jj = np.nonzero(sel)
        wx = ground.x0 + (jj + jx0) * ground.res
        wy = ground.y0 + (ii + iy0) * ground.res
        o, d = axis
        along = (wx - o[0]) * d[0] + (wy - o[1]) * d[1]
        across = -(wx - o[0]) * d[1] + (wy - o[1]) * d[0]
        if surface == "concrete":
            slab = rng.uniform(3.5, 5.5)
            ia, ic = np.floor(along / slab).astype(np.int64), (across > 0).astype(np.int64)
            shade *= 0.93 + 0.14 * _hash2(ia, ic, 7)
            joint = (np.mod(along, slab) < 0.12) | (np.abs(across) < 0.06)
            shade = np.where(joint, shade * 0.7, shade)
        elif surface == "paving":
            bl, bw = 0.4, 0.2
            ia = np.floor(along / bl + 0.5 * (np.floor(across / bw) % 2)).astype(np.int64)
            ib = np.floor(across / bw).astype(np.int64)
            shade *= 0.9 + 0.2 * _hash2(ia, ib, 3)
        elif surface == "worn_asphalt":
            # wheel tracks polished lighter, the middle darker with oil
            tr = np.exp(-((np.abs(across) - 0.9) / 0.35) ** 2)
            shade *= 1.0 + 0.06 * tr - 0.05 * np.exp(-(across / 0.4) ** 2)
            shade *= 1.0 + 0.06 * med
    region = ground.albedo[iy0:iy1, jx0:jx1]
    region[sel] = np.clip(base[None, :] * shade[:, None], 0, 1)


def build_ground(world: World, res: float = RES) -> GroundRaster:
    rng = np.random.default_rng([world.seed, 2])
    x0, y0, x1, y1 = world.bounds
    H, W = int(math.ceil((y1 - y0) / res)), int(math.ceil((x1 - x0) / res))
    ground = GroundRaster(np.zeros((H, W, 3), np.float32), np.zeros((H, W), np.float32), x0, y0, res)
    fine = noise_field(rng, (H, W), 1.5)
    med = noise_field(rng, (H, W), 12.0, octaves=2)
    coarse = noise_field(rng, (H, W), 80.0, octaves=2)
    fields = (fine, med, coarse)
    g = world.graph

    # lawn: green with dry and muddy patches
    grass = np.array(world.style.get("grass", (60, 120, 95)), np.float32) / 255.0
    dry = np.array([0.33, 0.48, 0.52], np.float32)
    dryness = np.clip(0.5 + 0.6 * coarse + 0.3 * med, 0, 1)[..., None]
    ground.albedo[:] = (grass * (1 - dryness) + dry * dryness) * (1 + 0.15 * fine + 0.12 * med)[..., None]

    # pavements beside some roads (drawn first: roads cover them at junctions)
    pave = np.array(world.style.get("pavement", (150, 155, 160)), np.float32) / 255.0
    for e in g.edges:
        a, b = g.pos(e.a), g.pos(e.b)
        d = unit(b - a)
        nrm = np.array([-d[1], d[0]])
        for side in (-1.0, 1.0):
            if rng.random() < 0.45:
                pw = rng.uniform(1.4, 2.4)
                off = nrm * side * (e.width / 2 + pw / 2)
                reg = _region(ground, ribbon(np.array([a + off, b + off]), pw))
                if reg is None:
                    continue
                rs, cs, m = reg
                tone = pave * rng.uniform(0.85, 1.1)
                shade = 1 + 0.07 * fine[rs, cs][m] + 0.05 * med[rs, cs][m]
                ground.albedo[rs, cs][m] = tone * shade[:, None]

    # driveways and lots: paved, kerbed, not roads
    paved = np.zeros((H, W), np.uint8)
    for dw in world.driveways:
        if dw.lot is not None:
            _paint_surface(ground, fields, dw.lot, "asphalt" if rng.random() < 0.6 else "worn_asphalt", rng)
            _fill(paved, ground, dw.lot)
        c = dw.polygon.mean(axis=0)
        dvec = unit(dw.polygon[0] - dw.polygon[1])
        _paint_surface(ground, fields, dw.polygon, dw.surface, rng, axis=(c, dvec))
        _fill(paved, ground, dw.polygon)

    # roads: the union, with rounded kerb corners at the junctions, then each piece's surface
    road = np.zeros((H, W), np.uint8)
    pieces = road_pieces(g)
    for poly, e, _ in pieces:
        _fill(road, ground, poly)
    r_px = int(round(2.2 / res))
    road = cv2.morphologyEx(road, cv2.MORPH_CLOSE,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_px + 1, 2 * r_px + 1)))
    sel = road > 0
    junction_tone = np.array(SURFACE_BASE["asphalt"], np.float32) * rng.uniform(0.9, 1.15)
    ground.albedo[sel] = junction_tone * (1 + 0.08 * fine[sel] + 0.06 * med[sel])[:, None]
    for poly, e, kind in pieces:
        if kind == "edge":
            a, b = g.pos(e.a), g.pos(e.b)
            axis = (0.5 * (a + b), unit(b - a))
        else:
            axis = None
        sub = np.random.default_rng([world.seed, 3, e.id, 0 if kind == "edge" else 1])
        _paint_surface(ground, fields, poly, e.surface, sub, axis)
    # repairs and stains
    for poly, kind in world.patches:
        reg = _region(ground, poly)
        if reg is None:
            continue
        rs, cs, m = reg
        m = m & sel[rs, cs]
        ground.albedo[rs, cs][m] *= 0.75 if kind == "dark" else 1.2
    # cracks: thin dark random walks on the roads
    on_road = np.flatnonzero(sel)
    cracks = np.zeros((H, W), np.uint8)
    for _ in range(int(len(on_road) * res * res / 60)):
        i, j = divmod(int(on_road[int(rng.integers(len(on_road)))]), W)
        pts = [(j, i)]
        ang = rng.uniform(0, 2 * math.pi)
        for _k in range(int(rng.integers(4, 14))):
            ang += rng.normal(0, 0.6)
            pts.append((pts[-1][0] + 6 * math.cos(ang), pts[-1][1] + 6 * math.sin(ang)))
        cv2.polylines(cracks, [np.round(np.array(pts)).astype(np.int32)], False, 1, 1)
    ground.albedo[(cracks > 0) & sel] *= 0.6

    # kerbs around road, driveways and lots; a darker gutter just inside
    allpaved = ((road > 0) | (paved > 0)).astype(np.uint8)
    kerb_w = max(1, int(round(0.18 / res)))
    grown = cv2.dilate(allpaved, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * kerb_w + 1,) * 2))
    kerb = (grown > 0) & (allpaved == 0)
    kc = np.array(world.style.get("kerb", (175, 180, 180)), np.float32) / 255.0
    ground.albedo[kerb] = kc * (1 + 0.06 * fine[kerb])[:, None]
    inner = cv2.erode(allpaved, np.ones((3, 3), np.uint8))
    gutter = (allpaved > 0) & (inner == 0)
    ground.albedo[gutter] *= 0.8
    ground.road[:] = sel.astype(np.float32)
    np.clip(ground.albedo, 0, 1, out=ground.albedo)
    return ground
