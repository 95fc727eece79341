"""From a camera frame to the model's input image, and the camera model that goes with it.

Steps, in order: the left half of a side-by-side stereo frame (the paper used the ZED's left
image); the configured crop; then to the model's input size, either by a centre crop to its
aspect ratio and a resize ("crop", which keeps the geometry) or by a resize alone ("stretch").
The same steps applied to the calibration give the Camera in model-input pixels, from which the
affordance bearings are computed.  The plan is computed once per frame size and cached.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import Camera, resized_K


@dataclass(frozen=True)
class Plan:
    x0: int
    y0: int
    w: int  # crop rectangle within the (left-half) frame
    h: int
    out_w: int
    out_h: int
    stereo: bool


def make_plan(frame_w: int, frame_h: int, cfg, out_w: int, out_h: int) -> Plan:
    """The crop and resize for a frame of this size (cfg: CameraConfig)."""
    stereo = cfg.stereo_side_by_side
    fw = frame_w // 2 if stereo else frame_w
    x0, y0, w, h = 0, 0, fw, frame_h
    if cfg.crop:
        cx, cy, cw, ch = cfg.crop
        # a crop reaching past the frame is clipped to it (the frame size is only known now)
        x0, y0 = min(cx, fw - 1), min(cy, frame_h - 1)
        w, h = min(cw, fw - x0), min(ch, frame_h - y0)
    if cfg.fit == "crop":
        target = out_w / out_h
        if w / h > target:  # too wide: trim the sides
            nw = max(1, round(h * target))
            x0, w = x0 + (w - nw) // 2, nw
        elif w / h < target:  # too tall: trim the top (the road is at the bottom of the image)
            nh = max(1, round(w / target))
            y0, h = y0 + (h - nh), nh
    return Plan(x0, y0, w, h, out_w, out_h, stereo)


def resize_to(img: np.ndarray, out_w: int, out_h: int) -> np.ndarray:
    """The one resize rule for frames fed to a model (the robot's, int8 calibration, scoring):
    area averaging when shrinking both ways, bilinear otherwise."""
    import cv2

    h, w = img.shape[:2]
    if (w, h) == (out_w, out_h):
        return img
    shrink = w > out_w and h > out_h
    return cv2.resize(img, (out_w, out_h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def apply_plan(frame: np.ndarray, plan: Plan) -> np.ndarray:
    img = frame[plan.y0:plan.y0 + plan.h, plan.x0:plan.x0 + plan.w]
    return np.ascontiguousarray(resize_to(img, plan.out_w, plan.out_h))


def robot_input(img: np.ndarray, out_w: int, out_h: int) -> np.ndarray:
    """A frame as the robot's default [camera] section feeds it to the model (no stereo half, no
    crop, fit = "crop": centre-crop to the input's aspect, then resize_to): for frames off the
    robot's path (int8 calibration and gate, the teacher), so they see what the robot sees.  A
    frame of the input's aspect is only resized."""
    from .config import CameraConfig

    h, w = img.shape[:2]
    return apply_plan(img, make_plan(w, h, CameraConfig(), out_w, out_h))


def pinhole(width: int, height: int, hfov_deg: float) -> Camera:
    """A distortion-free camera with this horizontal field of view, default mounting.

    Pixel centres are at integers (camera.resized_K): the image spans -0.5 .. width - 0.5, so the
    optical axis is at (width - 1) / 2 and the field of view reaches the outer edges."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    return Camera(width, height, np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]]))


def transform_camera(cam: Camera, frame_w: int, frame_h: int, plan: Plan) -> Camera:
    """cam (calibrated for the left image of frame_w x frame_h, or any resolution of it) through
    the crop and resize of plan."""
    fw = frame_w // 2 if plan.stereo else frame_w
    if (cam.width, cam.height) != (fw, frame_h):
        cam = cam.scaled(fw / cam.width, frame_h / cam.height)
    k = cam.K.copy()
    k[0, 2] -= plan.x0
    k[1, 2] -= plan.y0
    k = resized_K(k, plan.out_w / plan.w, plan.out_h / plan.h)
    return Camera(plan.out_w, plan.out_h, k, cam.dist.copy(), cam.translation.copy(), cam.rpy.copy())


class Preprocessor:
    """Frame -> model-input image (BGR, out size), with the matching Camera, cached per frame size."""

    def __init__(self, cfg, out_w: int, out_h: int, calibration: Camera | None = None):
        self.cfg, self.out_w, self.out_h = cfg, out_w, out_h
        self.calibration = calibration
        self._size = None
        self.plan = None
        self.camera = None

    def set_calibration(self, cam: Camera | None):
        if cam is not self.calibration:
            self.calibration = cam
            self._size = None

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        h, w = frame.shape[:2]
        if (w, h) != self._size:
            self.plan = make_plan(w, h, self.cfg, self.out_w, self.out_h)
            fw = w // 2 if self.cfg.stereo_side_by_side else w
            cam = self.calibration or pinhole(fw, h, self.cfg.hfov_deg)
            self.camera = transform_camera(cam, w, h, self.plan)
            self._size = (w, h)
        return apply_plan(frame, self.plan)
