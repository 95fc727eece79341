"""What both importers share: rotations, timestamps, and the output folder.

An import writes everything into a hidden temporary folder next to --out, validates it with
the drive-log reader (decoding every image), and only then renames it to --out: a killed or
failed import never leaves a half-written drive log under the real name.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from runtime.camera import BODY_TO_OPTICAL, Camera
from runtime.drivelog import Poses, read_drive, write_drive
from runtime.errors import TraceNetError

JPEG_QUALITY = 95


class ImporterError(TraceNetError):
    """The source recording cannot be imported as asked (the message says why and what to do)."""


def note(message: str) -> None:
    """One progress/diagnostic line on stderr (stdout stays free for summaries)."""
    print(message, file=sys.stderr, flush=True)


# --- rotations ----------------------------------------------------------------------------
def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w >= 0, of rotation matrices (3, 3) or (N, 3, 3).

    Shepperd's method: of the four algebraically equal formulas, use the one whose divisor is
    largest, so rotations near 180 degrees keep their precision.
    """
    r = np.asarray(r, dtype=float)
    single = r.ndim == 2
    r = r.reshape(-1, 3, 3)
    r00, r11, r22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    diag = np.stack([r00 + r11 + r22, r00, r11, r22], axis=1)
    case = np.argmax(diag, axis=1)
    s = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], axis=1)
    s = 2 * np.sqrt(np.maximum(s[np.arange(len(r)), case], 1e-12))
    a = r[:, 2, 1] - r[:, 1, 2]
    b = r[:, 0, 2] - r[:, 2, 0]
    c = r[:, 1, 0] - r[:, 0, 1]
    xy = r[:, 0, 1] + r[:, 1, 0]
    xz = r[:, 0, 2] + r[:, 2, 0]
    yz = r[:, 1, 2] + r[:, 2, 1]
    q = np.select(
        [case[:, None] == 0, case[:, None] == 1, case[:, None] == 2],
        [np.stack([a / s, b / s, c / s, s / 4], axis=1),
         np.stack([s / 4, xy / s, xz / s, a / s], axis=1),
         np.stack([xy / s, s / 4, yz / s, b / s], axis=1)],
        np.stack([xz / s, yz / s, s / 4, c / s], axis=1))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q[0] if single else q


def matrix_to_rpy(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) with r = Rz(yaw) Ry(pitch) Rx(roll), the inverse of rpy_to_matrix."""
    r = np.asarray(r, dtype=float)
    pitch = np.arcsin(np.clip(-r[2, 0], -1.0, 1.0))
    return np.array([np.arctan2(r[2, 1], r[2, 2]), pitch, np.arctan2(r[1, 0], r[0, 0])])


def camera_from_optical(width, height, k, dist, base_r_optical, base_t_optical) -> Camera:
    """A Camera from the optical frame's pose in the base frame (as KITTI and ROS give it).

    Camera stores the *body* frame (x forward, y left, z up).  A vector in body coordinates
    becomes optical by BODY_TO_OPTICAL, so base_R_body = base_R_optical @ BODY_TO_OPTICAL.
    """
    base_r_body = np.asarray(base_r_optical, dtype=float) @ BODY_TO_OPTICAL
    return Camera(int(width), int(height), k, dist, np.asarray(base_t_optical, dtype=float),
                  matrix_to_rpy(base_r_body))


def warn_if_not_forward(camera: Camera, where: str) -> None:
    """A driving camera looks roughly along the base's x axis; say so loudly when it does not."""
    axis = camera.base_R_body[:, 0]  # body x = optical z = viewing direction, in the base frame
    if axis[0] < 0.5:
        note(f"warning: {where}: the camera looks along base ({axis[0]:+.2f}, {axis[1]:+.2f}, "
             f"{axis[2]:+.2f}), not forward; check the frame conventions (see docs/importers.md)")


# --- timestamps ---------------------------------------------------------------------------
def increasing_mask(t_ns: np.ndarray) -> np.ndarray:
    """Keep-mask for a time series so that the kept times, written in microseconds, strictly
    increase.

    Drive logs store times relative to an origin with microsecond resolution (rounded), so a
    sample less than 1 µs after the last kept one counts as a duplicate: at least 1000 ns apart,
    two times stay apart after any integer origin is subtracted and both are rounded (flooring
    the absolute times instead kept 999,999,900 and 1,000,000,100 ns, which both print as the
    same microsecond after some origins).  A sample that steps back in time is dropped (the
    earlier one was kept), which is how a recording with a clock glitch is salvaged.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    keep = np.zeros(len(t), dtype=bool)
    last = None
    for i, v in enumerate(t):
        if last is None or v - last >= 1000:
            keep[i] = True
            last = v
    return keep


def seconds(t_ns, origin_ns: int) -> np.ndarray:
    """Integer nanoseconds -> float seconds after origin, on whole microseconds (what a drive log
    stores).  Rounded in integers (half up) before converting: rounding the float when writing
    '%.6f' breaks ties either way, so 3,077,859,500 and 3,077,860,500 ns both printed 3.077860."""
    us = (np.asarray(t_ns, dtype=np.int64) - np.int64(origin_ns) + 500) // 1000
    return us / 1e6


def overlap_mask(frame_ns: np.ndarray, pose_ns: np.ndarray, what: str) -> np.ndarray:
    """Frames inside the span of the poses; an error naming both spans when there are none."""
    frame_ns = np.asarray(frame_ns, dtype=np.int64)
    inside = (frame_ns >= pose_ns[0]) & (frame_ns <= pose_ns[-1])
    if not inside.any():
        off = (np.median(frame_ns) - np.median(pose_ns)) / 1e9
        raise ImporterError(
            f"{what}: image timestamps [{frame_ns[0] / 1e9:.3f}, {frame_ns[-1] / 1e9:.3f}] s do not overlap "
            f"pose timestamps [{pose_ns[0] / 1e9:.3f}, {pose_ns[-1] / 1e9:.3f}] s (images are {off:+.3f} s "
            f"from the poses); are both on the same clock?")
    return inside


# --- the output folder --------------------------------------------------------------------
class DriveWriter:
    """Builds a drive log in a temporary folder; finish() validates it and moves it to `out`.

    Use as a context manager: leaving the block with an exception removes the temporary folder.
    """

    def __init__(self, out, force: bool = False):
        self.out = Path(out)
        self.force = force
        check_out(self.out, force)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.importing-", dir=self.out.parent))
        (self.tmp / "images").mkdir()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.tmp.exists():
            shutil.rmtree(self.tmp, ignore_errors=True)
        return False

    def image_path(self, name: str) -> tuple[Path, str]:
        """(absolute path to write, path relative to the drive) of images/<name>."""
        return self.tmp / "images" / name, f"images/{name}"

    def save_bgr(self, stem: str, bgr: np.ndarray, fmt: str) -> str:
        """Encode an 8-bit BGR frame as images/<stem>.<fmt> (jpg or png); returns its relative path."""
        import cv2

        path, rel = self.image_path(f"{stem}.{fmt}")
        params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if fmt == "jpg" else []
        ok, buf = cv2.imencode(f".{fmt}", bgr, params)
        if not ok:
            raise ImporterError(f"could not encode frame {stem} as {fmt}")
        path.write_bytes(buf.tobytes())
        return rel

    def save_bytes(self, name: str, data: bytes) -> str:
        path, rel = self.image_path(name)
        path.write_bytes(data)
        return rel

    def finish(self, camera: Camera, poses: Poses, frame_times, frame_paths, meta: dict):
        """Write the text files, validate the whole drive, and move it into place."""
        write_drive(self.tmp, camera, poses, frame_times, frame_paths, meta=meta)
        note(f"validating {len(frame_paths)} frames ...")
        drive = read_drive(self.tmp, check_images=True)
        if self.out.exists():  # checked empty or replaceable in __init__
            old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.old-", dir=self.out.parent))
            os.replace(self.out, old / "drive")
            os.replace(self.tmp, self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.out)
        drive.root = self.out
        return drive


def check_out(out: Path, force: bool) -> None:
    """--out may be new or an empty folder; replacing a drive log needs --force."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ImporterError(f"{out}: exists and is not a folder")
    entries = list(out.iterdir())
    if not entries:
        return
    looks_like_drive = (out / "images.txt").exists() or (out / "camera.yaml").exists()
    if not looks_like_drive:
        raise ImporterError(f"{out}: exists, is not empty and is not a drive log; not replacing it")
    if not force:
        raise ImporterError(f"{out}: a drive log exists there already; pass --force to replace it")


def parse_floats(text: str, count: int, option: str) -> list[float]:
    """'a,b,c' -> floats, with an error naming the option when the count or a number is wrong."""
    parts = [p for p in text.replace(" ", ",").split(",") if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ImporterError(f"{option}: '{text}' is not a list of numbers") from None
    if len(vals) != count or not all(np.isfinite(vals)):
        raise ImporterError(f"{option}: expected {count} comma-separated finite numbers, got '{text}'")
    return vals
