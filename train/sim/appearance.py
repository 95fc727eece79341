"""Lighting and weather presets, and the seeded procedural textures they shade.

A preset fixes the sun (direction, colour, strength), the sky, the haze and the camera's
response (exposure, noise, white balance).  `lighting_for_drive` draws a drive's variant of a
preset, so five "day" drives are five slightly different days.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

# colours are BGR in 0..1; elevation / azimuth in degrees
PRESETS = {
    "day": dict(sun_elev=52, sun_color=(0.93, 0.98, 1.0), sun=0.75, ambient=(0.52, 0.5, 0.46),
                sky_top=(0.85, 0.55, 0.3), sky_horizon=(0.95, 0.85, 0.75), haze=(0.88, 0.85, 0.82),
                exposure=1.0, noise=2.0, wet=0.0, clouds=0.35, fog_m=260.0),
    "morning": dict(sun_elev=22, sun_color=(0.75, 0.9, 1.0), sun=0.7, ambient=(0.5, 0.46, 0.42),
                    sky_top=(0.8, 0.55, 0.35), sky_horizon=(0.85, 0.85, 0.9), haze=(0.85, 0.85, 0.9),
                    exposure=0.95, noise=2.5, wet=0.0, clouds=0.25, fog_m=200.0),
    "overcast": dict(sun_elev=45, sun_color=(1.0, 1.0, 1.0), sun=0.0, ambient=(0.88, 0.86, 0.84),
                     sky_top=(0.78, 0.76, 0.74), sky_horizon=(0.9, 0.89, 0.88), haze=(0.85, 0.85, 0.85),
                     exposure=0.92, noise=2.5, wet=0.0, clouds=0.6, fog_m=170.0),
    "wet": dict(sun_elev=40, sun_color=(1.0, 1.0, 1.0), sun=0.08, ambient=(0.8, 0.78, 0.76),
                sky_top=(0.72, 0.7, 0.68), sky_horizon=(0.86, 0.85, 0.84), haze=(0.8, 0.8, 0.8),
                exposure=0.9, noise=3.0, wet=1.0, clouds=0.7, fog_m=140.0),
    "evening": dict(sun_elev=12, sun_color=(0.55, 0.78, 1.0), sun=0.6, ambient=(0.42, 0.4, 0.42),
                    sky_top=(0.75, 0.5, 0.35), sky_horizon=(0.6, 0.75, 0.95), haze=(0.65, 0.72, 0.85),
                    exposure=0.85, noise=3.5, wet=0.0, clouds=0.3, fog_m=220.0),
    "dusk": dict(sun_elev=-3, sun_color=(0.5, 0.7, 1.0), sun=0.0, ambient=(0.42, 0.37, 0.36),
                 sky_top=(0.5, 0.3, 0.25), sky_horizon=(0.55, 0.6, 0.85), haze=(0.45, 0.45, 0.55),
                 exposure=0.75, noise=6.0, wet=0.0, clouds=0.3, fog_m=180.0),
}
# what --vary-lighting cycles the demonstration drives through (dusk stays unseen: the test)
DEMO_VARIED = ("day", "overcast", "morning", "wet", "evening")


def lighting_for_drive(name: str, rng) -> dict:
    p = dict(PRESETS[name])
    p["name"] = name
    p["sun_azim"] = float(rng.uniform(0, 360))
    p["sun_elev"] = float(p["sun_elev"] + rng.uniform(-5, 5))
    p["exposure"] = float(p["exposure"] * rng.uniform(0.93, 1.07))
    p["tint"] = tuple(float(x) for x in rng.uniform(0.96, 1.04, 3))
    return p


def sun_vector(light) -> np.ndarray:
    """Unit vector towards the sun (world frame, z up)."""
    el, az = math.radians(light["sun_elev"]), math.radians(light["sun_azim"])
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def noise_field(rng, shape, cell_px: float, octaves: int = 1) -> np.ndarray:
    """Zero-mean, unit-ish smooth noise of the given feature size (pixels), float32."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    c = cell_px
    for _ in range(octaves):
        gh, gw = max(2, int(h / c) + 2), max(2, int(w / c) + 2)
        g = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        c = max(c / 2, 1.0)
    return out / total


def detail_tile(rng, size=512) -> np.ndarray:
    """Fine grain (grit, pebbles) for the near field, 0..1 float32, tileable by wrap-around."""
    def wrap_blur(x, passes):
        for _ in range(passes):  # box blur with wrap-around, so the tile has no seams
            x = (x + np.roll(x, 1, 0) + np.roll(x, -1, 0) + np.roll(x, 1, 1) + np.roll(x, -1, 1)) / 5
        return x

    fine = wrap_blur(rng.standard_normal((size, size)), 1)
    coarse = wrap_blur(np.kron(rng.standard_normal((size // 8, size // 8)), np.ones((8, 8))), 6)
    t = fine / fine.std() * 0.6 + coarse / coarse.std() * 0.8
    t = (t - t.mean()) / (t.std() + 1e-6)
    return t.astype(np.float32)
