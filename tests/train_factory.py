"""Tiny labelled data for trainer tests: drive logs with textured frames and a labels index."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from runtime.camera import Camera, yaw_to_quat
from runtime.drivelog import Poses, write_drive
from train.labels.labelset import input_hashes

DIRECTIONS = ("straight", "left", "right")


def make_labelled_drives(root, n_drives=1, n_frames=12, width=320, height=240, seed=0, truth=False,
                         unlabelled_tail=0) -> Path:
    """Frames whose class is drawn into the image (a bright blob left / centre / right) and a
    labels-index.json in the `tracenet label` format; returns the index path.  truth: also a
    truth.jsonl (the drawn class, visible at the blob); unlabelled_tail: the last N frames get
    no label (as a drive's end does)."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    cam = Camera(width, height, np.array([[width / 2, 0, width / 2], [0, width / 2, height / 2], [0, 0, 1]]))
    entries = []
    for d in range(n_drives):
        drive = root / f"drive_{d}"
        (drive / "images").mkdir(parents=True, exist_ok=True)
        times, paths, labels, rows = [], [], [], []
        for i in range(n_frames):
            c = (i + d) % 3
            img = rng.integers(40, 90, (height, width, 3), dtype=np.uint8)
            u = {0: width // 2, 1: width // 5, 2: 4 * width // 5}[c]
            v = height // 2
            cv2.circle(img, (u, v), 20, (255, 255, 255), -1)
            rel = f"images/{i:06d}.png"
            cv2.imwrite(str(drive / rel), img)
            t = 0.1 * i
            times.append(t)
            paths.append(rel)
            rows.append({"t": t, "image": rel, "action": DIRECTIONS[c], "affordances": [
                {"direction": DIRECTIONS[c], "visible": True, "u": float(u), "v": float(v), "distance_m": 10.0}]})
            if i >= n_frames - unlabelled_tail:
                continue
            labels.append({"frame": i, "t": t, "image": rel, "direction": DIRECTIONS[c], "u": float(u),
                           "v": float(v), "distance_m": 10.0 if c == 0 else 0.0, "state": c})
        tt = np.linspace(-0.1, 0.1 * n_frames, 2 * n_frames)
        poses = Poses(tt, np.stack([tt, 0 * tt, 0 * tt], 1), yaw_to_quat(0 * tt))
        write_drive(drive, cam, poses, times, paths, truth=rows if truth else None, meta={"name": drive.name})
        (root / "labels" / drive.name).mkdir(parents=True, exist_ok=True)
        (root / "labels" / drive.name / "labels.jsonl").write_text("".join(json.dumps(r) + "\n" for r in labels))
        entries.append({"name": drive.name, "drive": str(drive.resolve()), "labels": f"{drive.name}/labels.jsonl",
                        "frames": n_frames, "labelled": len(labels), "inputs": input_hashes(drive)})
    index = root / "labels" / "labels-index.json"
    index.write_text(json.dumps({"version": "test", "params": {}, "seed": seed, "drives": entries}))
    return index
