"""Small real drive logs for tests: a straight drive with a few solid-colour frames."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from runtime.camera import Camera, yaw_to_quat
from runtime.drivelog import Poses, write_drive


def default_camera(width=64, height=32) -> Camera:
    f = width * 0.5
    return Camera(width, height, np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]))


def make_drive(root, n_frames=5, n_poses=12, speed=1.0, camera=None, truth=False) -> Path:
    """A drive straight along +x at `speed`, frames at 10 Hz inside the pose span."""
    root = Path(root)
    camera = camera or default_camera()
    t = np.linspace(0.0, 1.1 * n_frames / 10.0 + 0.1, n_poses)
    p = np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    q = yaw_to_quat(np.zeros_like(t))
    (root / "images").mkdir(parents=True, exist_ok=True)
    times, paths = [], []
    for i in range(n_frames):
        rel = f"images/{i:06d}.png"
        img = np.full((camera.height, camera.width, 3), 40 * i % 255, np.uint8)
        cv2.imwrite(str(root / rel), img)
        times.append(0.05 + i * 0.1)
        paths.append(rel)
    rows = [{"t": tt, "image": rel, "action": "straight", "affordances": []} for tt, rel in zip(times, paths)]
    write_drive(root, camera, Poses(t, p, q), times, paths, truth=rows if truth else None, meta={"name": root.name})
    return root
