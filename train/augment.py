"""Appearance augmentation matched to what a campus robot meets, and a per-frame normalisation.

Images are uint8 HxWx3 BGR (OpenCV order), frames or views. Every random choice comes from an
``np.random.Generator``: ``Augmenter.sample`` draws one ``AugmentParams`` (plain numbers, printable,
reproducible) and ``Augmenter.apply`` renders it, so ``aug(img, rng)`` is deterministic per seed.

Order, roughly a camera pipeline: geometry (the camera's pose: scale, shift, roll; the label
points move with it) -> cast shadows (scene) -> light colour and exposure (white balance /
colour temperature, brightness) -> tone (contrast, gamma, saturation) -> optics and motion
(Gaussian / motion blur) -> sensor noise (shot + read, amplified when the frame is dark, as auto
gain does at dusk) -> JPEG artefacts. The mirror (left/right swap) is train/views.py's job.

Presets: "none" (identity), "light", "strong". "strong" contains the dusk drives the issue
measured (0.35-0.45x as bright with a warm cast): a quarter of its draws are dusk-like on purpose.

The per-frame photometric normalisation that undoes what this module does lives in the model's
preprocessing: train/model/photometric.py.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields, replace

import cv2
import numpy as np

# Rec.601 luma weights in BGR order
LUMA_BGR = np.array([0.114, 0.587, 0.299], np.float32)


# ------------------------------------------------------------------------------ single operations
# Each takes an image (uint8, or float32 in 0..1) and returns the same dtype and shape.

def _f32(img):
    return img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32, copy=False)


def _like(out, ref):
    out = np.clip(out, 0.0, 1.0)
    return (out * 255.0 + 0.5).astype(np.uint8) if ref.dtype == np.uint8 else out.astype(np.float32)


def brightness(img, gain: float):
    """Exposure: pixel values times ``gain`` (0.4 = a frame 0.4x as bright)."""
    return _like(_f32(img) * gain, img)


def _luma(x):
    """HxW luma of a float32 BGR image (cv2 uses the same Rec.601 weights as LUMA_BGR)."""
    return cv2.cvtColor(x, cv2.COLOR_BGR2GRAY)


def contrast(img, factor: float):
    """Stretch about the image's mean luma (factor < 1: flatter, as in haze or overcast)."""
    x = _f32(img)
    mean = float(np.dot(cv2.mean(x)[:3], LUMA_BGR))
    return _like(x * factor + mean * (1.0 - factor), img)


def gamma(img, g: float):
    """Tone curve x ** g (g > 1 darkens the mid-tones, g < 1 lifts them)."""
    return _like(np.power(_f32(img), g), img)


def white_balance_gains(temperature: float, tint: float = 0.0) -> np.ndarray:
    """BGR gains for a colour cast: temperature +1 warm (orange, low sun / sodium light), -1 cool
    (blue shade); tint + green, - magenta. Normalised so a grey keeps its luma (brightness is separate)."""
    log_g = np.array([-0.45 * temperature, 0.25 * tint, 0.45 * temperature], np.float32)
    gains = np.exp(log_g)
    return gains / float(gains @ LUMA_BGR)


def white_balance(img, temperature: float, tint: float = 0.0):
    return _like(_f32(img) * white_balance_gains(temperature, tint), img)


def saturation(img, factor: float):
    """Blend with the luma grey (0: grey, 1: unchanged, > 1: more colourful)."""
    x = _f32(img)
    grey = cv2.cvtColor(_luma(x), cv2.COLOR_GRAY2BGR)
    return _like(x * factor + grey * (1.0 - factor), img)


def sensor_noise(img, rng, shot: float, read: float):
    """Shot noise (variance ``shot * x``, Poisson-like) plus read noise (std ``read``), per pixel and channel."""
    x = _f32(img)
    std = np.sqrt(shot * x + read * read)
    return _like(x + std * rng.standard_normal(x.shape, dtype=np.float32), img)


def gaussian_blur(img, sigma: float):
    return img.copy() if sigma <= 0 else cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT_101)


def motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    """A normalised line kernel ``length`` pixels long at ``angle_deg`` (0 = horizontal)."""
    n = max(1, int(math.ceil(length)) | 1)
    k = np.zeros((n, n), np.float32)
    c = (n - 1) / 2
    dx, dy = math.cos(math.radians(angle_deg)), -math.sin(math.radians(angle_deg))
    half = (length - 1) / 2
    cv2.line(k, (round((c - half * dx) * 16), round((c - half * dy) * 16)),
             (round((c + half * dx) * 16), round((c + half * dy) * 16)), 1.0, 1, cv2.LINE_AA, shift=4)
    return k / k.sum()


def motion_blur(img, length: float, angle_deg: float):
    if length <= 1:
        return img.copy()
    return cv2.filter2D(img, -1, motion_kernel(length, angle_deg), borderType=cv2.BORDER_REFLECT_101)


def jpeg(img, quality: int):
    """Round trip through OpenCV's JPEG encoder at ``quality`` (1..100): blocks and ringing."""
    u8 = img if img.dtype == np.uint8 else _like(img, np.zeros(1, np.uint8))
    ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed on a JPEG round trip")
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out if img.dtype == np.uint8 else _f32(out)


def shadow_mask(shape, polygons, softness: float) -> np.ndarray:
    """float32 HxW in 0..1: 1 inside the polygons (pixel coordinates), edges blurred by ``softness`` px."""
    h, w = shape[:2]
    mask = np.zeros((h, w), np.float32)
    for poly in polygons:
        cv2.fillPoly(mask, [np.round(np.asarray(poly) * 16).astype(np.int32)], 1.0, cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), softness) if softness > 0 else mask


def cast_shadow(img, polygons, darkness: float, softness: float = 3.0):
    """Darken the polygons to ``darkness`` x the light; shade is lit by the blue sky, so it turns cooler."""
    x = _f32(img)
    m = shadow_mask(x.shape, polygons, softness)[..., None]
    shade = darkness * np.array([1.12, 1.0, 0.9], np.float32)  # BGR: less red, more blue in the shade
    return _like(x * (1.0 - m + m * shade), img)


def jitter_matrix(shape, scale: float, shift_xy, roll_deg: float) -> np.ndarray:
    """2x3 affine: scale and roll (positive = counter-clockwise on screen) about the image centre, then shift.

    Pixel coordinates as everywhere in the project and in OpenCV: x right, y down, (0, 0) is the
    centre of the top-left pixel."""
    h, w = shape[:2]
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    m = cv2.getRotationMatrix2D(centre, roll_deg, scale)
    m[:, 2] += np.asarray(shift_xy, np.float64)
    return m


def transform_points(m: np.ndarray, points) -> np.ndarray:
    """(N, 2) pixel points through a 2x3 affine."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    return p @ m[:, :2].T + m[:, 2]


def geometric_jitter(img, scale: float = 1.0, shift_xy=(0.0, 0.0), roll_deg: float = 0.0, points=None):
    """Warp ``img`` (same size out, borders reflected) and return (image, points moved with it, M)."""
    m = jitter_matrix(img.shape, scale, shift_xy, roll_deg)
    h, w = img.shape[:2]
    out = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return out, (None if points is None else transform_points(m, points)), m


# ------------------------------------------------------------------------------ configuration
@dataclass(frozen=True)
class AugmentConfig:
    """Ranges and probabilities. (lo, hi) ranges are drawn uniformly, those marked log-uniform in log space."""

    name: str = "light"
    brightness: tuple = (0.75, 1.3)        # exposure gain, log-uniform
    dusk_prob: float = 0.0                 # chance of a dusk draw instead: gain and warmth below
    dusk_brightness: tuple = (0.33, 0.5)
    dusk_temperature: tuple = (-0.1, 0.85)  # the issue saw warm dusk; the campus sim renders it neutral
    dusk_gamma: tuple = (0.9, 1.12)        # milder tone curve: the dusk look is exposure + colour
    temperature: tuple = (-0.25, 0.25)     # colour temperature (white balance), warm > 0
    tint: tuple = (-0.05, 0.05)
    contrast: tuple = (0.85, 1.15)
    gamma: tuple = (0.85, 1.18)            # log-uniform
    saturation: tuple = (0.8, 1.2)
    noise_prob: float = 0.3
    shot: tuple = (0.0, 0.002)             # shot-noise variance per unit signal at gain 1
    read: tuple = (0.0, 0.01)              # read-noise std at gain 1; both grow with 1 / brightness
    blur_prob: float = 0.2
    blur_sigma: tuple = (0.4, 1.0)         # Gaussian (defocus)
    motion_prob: float = 0.1
    motion_length: tuple = (3.0, 7.0)      # pixels
    jpeg_prob: float = 0.3
    jpeg_quality: tuple = (50, 90)
    shadow_prob: float = 0.2
    shadow_count: tuple = (1, 2)
    shadow_darkness: tuple = (0.55, 0.8)   # light left in the shade
    geometric_prob: float = 0.5
    scale: tuple = (0.95, 1.05)            # log-uniform
    shift: float = 0.03                    # fraction of width / height, each way
    roll_deg: float = 2.0                  # each way

    @classmethod
    def preset(cls, name: str) -> "AugmentConfig":
        try:
            return PRESETS[name]
        except KeyError:
            raise ValueError(f"unknown augmentation preset {name!r}; choose one of {', '.join(PRESETS)}") from None

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "AugmentConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"augmentation config has unknown field(s) {', '.join(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


_OFF = dict(brightness=(1.0, 1.0), temperature=(0.0, 0.0), tint=(0.0, 0.0), contrast=(1.0, 1.0),
            gamma=(1.0, 1.0), saturation=(1.0, 1.0), noise_prob=0.0, blur_prob=0.0, motion_prob=0.0,
            jpeg_prob=0.0, shadow_prob=0.0, geometric_prob=0.0)
PRESETS = {
    "none": AugmentConfig(name="none", **_OFF),
    "light": AugmentConfig(),
    "strong": AugmentConfig(
        name="strong", brightness=(0.5, 1.7), dusk_prob=0.3, temperature=(-0.45, 0.8), tint=(-0.12, 0.12),
        contrast=(0.6, 1.35), gamma=(0.7, 1.45), saturation=(0.45, 1.4),
        noise_prob=0.6, shot=(0.0005, 0.004), read=(0.002, 0.015),
        blur_prob=0.3, blur_sigma=(0.5, 1.8), motion_prob=0.2, motion_length=(3.0, 11.0),
        jpeg_prob=0.5, jpeg_quality=(25, 85), shadow_prob=0.45, shadow_count=(1, 3), shadow_darkness=(0.35, 0.75),
        geometric_prob=0.7, scale=(0.9, 1.1), shift=0.05, roll_deg=4.0),
}


@dataclass
class AugmentParams:
    """One draw: every number needed to render it (``None``: that operation is off)."""

    brightness: float = 1.0
    temperature: float = 0.0
    tint: float = 0.0
    contrast: float = 1.0
    gamma: float = 1.0
    saturation: float = 1.0
    noise: tuple | None = None            # (shot, read, seed) after the dark-frame gain
    blur_sigma: float | None = None
    motion: tuple | None = None           # (length, angle_deg)
    jpeg_quality: int | None = None
    shadows: list = field(default_factory=list)  # polygons (pixel coordinates)
    shadow_darkness: float = 1.0
    shadow_softness: float = 0.0
    geometric: tuple | None = None        # (scale, shift_x, shift_y, roll_deg)
    dusk: bool = False


def _log_uniform(rng, lo_hi):
    lo, hi = lo_hi
    return float(lo) if lo == hi else float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _uniform(rng, lo_hi):
    lo, hi = lo_hi
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def _shadow_polygon(rng, h, w):
    """A shadow as robots see them: a tree / pole / building band across the road, or a blob."""
    if rng.random() < 0.6:  # band: a quadrilateral crossing the frame, wider at the bottom (perspective)
        y_top, y_bot = rng.uniform(-0.2 * h, 0.8 * h), rng.uniform(0.6 * h, 1.3 * h)
        x_top, x_bot = rng.uniform(0, w), rng.uniform(-0.3 * w, 1.3 * w)
        wt, wb = rng.uniform(0.03, 0.2) * w, rng.uniform(0.1, 0.5) * w
        return np.array([[x_top - wt / 2, y_top], [x_top + wt / 2, y_top], [x_bot + wb / 2, y_bot],
                         [x_bot - wb / 2, y_bot]])
    n = int(rng.integers(10, 18))  # foliage: a jagged blob, flattened by perspective, on the ground
    c = np.array([rng.uniform(0, w), rng.uniform(0.55 * h, 1.05 * h)])
    r = rng.uniform(0.08, 0.25) * w * rng.uniform(0.55, 1.0, n)
    a = np.sort(rng.uniform(0, 2 * np.pi, n))
    return c + np.stack([r * np.cos(a), r * np.sin(a) * 0.35], axis=1)


class Augmenter:
    """``Augmenter("strong")(img, rng, points)`` -> (augmented image, points moved with it)."""

    def __init__(self, config: AugmentConfig | str = "light"):
        self.config = AugmentConfig.preset(config) if isinstance(config, str) else config

    def sample(self, rng: np.random.Generator, shape) -> AugmentParams:
        c, h, w = self.config, shape[0], shape[1]
        p = AugmentParams()
        p.dusk = c.dusk_prob > 0 and rng.random() < c.dusk_prob
        p.brightness = _log_uniform(rng, c.dusk_brightness if p.dusk else c.brightness)
        p.temperature = _uniform(rng, c.dusk_temperature if p.dusk else c.temperature)
        p.tint = _uniform(rng, c.tint)
        p.contrast = _uniform(rng, c.contrast)
        p.gamma = _log_uniform(rng, c.dusk_gamma if p.dusk else c.gamma)
        p.saturation = _uniform(rng, c.saturation)
        if rng.random() < c.noise_prob or (p.dusk and c.noise_prob > 0):
            gain = max(1.0, 1.0 / p.brightness)  # auto gain: a darker frame is amplified more
            p.noise = (_uniform(rng, c.shot) * gain, _uniform(rng, c.read) * gain, int(rng.integers(2**31)))
        if rng.random() < c.blur_prob:
            p.blur_sigma = _uniform(rng, c.blur_sigma)
        if rng.random() < c.motion_prob:
            p.motion = (_uniform(rng, c.motion_length), float(rng.normal(0.0, 20.0)))  # mostly horizontal (turning)
        if rng.random() < c.jpeg_prob:
            p.jpeg_quality = int(rng.integers(c.jpeg_quality[0], c.jpeg_quality[1] + 1))
        if rng.random() < c.shadow_prob:
            n = int(rng.integers(c.shadow_count[0], c.shadow_count[1] + 1))
            p.shadows = [_shadow_polygon(rng, h, w).tolist() for _ in range(n)]
            p.shadow_darkness = _uniform(rng, c.shadow_darkness)
            p.shadow_softness = float(rng.uniform(1.0, 6.0))
        if rng.random() < c.geometric_prob:
            p.geometric = (_log_uniform(rng, c.scale), float(rng.uniform(-c.shift, c.shift) * w),
                           float(rng.uniform(-c.shift, c.shift) * h), float(rng.uniform(-c.roll_deg, c.roll_deg)))
        return p

    def apply(self, img: np.ndarray, p: AugmentParams, points=None):
        """Render ``p`` on a uint8 BGR image; returns (uint8 image, points or None)."""
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"augmentation expects a uint8 HxWx3 image, got {img.dtype} {img.shape}")
        if p.geometric is not None:
            s, dx, dy, roll = p.geometric
            img, points, _ = geometric_jitter(img, s, (dx, dy), roll, points)
        elif points is not None:
            points = np.asarray(points, np.float64).reshape(-1, 2).copy()
        colour = white_balance_gains(p.temperature, p.tint) * p.brightness
        tone = (p.contrast, p.gamma, p.saturation) != (1.0, 1.0, 1.0)
        if p.shadows or tone or not np.allclose(colour, 1.0, atol=1e-6):
            x = _f32(img)
            if p.shadows:
                x = cast_shadow(x, p.shadows, p.shadow_darkness, p.shadow_softness)
            x = np.clip(x * colour, 0.0, 1.0)
            if p.contrast != 1.0:
                x = contrast(x, p.contrast)
            if p.gamma != 1.0:
                x = gamma(x, p.gamma)
            if p.saturation != 1.0:
                x = saturation(x, p.saturation)
            img = _like(x, img)
        if p.blur_sigma is not None:
            img = gaussian_blur(img, p.blur_sigma)
        if p.motion is not None:
            img = motion_blur(img, *p.motion)
        if p.noise is not None:
            shot, read, seed = p.noise
            img = sensor_noise(img, np.random.default_rng(seed), shot, read)
        if p.jpeg_quality is not None:
            img = jpeg(img, p.jpeg_quality)
        return img, points

    def __call__(self, img: np.ndarray, rng: np.random.Generator, points=None):
        return self.apply(img, self.sample(rng, img.shape), points)


def describe(p: AugmentParams) -> str:
    """A short caption of a draw, for the grid picture."""
    parts = [f"{'DUSK ' if p.dusk else ''}x{p.brightness:.2f} T{p.temperature:+.2f}"]
    if p.noise is not None:
        parts.append(f"noise {math.sqrt(p.noise[0] * 0.25 + p.noise[1] ** 2) * 255:.0f}")
    if p.blur_sigma is not None:
        parts.append(f"blur {p.blur_sigma:.1f}")
    if p.motion is not None:
        parts.append(f"motion {p.motion[0]:.0f}")
    if p.jpeg_quality is not None:
        parts.append(f"q{p.jpeg_quality}")
    if p.shadows:
        parts.append(f"shadow {len(p.shadows)}")
    if p.geometric is not None:
        parts.append(f"roll {p.geometric[3]:+.1f}")
    return " ".join(parts)


# ------------------------------------------------------------------------------ grid picture
def render_grid(rows, rng, path, cols: int = 5, tile_w: int = 256) -> str:
    """Write a PNG, one row per (image, augmenter, name): the original, then ``cols - 1`` draws.
    A row (list of images, None, name) shows those images as they are (e.g. real dusk frames)."""
    tiles = []
    for src, augmenter, name in rows:
        for c in range(cols):
            if augmenter is None:
                img, caption = (src[c], name) if c < len(src) else (np.full_like(src[0], 255), "")
            elif c == 0:
                img, caption = src, f"original ({name} below)"
            else:
                p = augmenter.sample(rng, src.shape)
                img, caption = augmenter.apply(src, p)[0], f"{name}: {describe(p)}"
            th = round(img.shape[0] * tile_w / img.shape[1])
            t = cv2.resize(img, (tile_w, th), interpolation=cv2.INTER_AREA)
            if caption:
                cv2.rectangle(t, (0, th - 15), (tile_w, th), (0, 0, 0), -1)
                cv2.putText(t, caption, (3, th - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.29, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(cv2.copyMakeBorder(t, 2, 2, 2, 2, cv2.BORDER_CONSTANT, value=(255, 255, 255)))
    h = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 0, cv2.BORDER_CONSTANT, value=(255, 255, 255)) for t in tiles]
    grid = np.vstack([np.hstack(tiles[r * cols:(r + 1) * cols]) for r in range(len(rows))])
    path = os.fspath(path)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = f"{path}.tmp.png"
    if not cv2.imwrite(tmp, grid, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"{path}: cannot write the grid picture")
    os.replace(tmp, path)
    return path


def sim_frames(seed: int = 0):
    """(day frames, dusk frames) from the synthetic campus (train/sim): demo_00 and the dusk test drive."""
    from train.sim.campus import default_camera, plan_campus
    from train.sim.ground import build_ground
    from train.sim.render import Renderer

    camera = default_camera()
    world, jobs, _ = plan_campus(seed, small=True, camera=camera)
    ground = build_ground(world)
    frames = {}
    for plan, light, _ in jobs:
        if plan.name in ("demo_00", "test_00"):
            r = Renderer(world, ground, camera, light, plan.seed)
            idx = [len(plan) // 5, len(plan) // 2, 4 * len(plan) // 5, len(plan) // 3]
            frames[plan.name] = [r.render(plan.frame_xy[i], float(plan.frame_yaw[i]), i) for i in idx]
    return frames["demo_00"], frames["test_00"]


def demo_scene(seed: int = 0, hw=(314, 628), junction: bool = False) -> np.ndarray:
    """A daylight campus road drawn with OpenCV (sky, buildings, trees, lawn, asphalt, kerbs), for the grid
    and the tests: natural-ish statistics without shipping photos."""
    rng = np.random.default_rng(seed)
    h, w = hw
    hz = int(0.42 * h)  # horizon row
    img = np.zeros((h, w, 3), np.float32)
    t = np.linspace(0, 1, hz)[:, None, None]
    img[:hz] = (1 - t) * np.array([0.86, 0.62, 0.42]) + t * np.array([0.95, 0.88, 0.82])  # BGR sky
    img[hz:] = np.array([0.28, 0.55, 0.35])  # lawn
    x = 0
    while x < w:  # buildings on the horizon
        bw, bh = int(rng.integers(50, 140)), int(rng.integers(30, 90))
        col = np.array(rng.choice([[0.55, 0.58, 0.62], [0.35, 0.42, 0.65], [0.7, 0.72, 0.72]])) * rng.uniform(0.85, 1.1)
        img[max(0, hz - bh):hz + 4, x:x + bw] = col
        for wy in range(max(0, hz - bh) + 8, hz - 6, 14):
            for wx in range(x + 6, x + bw - 8, 16):
                img[wy:wy + 7, wx:wx + 8] = (0.45, 0.35, 0.3)
        x += bw + int(rng.integers(0, 40))
    for _ in range(7):  # trees
        cx, cy = int(rng.uniform(0, w)), int(hz - rng.uniform(0, 30))
        cv2.rectangle(img, (cx - 3, cy), (cx + 3, cy + 30), (0.15, 0.22, 0.3), -1)
        cv2.ellipse(img, (cx, cy - 10), (int(rng.uniform(18, 35)), int(rng.uniform(20, 38))), 0, 0, 360,
                    tuple(float(v) for v in rng.uniform([0.1, 0.3, 0.1], [0.2, 0.45, 0.2])), -1)
    vx = w / 2 + rng.uniform(-40, 40)
    road = np.array([[vx - 6, hz], [vx + 6, hz], [w * 0.98, h], [w * 0.02, h]], np.int32)
    cv2.fillPoly(img, [road], (0.42, 0.42, 0.44))
    if junction:
        yj = int(hz + 0.35 * (h - hz))
        cv2.fillPoly(img, [np.array([[0, yj - 12], [int(vx - 20), yj - 6], [int(vx - 60), yj + 22], [0, yj + 40]], np.int32)],
                     (0.42, 0.42, 0.44))
    for side in (0, 1):  # kerbs
        cv2.line(img, tuple(road[side]), tuple(road[3 - side + 0 if side else 3]), (0.8, 0.8, 0.8), 3, cv2.LINE_AA)
    cv2.line(img, (int(vx), hz), (int(vx), h), (0.75, 0.85, 0.9), 2, cv2.LINE_AA)
    img += rng.normal(0, 0.03, (h, w, 1)).astype(np.float32)  # texture
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="render a grid of augmented views to a PNG")
    ap.add_argument("--out", default="docs/img/augment_grid.png")
    ap.add_argument("--images", nargs="*", default=[], help="BGR pictures to augment (default: drawn roads)")
    ap.add_argument("--sim", action="store_true", help="augment synthetic-campus day frames; show its dusk frames")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    reference = []
    if args.sim:
        srcs, reference = sim_frames(args.seed)
    else:
        srcs = [cv2.imread(p) for p in args.images] or [demo_scene(1), demo_scene(2, junction=True)]
        if any(s is None for s in srcs):
            raise OSError("cannot read one of --images")
    dusk = Augmenter(replace(PRESETS["strong"], name="dusk", dusk_prob=1.0))
    rows = [(srcs[0], Augmenter("strong"), "strong"), (srcs[1 % len(srcs)], Augmenter("strong"), "strong"),
            (srcs[2 % len(srcs)], Augmenter("light"), "light"), (srcs[1 % len(srcs)], dusk, "strong, dusk draws")]
    if reference:
        rows.append((reference, None, "real dusk frame (test drive, not augmented)"))
    print(render_grid(rows, np.random.default_rng(args.seed), args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
