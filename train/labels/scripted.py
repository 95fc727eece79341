"""Scripted drives for tests and benches: a route of straights and arcs, driven with the
imperfections that the labelling has to survive (lateral wander, slower turns, stops, uneven
pose rates, localisation jitter), with a truth of the same form as truth.jsonl.

This is not the synthetic campus (train/sim); it has no images worth looking at (blank frames)
and its truth covers the demonstrated action only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.camera import Camera, yaw_to_quat
from runtime.drivelog import Poses

CLASS_NAMES = ("straight", "left", "right")
DEFAULT_ROUTE = (("straight", 30.0), ("left", 8.0, 90.0), ("straight", 40.0), ("right", 10.0, 90.0),
                 ("straight", 25.0), ("right", 7.0, 90.0), ("straight", 35.0), ("left", 12.0, 60.0),
                 ("straight", 30.0))


def small_camera() -> Camera:
    return Camera(320, 160, [[170.0, 0, 160.0], [0, 170.0, 80.0], [0, 0, 1]],
                  translation=[0.3, 0.0, 1.2], rpy=[0.0, 0.12, 0.0])


@dataclass
class Route:
    """A dense centre line: positions (M, 2), heading (M,), class (M,), arc id (M,) (-1 off arcs)."""

    xy: np.ndarray
    heading: np.ndarray
    cls: np.ndarray
    arc: np.ndarray
    step: float

    @property
    def length(self) -> float:
        return (len(self.xy) - 1) * self.step

    def reversed(self) -> "Route":
        swap = np.array([0, 2, 1])
        return Route(self.xy[::-1].copy(), np.mod(self.heading[::-1] + 2 * np.pi, 2 * np.pi) - np.pi,
                     swap[self.cls[::-1]], self.arc[::-1].copy(), self.step)


def build_route(segments=DEFAULT_ROUTE, step=0.05, start=(0.0, 0.0), heading=0.0) -> Route:
    xy, hd, cls, arc = [np.array(start, dtype=float)], [heading], [0], [-1]
    pos, h, n_arc = np.array(start, dtype=float), heading, 0
    for seg in segments:
        kind = seg[0]
        if kind == "straight":
            n = int(round(seg[1] / step))
            for _ in range(n):
                pos = pos + step * np.array([np.cos(h), np.sin(h)])
                xy.append(pos), hd.append(h), cls.append(0), arc.append(-1)
        else:
            radius, angle = seg[1], np.radians(seg[2])
            sign = 1.0 if kind == "left" else -1.0
            n = int(round(radius * angle / step))
            for _ in range(n):
                h_mid = h + sign * step / radius / 2
                pos = pos + step * np.array([np.cos(h_mid), np.sin(h_mid)])
                h = h + sign * step / radius
                xy.append(pos), hd.append(h), cls.append(1 if kind == "left" else 2), arc.append(n_arc)
            n_arc += 1
    hd = np.mod(np.array(hd) + np.pi, 2 * np.pi) - np.pi
    return Route(np.array(xy), hd, np.array(cls), np.array(arc), step)


@dataclass
class ScriptedDrive:
    poses: Poses
    frame_times: np.ndarray
    true_s: np.ndarray  # (frames,) arc length along the route at each frame
    route: Route


def drive(route: Route, rng, s_from=0.0, s_to=None, speed=1.5, turn_speed=1.0, wander_m=0.25,
          stops=(), stop_s=3.0, pose_hz=10.0, uneven=0.5, jitter_m=0.02, jitter_yaw_deg=0.5,
          frame_hz=5.0, n_poses=None):
    """Drive the route from s_from to s_to metres. stops: arc lengths at which to stand still.

    n_poses: if given, the speed is scaled so the drive has about that many poses."""
    s_to = route.length if s_to is None else s_to
    i0, i1 = int(s_from / route.step), int(s_to / route.step)
    base_xy, base_h, cls = route.xy[i0:i1 + 1], route.heading[i0:i1 + 1], route.cls[i0:i1 + 1]
    s = np.arange(len(base_xy)) * route.step
    # lateral wander: two slow sinusoids with random phases, amplitude wander_m
    ph = rng.uniform(0, 2 * np.pi, 2)
    off = wander_m * 0.5 * (np.sin(2 * np.pi * s / 37.0 + ph[0]) + np.sin(2 * np.pi * s / 13.0 + ph[1]))
    normal = np.stack([-np.sin(base_h), np.cos(base_h)], axis=1)
    xy = base_xy + off[:, None] * normal
    v = np.where(cls == 0, speed, turn_speed)
    v = np.convolve(v, np.ones(41) / 41, mode="same")  # ease in and out of turns
    v[:20], v[-20:] = speed, speed
    if n_poses is not None:
        dur = np.sum(route.step / v) + stop_s * len(stops)
        v = v * dur / (n_poses / pose_hz)
    t_of_s = np.concatenate([[0.0], np.cumsum(route.step / v[1:])])
    for st in sorted(stops):  # standing still: time passes at a fixed s
        t_of_s[s > st - s_from] += stop_s
    # pose times: uneven intervals around 1/pose_hz
    n_est = int(t_of_s[-1] * pose_hz * 1.6) + 10
    dts = (1.0 / pose_hz) * rng.uniform(1 - uneven, 1 + uneven, n_est)
    times = np.concatenate([[0.0], np.cumsum(dts)])
    times = times[times <= t_of_s[-1]]
    # s(t), inverting t(s); during a stop t(s) jumps, so s stays put
    s_t = np.interp(times, t_of_s, s)
    px, py = np.interp(s_t, s, xy[:, 0]), np.interp(s_t, s, xy[:, 1])
    dxy = np.gradient(xy, axis=0)
    yaw_path = np.unwrap(np.arctan2(dxy[:, 1], dxy[:, 0]))
    yaw = np.interp(s_t, s, yaw_path)
    p = np.stack([px, py, np.zeros_like(px)], axis=1) + rng.normal(0, jitter_m, (len(times), 3)) * [1, 1, 0]
    yaw = yaw + rng.normal(0, np.radians(jitter_yaw_deg), len(times))
    t0 = 100.0
    poses = Poses(times + t0, p, yaw_to_quat(yaw))
    frame_times = np.arange(times[0], times[-1], 1.0 / frame_hz) + t0
    true_s = np.interp(frame_times - t0, times, s_t) + s_from
    return ScriptedDrive(poses, frame_times, true_s, route)


def truth_rows(sd: ScriptedDrive, camera: Camera, frame_paths, max_distance=15.0):
    """truth.jsonl rows for a scripted drive: the demonstrated action and its affordance entry,
    from the noise-free centre line (the same definitions as the drive-log spec)."""
    r = sd.route
    rows = []
    for f, s_f in enumerate(sd.true_s):
        i = min(int(round(s_f / r.step)), len(r.xy) - 1)
        base = np.array([*r.xy[i], 0.0])
        q = yaw_to_quat(r.heading[i])
        d = np.linalg.norm(r.xy[i:] - r.xy[i], axis=1)
        far = np.nonzero(d > max_distance)[0]
        stop = i + (int(far[0]) if len(far) else len(d))
        ahead = np.nonzero(r.cls[i:stop] != 0)[0]
        row = {"t": float(sd.frame_times[f]), "image": frame_paths[f], "action": None, "affordances": []}
        if len(ahead):
            k = i + int(ahead[0])
            arc = np.nonzero(r.arc == r.arc[k])[0]
            arc = arc[np.linalg.norm(r.xy[arc] - r.xy[i], axis=1) <= max_distance]
            pts = np.concatenate([r.xy[arc], np.zeros((len(arc), 1))], axis=1)
            uv, ok = camera.project_world(pts, base, q)
            name = CLASS_NAMES[int(r.cls[k])]
            row["action"] = name
            if ok.any():
                c = uv[ok].mean(axis=0)
                j = int(np.argmin(np.linalg.norm(uv[ok] - c, axis=1)))
                dist = 0.0 if r.cls[i] != 0 else float(np.linalg.norm(pts[ok][j] - base))
                row["affordances"].append({"direction": name, "visible": True, "u": float(c[0]), "v": float(c[1]),
                                           "distance_m": dist})
            else:
                row["affordances"].append({"direction": name, "visible": False})
        elif len(far):
            row["action"] = "straight"
            j = i + int(far[0])
            pt = np.array([*r.xy[j], 0.0])
            uv, ok = camera.project_world(pt[None], base, q)
            entry = {"direction": "straight", "visible": bool(ok[0])}
            if ok[0]:
                entry.update(u=float(uv[0, 0]), v=float(uv[0, 1]), distance_m=float(np.linalg.norm(pt - base)))
            row["affordances"].append(entry)
        rows.append(row)
    return rows


def write_scripted_drive(root, sd: ScriptedDrive, camera: Camera | None = None, truth=True, name=None):
    """Write a scripted drive as a drive log with blank PNG frames (and truth.jsonl)."""
    import cv2
    from pathlib import Path

    from runtime.drivelog import write_drive

    camera = camera or small_camera()
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    blank = np.full((camera.height, camera.width, 3), 90, np.uint8)
    blank[camera.height // 2:] = 60  # a ground and a sky, so overlays are readable
    ok, png = cv2.imencode(".png", blank)
    paths = [f"images/{i:06d}.png" for i in range(len(sd.frame_times))]
    data = png.tobytes()
    for rel in paths:
        (root / rel).write_bytes(data)
    rows = truth_rows(sd, camera, paths) if truth else None
    write_drive(root, camera, sd.poses, sd.frame_times, paths, truth=rows, meta={"name": name or root.name})
    return root


# --- generated regime sequences (for testing and benchmarking the HDP-HMM) ------------------
def regime_sequence(means, sd, T, rng, lo=50, hi=200):
    """A 1-D sequence of T samples from regimes with Gaussian emissions N(means[k], sd),
    random run lengths in [lo, hi), never the same regime twice in a row -> (y, z)."""
    z = []
    while len(z) < T:
        k = int(rng.integers(len(means)))
        if z and k == z[-1]:
            continue
        z += [k] * int(rng.integers(lo, hi))
    z = np.array(z[:T])
    return np.asarray(means)[z] + rng.normal(0, sd, T), z


def relabelled_agreement(inferred, truth, k):
    """Best one-to-one relabelling of inferred states (all permutations: k <= 6) -> fraction of
    frames equal to the truth."""
    import itertools

    labs = np.unique(inferred)
    n = max(len(labs), k)
    conf = np.zeros((n, n))
    for i, lab in enumerate(labs):
        conf[i, :k] = np.bincount(truth[inferred == lab], minlength=k)
    best = max(conf[np.arange(n), list(p)].sum() for p in itertools.permutations(range(n)))
    return best / len(truth)
