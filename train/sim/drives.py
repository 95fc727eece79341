"""One run along a route: speed profile, stops, lateral wander, frame times, noisy poses.

Everything is a function of the arc length s along the route's reference path: the speed
profile v(s) (1-3 m/s, slower in curves, occasional stops), the lateral offset l(s) (a per-run
bias plus slow wander, kept inside the road), and from them the true base pose at any time.
poses.txt gets the true trajectory plus localisation noise (slow drift + jitter) at its own
rate, not synchronised with the frames; images and truth use the true pose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .routes import RoutePath

DS = 0.05              # m, grid of the speed and offset profiles (the route path's own step)
A_ACCEL = 0.6          # m/s^2
A_DECEL = 0.9          # m/s^2
A_LAT = 0.55           # m/s^2 lateral acceleration allowed in curves
V_MIN = 0.15           # m/s floor of the moving profile (stops are dwell times)


@dataclass
class DrivePlan:
    name: str
    kind: str                      # "demo", "test" or "alt" (another demonstration route)
    route: RoutePath
    lighting: str
    seed: int
    frame_t: np.ndarray            # (F,) seconds
    frame_s: np.ndarray            # (F,) route arc length
    frame_xy: np.ndarray           # (F, 2) true base position
    frame_yaw: np.ndarray          # (F,) true heading
    pose_t: np.ndarray             # (P,)
    pose_xy: np.ndarray            # (P, 2) localisation output (noisy)
    pose_yaw: np.ndarray           # (P,)
    stops: list = field(default_factory=list)  # (s, seconds)

    def __len__(self):
        return len(self.frame_t)


def _smooth_noise(rng, s, wavelengths, amplitudes):
    out = np.zeros_like(s)
    for lam, amp in zip(wavelengths, amplitudes):
        out += amp * np.sin(2 * math.pi * s / lam + rng.uniform(0, 2 * math.pi))
    return out


def _moving_average(x, n):
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


def speed_profile(route: RoutePath, rng, stops_s=()):
    """v on the route's s grid: random cruise speed, curve limit, accel / decel limits."""
    s = route.s
    cruise = 2.3 + _smooth_noise(rng, s, rng.uniform([60, 25], [140, 50]), [0.55, 0.25])
    cruise = np.clip(cruise, 1.0, 3.0)
    curv = np.abs(np.gradient(route.heading, s))
    curv = _moving_average(curv, int(3.0 / DS))
    v = np.minimum(cruise, np.sqrt(A_LAT / np.maximum(curv, 1e-6)))
    v[s < route.s_begin] = 0.0
    v[s >= route.s_finish] = 0.0
    for st in stops_s:
        v[np.argmin(np.abs(s - st))] = 0.0
    i0 = int(np.searchsorted(s, route.s_begin))
    v[i0] = 0.0
    for i in range(1, len(v)):      # forward: acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * A_ACCEL * DS))
    for i in range(len(v) - 2, -1, -1):  # backward: braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * A_DECEL * DS))
    return v


def time_along(route: RoutePath, v, stops):
    """Monotone (t, s) samples of the run, dwell times inserted at stops."""
    s = route.s
    i0 = int(np.searchsorted(s, route.s_begin))
    i1 = int(np.searchsorted(s, route.s_finish))
    ss = s[i0:i1 + 1]
    vv = np.maximum(v[i0:i1 + 1], V_MIN)
    dt = DS / (0.5 * (vv[1:] + vv[:-1]))
    t = np.r_[0.0, np.cumsum(dt)]
    for st, dwell in sorted(stops, reverse=True):
        k = int(np.searchsorted(ss, st))
        t[k:] += dwell
        t = np.insert(t, k, t[k] - dwell)
        ss = np.insert(ss, k, ss[k])
    return t, ss


def lateral_offset(route: RoutePath, rng, amplitude: float, bias: float):
    """Per-run offset from the centre line (left positive), calmer in curves, inside the road."""
    s = route.s
    l = bias + _smooth_noise(rng, s, rng.uniform([30, 12, 6], [70, 25, 11]),
                             np.array([0.55, 0.3, 0.15]) * amplitude)
    curv = _moving_average(np.abs(np.gradient(route.heading, s)), int(4.0 / DS))
    calm = 1.0 / (1.0 + 8.0 * curv)     # hold the line in turns
    half = 0.5 * route.edge_width_at(s) - 1.0
    return _moving_average(np.clip(l * calm, -half, half), int(2.0 / DS))


def ou_noise(rng, n, dt, sigma, tau):
    """Ornstein-Uhlenbeck samples: slow, bounded drift like a localiser's."""
    a = math.exp(-dt / tau)
    b = sigma * math.sqrt(1 - a * a)
    x = np.empty(n)
    x[0] = rng.normal(0, sigma)
    w = rng.normal(0, 1, n)
    for i in range(1, n):
        x[i] = a * x[i - 1] + b * w[i]
    return x


def simulate_drive(route: RoutePath, rng, name: str, kind: str, lighting: str, seed: int,
                   frame_hz: float = 10.0, pose_hz: float = 20.0, max_stops: int = 2,
                   wander: float = 0.4) -> DrivePlan:
    # stops: at random places away from the start, the end and the turning arcs
    n_stops = int(rng.integers(0, max_stops + 1))
    stops = []
    for _ in range(n_stops):
        for _try in range(20):
            st = rng.uniform(route.s_begin + 15, route.s_finish - 15) if route.s_finish - route.s_begin > 40 else None
            if st is None:
                break
            if all(not (rm.s_start - 6 < st < rm.s_end + 6) for rm in route.maneuvers) and \
                    all(abs(st - o) > 20 for o, _ in stops):
                stops.append((float(st), float(rng.uniform(2.0, 5.0))))
                break
    v = speed_profile(route, rng, [st for st, _ in stops])
    t_run, s_run = time_along(route, v, stops)

    bias = rng.uniform(-0.35, 0.2)     # a slight keep-right habit, different every run
    off = lateral_offset(route, rng, wander, bias)
    s_grid = route.s
    ref, _, normal = route.at(s_grid)
    xy_grid = ref + off[:, None] * normal
    d = np.gradient(xy_grid, axis=0)
    yaw_grid = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))

    def pose_at(t):
        s = np.interp(t, t_run, s_run)
        x = np.interp(s, s_grid, xy_grid[:, 0])
        y = np.interp(s, s_grid, xy_grid[:, 1])
        return s, np.stack([x, y], axis=1), np.interp(s, s_grid, yaw_grid)

    duration = float(t_run[-1])
    n_frames = int(math.floor(duration * frame_hz))
    frame_t = 0.1 + np.arange(n_frames) / frame_hz + rng.uniform(-0.002, 0.002, n_frames)
    frame_t = frame_t[frame_t <= duration]
    frame_s, frame_xy, frame_yaw = pose_at(frame_t)

    # localisation: its own clock, starting before the first frame and ending after the last
    pose_t = 0.013 + np.arange(int(math.ceil((duration + 0.2) * pose_hz)) + 1) / pose_hz
    _, pose_true, yaw_true = pose_at(pose_t)
    dt = 1.0 / pose_hz
    n = len(pose_t)
    noise_xy = np.stack([ou_noise(rng, n, dt, 0.08, 4.0), ou_noise(rng, n, dt, 0.08, 4.0)], axis=1)
    noise_xy += rng.normal(0, 0.015, (n, 2))
    noise_yaw = ou_noise(rng, n, dt, math.radians(0.4), 3.0) + rng.normal(0, math.radians(0.15), n)
    return DrivePlan(name, kind, route, lighting, seed, frame_t, frame_s, frame_xy, frame_yaw,
                     pose_t, pose_true + noise_xy, yaw_true + noise_yaw, stops)
