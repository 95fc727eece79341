"""The synthetic campus's runs as drive logs without rendering (blank frames), for measuring
labels: poses, frame times, camera and truth.jsonl are exactly the sim's (train.sim.campus),
only the images are grey.  Labelling never looks at the pixels, so the label numbers are the
same as on the rendered campus with the same seed; rendering takes minutes, this a second.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_campus_logs(out_dir, seed: int = 0, small: bool = False, demo_drives: int | None = None):
    """Write out_dir/demo_00.., out_dir/test_00; returns {name: path}."""
    import cv2

    from runtime.camera import yaw_to_quat
    from runtime.drivelog import Poses, write_drive
    from train.sim.campus import default_camera, plan_campus, truth_rows

    camera = default_camera()
    _, jobs, _ = plan_campus(seed, small, demo_drives)
    ok, png = cv2.imencode(".png", np.full((camera.height, camera.width, 3), 100, np.uint8))
    blank = png.tobytes()
    out = {}
    for plan, _, _ in jobs:
        root = Path(out_dir) / plan.name
        (root / "images").mkdir(parents=True, exist_ok=True)
        paths = [f"images/{i:06d}.png" for i in range(len(plan))]
        for rel in paths:
            (root / rel).write_bytes(blank)
        poses = Poses(plan.pose_t, np.column_stack([plan.pose_xy, np.zeros(len(plan.pose_t))]),
                      yaw_to_quat(plan.pose_yaw))
        write_drive(root, camera, poses, plan.frame_t, paths, truth=truth_rows(plan, camera, paths),
                    meta={"name": plan.name, "route": plan.kind, "source": "tracenet synthetic campus, blank frames"})
        out[plan.name] = root
    return out
