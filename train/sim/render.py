"""Render camera frames of the campus that obey the pinhole model of camera.yaml exactly.

Ground: every pixel's ray is intersected with the ground plane once per camera (the base frame
is planar, so a pixel always sees the same base-frame ground point); per frame those points are
moved by the vehicle pose and looked up in the shaded ground raster with cv2.remap, through a
mip pyramid chosen by each pixel's footprint (no shimmering far away), plus a fine grain tile
near the robot.  Above the horizon: a sky gradient with clouds fixed in world azimuth.
Vertical things (buildings with windows, parked cars, hedges, walls, posts, trees) are
projected with the same camera model and painted far to near (painter's algorithm), clipped
at a near plane.  Then the sensor: exposure, vignetting, blur, noise.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from runtime.camera import BODY_TO_OPTICAL
from .appearance import detail_tile, sun_vector
from .ground import GroundRaster
from .world import World

MIP_LEVELS = 6
DETAIL_RES = 0.015    # m per pixel of the near-field grain tile
DRAW_RANGE = 110.0    # m: objects farther than this are not drawn
NEAR = 0.15           # m: near clipping plane in front of the camera
SHIFT = 4             # sub-pixel bits for cv2 polygon drawing


def _clip_polygon(poly, planes):
    """Sutherland-Hodgman clip of a 3-D polygon (N, 3) against planes (a, d): a.x + d >= 0."""
    for a, d in planes:
        if len(poly) == 0:
            return poly
        dist = poly @ a + d
        out = []
        n = len(poly)
        for k in range(n):
            p, q = poly[k], poly[(k + 1) % n]
            dp, dq = dist[k], dist[(k + 1) % n]
            if dp >= 0:
                out.append(p)
            if (dp >= 0) != (dq >= 0):
                t = dp / (dp - dq)
                out.append(p + t * (q - p))
        poly = np.array(out) if out else np.zeros((0, 3))
    return poly


# optical frame planes: in front of the near plane, and a generous frustum so that projected
# coordinates stay small enough for cv2's fixed-point polygon fill
_PLANES = [(np.array([0, 0, 1.0]), -NEAR),
           (np.array([-1.0, 0, 2.5]), 0.5), (np.array([1.0, 0, 2.5]), 0.5),
           (np.array([0, -1.0, 2.5]), 0.5), (np.array([0, 1.0, 2.5]), 0.5)]


class Renderer:
    def __init__(self, world: World, ground: GroundRaster, camera, light: dict, seed: int):
        self.world, self.camera, self.light = world, camera, light
        self.rng_seed = seed
        rng = np.random.default_rng([seed, 11])
        W, H = camera.width, camera.height
        self.W, self.H = W, H
        self.sun = sun_vector(light)
        self._setup_rays()
        self._shade_ground(ground)
        self._setup_sky(rng)
        self._setup_objects(rng)
        self.detail = detail_tile(rng)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (W / 2)) ** 2
        self.vignette = (1.0 - 0.22 * r2).astype(np.float32)[..., None]
        self._setup_frame_constants()

    # --- geometry per pixel (fixed for the camera) --------------------------------------
    def _setup_rays(self):
        cam, W, H = self.camera, self.W, self.H
        vv, uu = np.mgrid[0:H, 0:W]
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
        rays = cam.pixel_rays_base(uv).reshape(H, W, 3)
        self.rays = rays
        dz = rays[..., 2]
        ground = dz < -1e-4
        s = np.where(ground, -cam.translation[2] / np.where(ground, dz, -1.0), np.inf)
        gx = cam.translation[0] + rays[..., 0] * s
        gy = cam.translation[1] + rays[..., 1] * s
        self.dist = np.sqrt(gx ** 2 + gy ** 2)
        self.ground_mask = ground & (self.dist < 2000)
        self.gx = np.where(self.ground_mask, gx, 0).astype(np.float32)
        self.gy = np.where(self.ground_mask, gy, 0).astype(np.float32)
        # footprint of a pixel on the ground -> mip level (fractional)
        g = np.stack([np.where(self.ground_mask, gx, 1e4), np.where(self.ground_mask, gy, 1e4)], -1)
        fu = np.linalg.norm(np.diff(g, axis=1, append=g[:, -1:] * 2 - g[:, -2:-1]), axis=-1)
        fv = np.linalg.norm(np.diff(g, axis=0, append=g[-1:] * 2 - g[-2:-1]), axis=-1)
        self.footprint = np.sqrt(np.clip(fu, 1e-4, 1e4) * np.clip(fv, 1e-4, 1e4))
        self.rows = np.nonzero(self.ground_mask.any(axis=1))[0]
        self.row0 = int(self.rows.min()) if len(self.rows) else H
        # sky: elevation and azimuth of each pixel's ray in the base frame
        self.elev = np.arcsin(np.clip(rays[..., 2], -1, 1)).astype(np.float32)
        self.azim = np.arctan2(rays[..., 1], rays[..., 0]).astype(np.float32)

    def _shade_ground(self, ground: GroundRaster):
        """The raster lit for this drive: ambient + sun, with shadows cast by boxes and trees."""
        L = self.light
        self.gr = ground
        amb = np.array(L["ambient"], np.float32)
        sun_c = np.array(L["sun_color"], np.float32) * L["sun"] * max(self.sun[2], 0.0) * 1.35
        H, W = ground.road.shape
        shadow = np.zeros((H, W), np.float32)
        if L["sun"] > 0 and self.sun[2] > 0.05:
            mask = np.zeros((H, W), np.uint8)
            off = -self.sun[:2] / max(self.sun[2], 0.15)    # ground shift per metre of height
            for b in self.world.boxes():
                fp = b.footprint()
                pts = np.concatenate([fp, fp + off * b.z1])
                hull = cv2.convexHull(np.round(ground.px(pts) * 16).astype(np.int32))
                cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
            for t in self.world.trees:
                c = np.array([t.x, t.y]) + off * (t.trunk_h + t.crown_r)
                cpx = ground.px(c)
                r = t.crown_r / ground.res
                axes = (int(r * 16), int(r * 16 / max(self.sun[2], 0.3) ** 0.5))
                ang = math.degrees(math.atan2(off[1], off[0]))
                cv2.ellipse(mask, (int(cpx[0] * 16), int(cpx[1] * 16)), axes, ang, 0, 360, 1, -1,
                            lineType=cv2.LINE_8, shift=4)
                tp = ground.px([[t.x, t.y], [t.x + off[0] * t.trunk_h, t.y + off[1] * t.trunk_h]])
                cv2.line(mask, tuple(int(v) for v in tp[0]), tuple(int(v) for v in tp[1]), 1,
                         max(1, int(2 * t.trunk_r / ground.res)))
            shadow = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.2)
        # contact darkening under cars, walls and buildings in any light
        contact = np.zeros((H, W), np.uint8)
        for b in self.world.boxes():
            cv2.fillConvexPoly(contact, np.round(ground.px(b.footprint()) * 16).astype(np.int32), 1,
                               lineType=cv2.LINE_8, shift=4)
        contact = cv2.GaussianBlur(contact.astype(np.float32), (0, 0), 4.0)
        light = amb[None, None, :] * (1 - 0.45 * contact[..., None]) + \
            sun_c[None, None, :] * (1 - shadow[..., None]) * (1 - contact[..., None])
        img = ground.albedo * light
        if L.get("wet", 0) > 0:  # wet roads: darker, glossy
            img *= (1 - 0.35 * ground.road[..., None])
        img *= np.array(L.get("tint", (1, 1, 1)), np.float32)
        self.far_color = img[::50, ::50].reshape(-1, 3).mean(axis=0)
        self.pyramid = [img.astype(np.float32)]
        for _ in range(MIP_LEVELS - 1):
            self.pyramid.append(cv2.pyrDown(self.pyramid[-1]))
        self.road_pyr = None
        if L.get("wet", 0) > 0:
            self.road_pyr = [ground.road]
            for _ in range(MIP_LEVELS - 1):
                self.road_pyr.append(cv2.pyrDown(self.road_pyr[-1]))
        # per-row mip weights (the footprint varies along a row much less than down the image)
        lvl = np.log2(np.maximum(self.footprint / ground.res, 1e-6)) + 0.3
        self.detail_w = np.clip(-lvl * 0.6, 0, 1).astype(np.float32)
        self.lvl = np.clip(lvl, 0, MIP_LEVELS - 1 - 1e-6).astype(np.float32)

    def _setup_sky(self, rng):
        L = self.light
        top, hor = np.array(L["sky_top"], np.float32), np.array(L["sky_horizon"], np.float32)
        e = np.clip(self.elev / 0.6, 0, 1)[..., None]
        self.sky = (hor * (1 - e) + top * e) * L["exposure"] ** 0.3
        # a panoramic cloud layer: azimuth x elevation
        cl = np.zeros((128, 1024), np.float32)
        for cell, amp in ((64, 1.0), (24, 0.5), (8, 0.25)):
            g = rng.standard_normal((128 // cell + 2, 1024 // cell + 2)).astype(np.float32)
            cl += amp * cv2.resize(g, (1024 + 2 * cell, 128 + 2 * cell), interpolation=cv2.INTER_CUBIC)[cell:-cell, cell:-cell]
        cl = np.clip((cl - 0.2) * 1.2, 0, 1) * L.get("clouds", 0.3)
        self.clouds = cl
        self.haze = np.array(L["haze"], np.float32)
        self.fog = (1 - np.exp(-self.dist / L["fog_m"])).astype(np.float32)
        self.fog[~self.ground_mask] = 1.0

    # --- objects ------------------------------------------------------------------------
    def _setup_objects(self, rng):
        """Flat arrays of every face (box walls and tops), window, tree trunk and crown blob,
        so that a frame transforms them all at once and only the drawing is a loop."""
        L = self.light
        amb = np.array(L["ambient"], np.float32)
        sun_c = np.array(L["sun_color"], np.float32) * L["sun"] * (1.0 if self.sun[2] > 0 else 0.0)

        def shade(color, normal):
            c = np.array(color, np.float32) / 255.0
            lam = max(float(np.dot(normal, self.sun)), 0.0)
            return c * (amb + sun_c * lam * 1.2)

        lit_prob = 0.35 if L["name"] in ("dusk", "evening") else 0.0
        quads, normals, cols, win_q, win_c, win_face = [], [], [], [], [], []
        obj_kind, obj_faces, rects = [], [], []
        for b in self.world.boxes():
            f0 = len(quads)
            for fp, z0, z1, color, kind in _box_parts(b):
                for k in range(4):
                    p, q = fp[k], fp[(k + 1) % 4]
                    edge = q - p
                    n = np.array([edge[1], -edge[0], 0.0])
                    n /= np.linalg.norm(n) + 1e-12
                    if b.kind == "building" and kind == "wall":
                        wins = _windows(b, p, q, rng, lit_prob)
                        if wins:
                            win_q.append(wins[0])
                            win_c.append(wins[1])
                            win_face += [len(quads)] * len(wins[0])
                    quads.append([[p[0], p[1], z0], [q[0], q[1], z0], [q[0], q[1], z1], [p[0], p[1], z1]])
                    normals.append(n)
                    cols.append(shade(color, n) * (0.92 + 0.08 * (k % 2)))
                quads.append(np.column_stack([fp, np.full(4, z1)]).tolist())
                normals.append(np.array([0, 0, 1.0]))
                cols.append(shade(color, np.array([0, 0, 1.0])) * 1.05)
            obj_kind.append(0)
            obj_faces.append(np.arange(f0, len(quads)))
            rects.append((b.cx, b.cy, math.cos(b.yaw), math.sin(b.yaw), b.length / 2, b.width / 2))
        self.face_q = np.array(quads, float).reshape(-1, 4, 3)
        self.face_n = np.array(normals, float).reshape(-1, 3)
        self.face_c = np.array(cols, np.float32).reshape(-1, 3)
        self.face_ctr = self.face_q.mean(axis=1)[:, :2] if len(quads) else np.zeros((0, 2))
        self.win_q = np.concatenate(win_q) if win_q else np.zeros((0, 4, 3))
        self.win_c = np.concatenate(win_c).astype(np.float32) if win_c else np.zeros((0, 3), np.float32)
        wf = np.array(win_face, int)
        self.win_of_face = {}
        for f in np.unique(wf):
            self.win_of_face[int(f)] = np.nonzero(wf == f)[0]
        # trees: trunks as camera-facing quads, crowns as shaded blobs
        blob_c, blob_r, blob_col, blob_tree = [], [], [], []
        trunk_col = shade((40, 60, 80), np.array([0, 0, 1.0])) * 0.8
        for ti, t in enumerate(self.world.trees):
            blobs = []
            for _ in range(int(rng.integers(5, 9))):
                off = rng.normal(0, 0.45, 3) * t.crown_r
                off[2] = abs(off[2]) * 0.6
                rad = t.crown_r * rng.uniform(0.45, 0.75)
                centre = np.array([t.x, t.y, t.trunk_h + t.crown_r * 0.8]) + off
                n = off / (np.linalg.norm(off) + 1e-6)
                blobs.append((centre, rad, shade(t.color, n) * rng.uniform(0.85, 1.1)))
            blobs.sort(key=lambda bl: -bl[0][2])   # lower blobs last: drawn over the top ones
            b0 = len(blob_c)
            for centre, rad, col in blobs:
                blob_c.append(centre)
                blob_r.append(rad)
                blob_col.append(col)
                blob_tree.append(ti)
            obj_kind.append(1)
            obj_faces.append(np.arange(b0, len(blob_c)))
            rects.append((t.x, t.y, 1.0, 0.0, t.crown_r * 0.7, t.crown_r * 0.7))
        self.trunk_col = trunk_col
        self.blob_c = np.array(blob_c, float).reshape(-1, 3)
        self.blob_r = np.array(blob_r, float)
        self.blob_col = np.array(blob_col, np.float32).reshape(-1, 3)
        self.trees = self.world.trees
        self.tree_xy = np.array([[t.x, t.y] for t in self.trees]).reshape(-1, 2)
        self.trunk_r = np.array([t.trunk_r for t in self.trees], float)
        self.trunk_top = np.array([t.trunk_h + t.crown_r for t in self.trees], float)
        # base frame -> optical frame in one matrix (p_opt = (p_base - t) @ _body_opt)
        self._body_opt = self.camera.base_R_body @ BODY_TO_OPTICAL.T
        self.obj_kind = np.array(obj_kind, int)
        self.obj_items = obj_faces
        self.obj_rect = np.array(rects, float).reshape(-1, 6)
        self.n_boxes = int(np.sum(self.obj_kind == 0))

    def _to_optical(self, pts_world, base_p, R):
        """World points (..., 3) to the optical frame for a base pose (position, rotation)."""
        return ((pts_world - base_p) @ R - self.camera.translation) @ self._body_opt

    def _project_opt(self, opt):
        cam = self.camera
        x, y = opt[..., 0] / opt[..., 2], opt[..., 1] / opt[..., 2]
        x, y = cam._distort(x, y)
        return np.stack([cam.K[0, 0] * x + cam.K[0, 1] * y + cam.K[0, 2], cam.K[1, 1] * y + cam.K[1, 2]], axis=-1)

    def _fog_factor(self, dist):
        return (1 - np.exp(-np.asarray(dist) / self.light["fog_m"])).astype(np.float32)

    def _polys(self, opt, ok_whole):
        """Pixel polygons (fixed point) of optical-frame polygons (N, K, 3): projected directly
        when wholly in front, else clipped; None where nothing is left."""
        SC = float(1 << SHIFT)
        out = [None] * len(opt)
        if ok_whole.any():
            uv = np.round(self._project_opt(opt[ok_whole]) * SC).astype(np.int32)
            for j, poly in zip(np.nonzero(ok_whole)[0], uv):
                out[j] = poly
        return out

    def _clip_project(self, poly_opt):
        poly = _clip_polygon(poly_opt, _PLANES)
        if len(poly) < 3:
            return None
        return np.round(self._project_opt(poly) * float(1 << SHIFT)).astype(np.int32)

    def _draw_objects(self, img, xy, yaw):
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        base_p = np.array([xy[0], xy[1], 0.0])
        cam_w = base_p + R @ self.camera.translation
        rc = self.obj_rect
        if not len(rc):
            return
        rel = rc[:, :2] - xy
        lx = np.abs(rel[:, 0] * rc[:, 2] + rel[:, 1] * rc[:, 3]) - rc[:, 4]
        ly = np.abs(-rel[:, 0] * rc[:, 3] + rel[:, 1] * rc[:, 2]) - rc[:, 5]
        near_d = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
        reach = np.hypot(rc[:, 4], rc[:, 5])
        ahead = rel @ np.array([c, s]) > -reach - 2.0
        idx = np.nonzero((near_d < DRAW_RANGE) & ahead)[0]
        order = idx[np.lexsort((-np.linalg.norm(rel[idx], axis=1), -near_d[idx]))]  # far to near
        kinds = self.obj_kind[order]
        boxes, trees = order[kinds == 0], order[kinds == 1]
        face_poly, face_col, win_polys = {}, {}, {}
        if len(boxes):
            fi = np.concatenate([self.obj_items[k] for k in boxes])
            q = self.face_q[fi]
            front = np.einsum("ij,ij->i", self.face_n[fi], cam_w - q[:, 0]) > 0
            fi, q = fi[front], q[front]
            opt = self._to_optical(q, base_p, R)
            z = opt[..., 2]
            zmin, zmax = z.min(axis=1), z.max(axis=1)
            keep = zmax > NEAR
            fi, opt, zmin = fi[keep], opt[keep], zmin[keep]
            f = self._fog_factor(np.linalg.norm(self.face_ctr[fi] - xy, axis=1))[:, None]
            cols = (self.face_c[fi] * (1 - f) + self.haze * f).tolist()
            whole = zmin > NEAR
            if whole.any():
                uvw = self._project_opt(opt[whole])
                whole[np.nonzero(whole)[0][np.abs(uvw).max(axis=(1, 2)) > 20000]] = False
            polys = self._polys(opt, whole)
            for j, fidx in enumerate(fi.tolist()):
                poly = polys[j] if whole[j] else self._clip_project(opt[j])
                if poly is not None:
                    face_poly[fidx] = poly
                    face_col[fidx] = cols[j]
            # windows of the faces seen whole and close enough for windows to show
            wfaces = [(fidx, j) for j, fidx in enumerate(fi.tolist())
                      if fidx in face_poly and whole[j] and zmin[j] > 1.0 and fidx in self.win_of_face]
            if wfaces:
                wi = np.concatenate([self.win_of_face[fx] for fx, _ in wfaces])
                wopt = self._to_optical(self.win_q[wi], base_p, R)
                ok = np.all(wopt[..., 2] > NEAR, axis=1)
                wuv = self._project_opt(np.where(ok[:, None, None], wopt, 1.0))
                ok &= np.abs(wuv).max(axis=(1, 2)) < 20000
                ok &= (wuv[:, :, 1].max(axis=1) - wuv[:, :, 1].min(axis=1)) > 1.5   # not sub-pixel
                wpix = np.round(wuv * float(1 << SHIFT)).astype(np.int32)
                k0 = 0
                for fx, j in wfaces:
                    n = len(self.win_of_face[fx])
                    sel = np.nonzero(ok[k0:k0 + n])[0] + k0
                    if len(sel):
                        fw = float(f[j, 0])
                        col = (self.win_c[wi[sel[0]]] * (1 - fw) + self.haze * fw).tolist()
                        win_polys[fx] = (list(wpix[sel]), col)
                    k0 += n
        if len(trees):
            bi = np.concatenate([self.obj_items[k] for k in trees])
            bopt = self._to_optical(self.blob_c[bi], base_p, R)
            blob_at = {int(b): j for j, b in enumerate(bi)}
            bf = self._fog_factor(np.linalg.norm(self.blob_c[bi][:, :2] - xy, axis=1))[:, None]
            bcol = (self.blob_col[bi] * (1 - bf) + self.haze * bf).tolist()
            buv = self._project_opt(np.where(bopt[:, 2:3] > 1e-3, bopt, 1.0))
            brad = self.camera.K[0, 0] * self.blob_r[bi] / np.maximum(bopt[:, 2], 1e-3)
            bshow = (bopt[:, 2] > NEAR + 0.5 * self.blob_r[bi]) & (brad < 3000) & (brad > 0.4) & \
                (buv[:, 0] > -brad) & (buv[:, 0] < self.W + brad) & (buv[:, 1] > -brad) & (buv[:, 1] < self.H + brad)
            bc16 = np.round(buv * 16).astype(np.int64).tolist()
            br16 = np.round(brad * 16).astype(np.int64).tolist()
            # trunks: camera-facing quads, all at once
            ti = trees - self.n_boxes
            t_xy = self.tree_xy[ti]
            side = np.column_stack([-(t_xy[:, 1] - xy[1]), t_xy[:, 0] - xy[0]])
            side = side / (np.linalg.norm(side, axis=1, keepdims=True) + 1e-9) * self.trunk_r[ti][:, None]
            p0 = np.column_stack([t_xy, np.zeros(len(ti))])
            s3 = np.column_stack([side, np.zeros(len(ti))])
            top = np.column_stack([np.zeros((len(ti), 2)), self.trunk_top[ti]])
            tq = np.stack([p0 - s3, p0 + s3, p0 + s3 + top, p0 - s3 + top], axis=1)
            topt = self._to_optical(tq, base_p, R)
            tz = topt[..., 2]
            twhole = tz.min(axis=1) > NEAR
            tpolys = self._polys(topt, twhole)
            tf = self._fog_factor(np.linalg.norm(t_xy - xy, axis=1))[:, None]
            tcol = (self.trunk_col * (1 - tf) + self.haze * tf).tolist()
            tree_pos = {int(k): j for j, k in enumerate(trees)}
        for k in order.tolist():
            if self.obj_kind[k] == 0:
                for fidx in self.obj_items[k].tolist():
                    poly = face_poly.get(fidx)
                    if poly is None:
                        continue
                    cv2.fillPoly(img, [poly], face_col[fidx], lineType=cv2.LINE_AA, shift=SHIFT)
                    wp = win_polys.get(fidx)
                    if wp is not None:
                        cv2.fillPoly(img, wp[0], wp[1], lineType=cv2.LINE_AA, shift=SHIFT)
            else:
                j = tree_pos[k]
                poly = tpolys[j] if twhole[j] else (self._clip_project(topt[j]) if tz[j].max() > NEAR else None)
                if poly is not None:
                    cv2.fillPoly(img, [poly], tcol[j], lineType=cv2.LINE_AA, shift=SHIFT)
                for b in self.obj_items[k].tolist():
                    m = blob_at[b]
                    if bshow[m]:
                        cv2.circle(img, bc16[m], br16[m], bcol[m], -1, lineType=cv2.LINE_AA, shift=4)

    # --- one frame ----------------------------------------------------------------------
    def _setup_frame_constants(self):
        """Everything per pixel that does not change from frame to frame."""
        H, W = self.H, self.W
        r0 = self.row0
        self.bands = []            # (level, first row, last row + 1, weights) relative to row0
        if r0 < H:
            lv = self.lvl[r0:]
            lo = np.floor(lv).astype(np.int32)
            frac = lv - lo
            for level in range(MIP_LEVELS):
                w = (np.where(lo == level, 1 - frac, 0) + np.where(lo == level - 1, frac, 0)).astype(np.float32)
                band = np.nonzero(w.max(axis=1) > 0)[0]
                if len(band):
                    b0, b1 = int(band.min()), int(band.max()) + 1
                    self.bands.append((level, b0, b1, np.ascontiguousarray(w[b0:b1, :, None])))
            dw = self.detail_w[r0:]
            near = np.nonzero(dw.max(axis=1) > 0)[0]
            self.detail_row = int(near.min()) if len(near) else None
            if self.detail_row is not None:
                self.detail_gain2 = np.ascontiguousarray(0.16 * dw[self.detail_row:], np.float32)
            g = self.ground_mask[r0:][..., None].astype(np.float32)
            f = self.fog[r0:][..., None]
            self.ground_alpha2 = np.ascontiguousarray((g * (1 - f))[..., 0], np.float32)
            self.ground_haze = (g * f * self.haze).astype(np.float32)
            self.keep_sky = (1 - g).astype(np.float32)
            self.gx_r, self.gy_r = self.gx[r0:], self.gy[r0:]
            if self.road_pyr is not None:
                self.wet_gain = (0.5 * (0.15 + 0.45 * self.fog[r0:] ** 0.3)).astype(np.float32)
        self.sky_rows = int(np.nonzero((~self.ground_mask).any(axis=1))[0].max()) + 1 \
            if (~self.ground_mask).any() else 0
        self.el_map = (np.clip(self.elev[:self.sky_rows] / 0.7, 0, 1) * 127).astype(np.float32)
        self.az_base = (np.mod(self.azim[:self.sky_rows], 2 * math.pi) / (2 * math.pi) * 1024).astype(np.float32)
        self.cloud_col = np.array(self.light["sky_horizon"], np.float32) * 1.05
        self.post_gain3 = np.ascontiguousarray(np.repeat(self.vignette * self.light["exposure"] * 255.0, 3, axis=2),
                                               np.float32)
        # the sky panorama: azimuth (1024 columns = 360 deg) x elevation (128 rows = 0..40 deg)
        el = (np.arange(128, dtype=np.float32) / 127 * 0.7)[:, None, None]
        top = np.array(self.light["sky_top"], np.float32)
        hor = np.array(self.light["sky_horizon"], np.float32)
        e = np.clip(el / 0.6, 0, 1)
        grad = (hor * (1 - e) + top * e) * self.light["exposure"] ** 0.3
        cl = self.clouds[..., None]
        self.sky_pan = np.ascontiguousarray(grad * (1 - cl) + self.cloud_col * cl, np.float32)
        rng = np.random.default_rng([self.rng_seed, 13])
        self.noise_tall = rng.standard_normal((H + 64, W, 3)).astype(np.float32)

    def render(self, xy, yaw, frame_index: int) -> np.ndarray:
        """The BGR uint8 frame seen from base pose (x, y, yaw)."""
        H, W, r0 = self.H, self.W, self.row0
        rng = np.random.default_rng([self.rng_seed, 12, frame_index])
        img = np.zeros((H, W, 3), np.float32)   # zeros, not empty: sky weights of 0 meet it
        # sky: the panorama (gradient + clouds, fixed in world azimuth) turned by the yaw
        if self.sky_rows:
            az = self.az_base + np.float32(yaw * 1024 / (2 * math.pi))
            img[:self.sky_rows] = cv2.remap(self.sky_pan, az, self.el_map, cv2.INTER_LINEAR,
                                            borderMode=cv2.BORDER_WRAP)
        if r0 < H:
            c, s = math.cos(yaw), math.sin(yaw)
            gr = self.gr
            k = 1.0 / gr.res
            # raster coordinates of every ground pixel: one fused multiply-add each
            mx = cv2.addWeighted(self.gx_r, c * k, self.gy_r, -s * k, (xy[0] - gr.x0) * k)
            my = cv2.addWeighted(self.gx_r, s * k, self.gy_r, c * k, (xy[1] - gr.y0) * k)
            acc = np.zeros((H - r0, W, 3), np.float32)
            wet = np.zeros((H - r0, W), np.float32) if self.road_pyr is not None else None
            for level, b0, b1, w in self.bands:
                sc = 1.0 / (1 << level)   # pyrDown's pixel j is centred on pixel 2j below
                lx, ly = mx[b0:b1] * sc, my[b0:b1] * sc
                tex = cv2.remap(self.pyramid[level], lx, ly, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=self.far_color.tolist())
                acc[b0:b1] += tex * w
                if wet is not None:
                    rr = cv2.remap(self.road_pyr[level], lx, ly, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                    wet[b0:b1] += rr * w[..., 0]
            alpha = self.ground_alpha2
            if self.detail_row is not None:  # fine grain close to the robot (a wrapped tile)
                n0 = self.detail_row
                kd = 1.0 / DETAIL_RES
                dx = cv2.addWeighted(self.gx_r[n0:], c * kd, self.gy_r[n0:], -s * kd, xy[0] * kd)
                dy = cv2.addWeighted(self.gx_r[n0:], s * kd, self.gy_r[n0:], c * kd, xy[1] * kd)
                det = cv2.remap(self.detail, dx, dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                alpha = alpha.copy()
                alpha[n0:] *= 1 + det * self.detail_gain2
            if wet is not None:  # glossy: the sky mirrored, stronger at grazing angles
                refl = (wet * self.wet_gain)[..., None]
                acc = acc * (1 - refl) + self.cloud_col * refl
            ground = acc * alpha[..., None] + self.ground_haze
            if r0 < self.sky_rows:   # the horizon rows hold both sky and ground
                n = self.sky_rows - r0
                img[r0:self.sky_rows] = ground[:n] + img[r0:self.sky_rows] * self.keep_sky[:n]
                img[self.sky_rows:] = ground[n:]
            else:
                img[r0:] = ground
        self._draw_objects(img, xy, yaw)
        # sensor: exposure and vignetting, lens blur, a rare jolt, noise
        img = cv2.GaussianBlur(img, (0, 0), 0.55 + 0.3 * rng.random())
        if rng.random() < 0.06:
            k = int(rng.integers(3, 8))
            ker = np.zeros((k, k), np.float32)
            ang = rng.uniform(0, math.pi)
            cx = (k - 1) / 2
            cv2.line(ker, (int(round(cx - cx * math.cos(ang))), int(round(cx - cx * math.sin(ang)))),
                     (int(round(cx + cx * math.cos(ang))), int(round(cx + cx * math.sin(ang)))), 1.0, 1)
            img = cv2.filter2D(img, -1, ker / max(ker.sum(), 1e-6))
        img = cv2.multiply(img, self.post_gain3, scale=float(rng.uniform(0.97, 1.03)))
        o = int(rng.integers(0, 64))
        img = cv2.scaleAdd(self.noise_tall[o:o + H], self.light["noise"] * float(rng.uniform(0.8, 1.2)), img)
        return np.clip(img, 0, 255).astype(np.uint8)


def _box_parts(b):
    """A box as (footprint, z0, z1, colour, kind) parts; cars get a body, cabin and wheels."""
    fp = b.footprint()
    if b.kind == "building":   # a darker plinth, the walls, a parapet round the roof
        c = np.array(b.color, float)
        centre = fp.mean(axis=0)
        return [(centre + (fp - centre) * 1.01, 0.0, 0.5, tuple(c * 0.6), "plinth"),
                (fp, 0.5, b.z1, b.color, "wall"),
                (centre + (fp - centre) * 1.008, b.z1, b.z1 + 0.35, tuple(np.minimum(c * 1.15, 255)), "parapet")]
    if b.kind != "car":
        return [(fp, b.z0, b.z1, b.color, "wall")]
    c, s = math.cos(b.yaw), math.sin(b.yaw)

    def rect(dl, dw, l, w):
        local = np.array([[l / 2, w / 2], [-l / 2, w / 2], [-l / 2, -w / 2], [l / 2, -w / 2]]) + [dl, dw]
        return local @ np.array([[c, s], [-s, c]]) + [b.cx, b.cy]

    h = b.z1
    glass = (60, 50, 45)
    cabin_shift = 0.25 if b.style == 0 else -0.1
    parts = [
        (rect(0, 0, b.length - 0.1, b.width - 0.1), 0.12, 0.32, (30, 30, 30), "sill"),
        (rect(0, 0, b.length, b.width), 0.32, 0.6 * h + 0.05, b.color, "body"),
        (rect(-cabin_shift, 0, b.length * 0.5, b.width * 0.86), 0.6 * h + 0.05, h, glass, "cabin"),
    ]
    for dl in (-b.length * 0.32, b.length * 0.32):
        for dw in (-b.width / 2 + 0.12, b.width / 2 - 0.12):   # flush with the body's sides
            parts.append((rect(dl, dw, 0.6, 0.23), 0.0, 0.5, (25, 25, 25), "wheel"))
    return parts


def _windows(b, p, q, rng, lit_prob):
    """Window quads (K, 4, 3) and colours (K, 3) on the building wall from p to q."""
    length = float(np.linalg.norm(q - p))
    if length < 3:
        return []
    d = (q - p) / length
    n = np.array([d[1], -d[0]])
    floors = max(1, int((b.z1 - 0.5) / 3.3))
    style = b.style
    ww = [1.2, 1.8, 0.9, 2.6][style]
    wh = [1.4, 1.6, 1.8, 1.2][style]
    pitch = [3.0, 3.4, 2.2, 3.2][style]
    count = int((length - 1.5) / pitch)
    if count < 1:
        return []
    start = (length - (count - 1) * pitch) / 2
    quads, cols = [], []
    glass = np.array([0.33, 0.28, 0.22], np.float32) * rng.uniform(0.7, 1.2)
    for f in range(floors):
        z0 = 0.9 + f * 3.3
        if z0 + wh > b.z1 - 0.3:
            break
        for k in range(count):
            t = start + k * pitch
            a0 = p + d * (t - ww / 2) + n * 0.03
            a1 = p + d * (t + ww / 2) + n * 0.03
            quads.append([[a0[0], a0[1], z0], [a1[0], a1[1], z0], [a1[0], a1[1], z0 + wh], [a0[0], a0[1], z0 + wh]])
            lit = rng.random() < lit_prob
            col = np.array([0.45, 0.75, 0.95], np.float32) if lit else glass * rng.uniform(0.8, 1.25)
            cols.append(col)
    if not quads:
        return []
    return np.array(quads), np.array(cols)
