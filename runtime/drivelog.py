"""Read, write and validate drive logs (docs/drive-log.md, ../shared/specs/drive-log.md).

A drive log is a folder: camera.yaml, poses.txt (TUM), images.txt ("timestamp path"),
images/, and optionally truth.jsonl and meta.yaml.  Reading is strict: every problem raises
DriveLogError naming the file and line.  Writing goes through a temporary name and a rename,
so a killed writer never leaves a half-written file under the real name.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np
import yaml

from .camera import Camera, quat_to_matrix
from .errors import DriveLogError
from .files import atomic_write_text  # noqa: F401  (re-exported: writers import it from here)
from .files import imread_bgr, not_text

QUAT_TOLERANCE = 1e-3  # |‖q‖ - 1| allowed before a quaternion is called non-unit
DIRECTIONS = ("straight", "left", "right")  # truth.jsonl's direction names (the spec's)


# --- poses --------------------------------------------------------------------------------
@dataclass
class Poses:
    """A trajectory: t (N,), p (N, 3) metres, q (N, 4) unit quaternions (x, y, z, w)."""

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray

    def __len__(self):
        return len(self.t)

    def interpolate(self, times):
        """Poses at `times`: linear in position, slerp in rotation.

        Returns (p (M, 3), q (M, 4), valid (M,)); times outside the trajectory's span are
        invalid and get NaN.
        """
        times = np.atleast_1d(np.asarray(times, dtype=float))
        valid = (times >= self.t[0]) & (times <= self.t[-1])
        i1 = np.clip(np.searchsorted(self.t, times, side="right"), 1, len(self.t) - 1)
        i0 = i1 - 1
        span = self.t[i1] - self.t[i0]
        a = np.clip((times - self.t[i0]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
        p = self.p[i0] + (self.p[i1] - self.p[i0]) * a[:, None]
        q = slerp(self.q[i0], self.q[i1], a)
        p[~valid] = np.nan
        q[~valid] = np.nan
        return p, q, valid

    def yaw(self) -> np.ndarray:
        r = quat_to_matrix(self.q)
        return np.arctan2(r[:, 1, 0], r[:, 0, 0])


def slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between (N, 4) quaternions at fractions a (N,)."""
    q0 = np.atleast_2d(q0).astype(float)
    q1 = np.atleast_2d(q1).astype(float).copy()
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1  # take the short way round
    dot = np.abs(dot)
    a = np.asarray(a, dtype=float)[:, None]
    theta = np.arccos(np.clip(dot, -1.0, 1.0))[:, None]
    sin_t = np.sin(theta)
    near = sin_t[:, 0] < 1e-6
    w0 = np.where(near[:, None], 1 - a, np.sin((1 - a) * theta) / np.where(near[:, None], 1, sin_t))
    w1 = np.where(near[:, None], a, np.sin(a * theta) / np.where(near[:, None], 1, sin_t))
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


# --- parsing helpers ----------------------------------------------------------------------
def _data_lines(path: Path):
    """(line number, stripped text) for every non-blank, non-comment line."""
    if not path.is_file():
        raise DriveLogError(path, "missing file")
    try:
        with open(path) as f:
            for n, raw in enumerate(f, start=1):
                s = raw.strip()
                if s and not s.startswith("#"):
                    yield n, s
    except UnicodeDecodeError as e:  # a binary file under a text file's name
        raise DriveLogError(path, not_text(e)) from None


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except UnicodeDecodeError as e:
        raise DriveLogError(path, not_text(e)) from None


def _floats(path, n, fields, expected, what):
    if len(fields) != expected:
        raise DriveLogError(path, f"expected {expected} fields ({what}), found {len(fields)}", n)
    try:
        vals = [float(x) for x in fields]
    except ValueError:
        raise DriveLogError(path, f"not a number in '{' '.join(fields)}'", n) from None
    if not all(math.isfinite(v) for v in vals):
        raise DriveLogError(path, "NaN or infinite value", n)
    return vals


def _check_increasing(path, t, lines):
    d = np.diff(t)
    bad = np.nonzero(d <= 0)[0]
    if len(bad):
        i = bad[0] + 1
        kind = "duplicate" if d[bad[0]] == 0 else "non-increasing"
        raise DriveLogError(path, f"{kind} timestamp {t[i]:.6f} (previous {t[i - 1]:.6f})", lines[i])


def read_poses(path) -> Poses:
    path = Path(path)
    rows, lines = [], []
    for n, s in _data_lines(path):
        vals = _floats(path, n, s.split(), 8, "timestamp tx ty tz qx qy qz qw")
        q = np.array(vals[4:])
        if abs(np.linalg.norm(q) - 1.0) > QUAT_TOLERANCE:
            raise DriveLogError(path, f"quaternion is not unit (norm {np.linalg.norm(q):.4f})", n)
        rows.append(vals)
        lines.append(n)
    if len(rows) < 2:
        raise DriveLogError(path, f"needs at least 2 poses, found {len(rows)}")
    a = np.array(rows)
    _check_increasing(path, a[:, 0], lines)
    q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
    return Poses(a[:, 0].copy(), a[:, 1:4].copy(), q)


def format_poses(poses: Poses) -> str:
    out = ["# timestamp tx ty tz qx qy qz qw (TUM; base frame in world frame)"]
    for t, p, q in zip(poses.t, poses.p, poses.q):
        out.append(f"{t:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    return "\n".join(out) + "\n"


def read_image_list(path):
    path = Path(path)
    times, rels, lines = [], [], []
    for n, s in _data_lines(path):
        parts = s.split(maxsplit=1)
        if len(parts) != 2:
            raise DriveLogError(path, "expected 'timestamp path'", n)
        (t,) = _floats(path, n, parts[:1], 1, "timestamp")
        rel = PurePosixPath(parts[1])
        if rel.is_absolute() or ".." in rel.parts or PureWindowsPath(parts[1]).drive:
            # the spec: relative to the drive folder, so that a log moves (or is copied) whole
            raise DriveLogError(path, f"image path '{parts[1]}' must be relative to the drive folder, inside it", n)
        times.append(t)
        rels.append(parts[1])
        lines.append(n)
    if not times:
        raise DriveLogError(path, "no frames listed")
    t = np.array(times)
    _check_increasing(path, t, lines)
    return t, rels, lines


def _get(d, key, path, kind=None):
    cur = d
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise DriveLogError(path, f"missing key '{key}'")
        cur = cur[part]
    # YAML's true / false are ints to Python: not a size
    if kind is not None and (not isinstance(cur, kind) or (kind is int and isinstance(cur, bool))):
        raise DriveLogError(path, f"key '{key}' is malformed (expected {getattr(kind, '__name__', kind)})")
    return cur


def _numbers(value, count, key, path):
    if not isinstance(value, list) or len(value) != count:
        raise DriveLogError(path, f"key '{key}' must be a list of {count} numbers")
    try:
        if any(isinstance(x, bool) for x in value):  # float(true) is 1.0: not a number here
            raise TypeError
        vals = [float(x) for x in value]
    except (TypeError, ValueError):
        raise DriveLogError(path, f"key '{key}' must be a list of {count} numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise DriveLogError(path, f"key '{key}' has NaN or infinite values")
    return vals


def _load_yaml(path: Path):
    """A YAML file's content; invalid YAML is a DriveLogError naming the file and line."""
    try:
        return yaml.safe_load(_read_text(path))
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        raise DriveLogError(path, f"invalid YAML: {getattr(e, 'problem', e)}",
                            None if line is None else line + 1) from None


def read_camera(path) -> Camera:
    path = Path(path)
    if not path.is_file():
        raise DriveLogError(path, "missing file")
    d = _load_yaml(path)
    if not isinstance(d, dict):
        raise DriveLogError(path, "expected a mapping at the top level")
    w, h = _get(d, "image_width", path, int), _get(d, "image_height", path, int)
    if w <= 0 or h <= 0:
        raise DriveLogError(path, "image_width and image_height must be positive")
    k = _numbers(_get(d, "camera_matrix.data", path), 9, "camera_matrix.data", path)
    model = d.get("distortion_model", "plumb_bob")
    if model != "plumb_bob":
        raise DriveLogError(path, f"distortion_model '{model}' is not supported (plumb_bob only)")
    dc = d.get("distortion_coefficients", {"data": [0] * 5})
    if isinstance(dc, dict):  # the ROS camera_info layout {rows, cols, data}
        dc = dc.get("data", [0] * 5)
    elif not isinstance(dc, list):
        raise DriveLogError(path, "distortion_coefficients must be {data: [k1, k2, p1, p2, k3]} or a list of "
                                  "5 numbers")
    dist = _numbers(dc, 5, "distortion_coefficients.data", path)
    tr = _numbers(_get(d, "extrinsics.translation", path), 3, "extrinsics.translation", path)
    rpy = _numbers(_get(d, "extrinsics.rpy", path), 3, "extrinsics.rpy", path)
    if k[0] <= 0 or k[4] <= 0:
        raise DriveLogError(path, "camera_matrix: fx and fy must be positive")
    if any(abs(a - b) > 1e-9 for a, b in zip((k[3], k[6], k[7], k[8]), (0.0, 0.0, 0.0, 1.0))):
        # projection reads fx, skew, cx, fy, cy only: a transposed K (MATLAB's IntrinsicMatrix) or a
        # scaled one would otherwise pass with the principal point silently at (0, 0)
        raise DriveLogError(path, f"camera_matrix.data must be row-major [fx, s, cx, 0, fy, cy, 0, 0, 1]; "
                                  f"got [{', '.join(f'{x:g}' for x in k)}]")
    return Camera(w, h, np.array(k).reshape(3, 3), dist, tr, rpy)


def _truth_entry(path, n, a, i):
    """Check one truth affordance (the spec's fields) or raise naming the line and the entry."""
    where = f"affordances[{i}]"
    if not isinstance(a, dict) or not isinstance(a.get("direction"), str):
        raise DriveLogError(path, f"{where} needs a 'direction' name", n)
    if a["direction"] not in DIRECTIONS:  # scoring would never match it, silently
        raise DriveLogError(path, f"{where}: direction '{a['direction']}' is not one of {', '.join(DIRECTIONS)}", n)
    if not isinstance(a.get("visible", True), bool):
        raise DriveLogError(path, f"{where} ({a['direction']}): 'visible' must be true or false", n)
    if a.get("visible", True):
        for key in ("u", "v", "distance_m"):
            x = a.get(key)
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise DriveLogError(path, f"{where} ({a['direction']}): a visible entry needs a finite "
                                          f"'{key}', got {x!r}", n)


# a truth line's `t` against its frame's images.txt timestamp: importers write whole microseconds,
# the campus six decimals; a millisecond apart is another frame's truth at any camera rate
TRUTH_T_TOLERANCE_S = 1e-3


def read_truth(path, n_frames, images=None, times=None):
    """truth.jsonl: one object per frame in images.txt order (images: those paths, times: those
    timestamps, to check each line's `image` and `t` against), each affordance as the spec says."""
    path = Path(path)
    rows = []
    for n, s in _data_lines(path):
        try:
            row = json.loads(s)
        except json.JSONDecodeError as e:
            raise DriveLogError(path, f"invalid JSON: {e.msg}", n) from None
        if not isinstance(row, dict) or not isinstance(row.get("affordances"), list):
            raise DriveLogError(path, "each line needs an 'affordances' list", n)
        for i, a in enumerate(row["affordances"]):
            _truth_entry(path, n, a, i)
        names = [a["direction"] for a in row["affordances"]]
        twice = sorted({d for d in names if names.count(d) > 1})
        if twice:  # which of two entries would scoring believe? (one per drivable direction)
            raise DriveLogError(path, f"direction '{twice[0]}' is listed {names.count(twice[0])} times", n)
        if row.get("action") is not None and row["action"] not in DIRECTIONS:
            raise DriveLogError(path, f"'action' must be one of {', '.join(DIRECTIONS)}, got {row['action']!r}", n)
        k = len(rows)
        if images is not None and k < len(images) and "image" in row and row["image"] != images[k]:
            raise DriveLogError(path, f"'image' is '{row['image']}', but frame {k} of images.txt is "
                                      f"'{images[k]}' (truth.jsonl follows images.txt order)", n)
        if times is not None and k < len(times) and "t" in row:
            t = row["t"]
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
                raise DriveLogError(path, f"'t' must be a number of seconds, got {t!r}", n)
            if abs(t - float(times[k])) > TRUTH_T_TOLERANCE_S:
                raise DriveLogError(path, f"'t' is {t}, but frame {k} of images.txt is at {float(times[k])} "
                                          "(truth.jsonl follows images.txt order)", n)
        rows.append(row)
    if len(rows) != n_frames:
        raise DriveLogError(path, f"{len(rows)} lines, but images.txt lists {n_frames} frames")
    return rows


# --- the drive log ------------------------------------------------------------------------
@dataclass
class DriveLog:
    root: Path
    camera: Camera
    poses: Poses
    frame_times: np.ndarray
    frame_paths: list
    truth: list | None = None
    meta: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.meta.get("name") or self.root.name)

    def __len__(self):
        return len(self.frame_times)

    def image_path(self, i: int) -> Path:
        return self.root / self.frame_paths[i]

    def image(self, i: int) -> np.ndarray:
        """Frame i as an 8-bit BGR array (OpenCV's order), as stored: an EXIF orientation tag is
        ignored, as read_drive(check_images=True) ignores it (camera.yaml describes the stored pixels)."""
        img = imread_bgr(self.image_path(i))
        if img is None:
            raise DriveLogError(self.image_path(i), "image does not decode")
        return img

    def frame_poses(self):
        """Interpolated base poses at every frame time: (p, q, valid)."""
        return self.poses.interpolate(self.frame_times)


def _check_image(root: Path, rel: str, line: int, camera) -> None:
    """One image of images.txt decodes as 8-bit BGR at camera.yaml's size (else DriveLogError)."""
    import cv2

    img = cv2.imread(str(root / rel), cv2.IMREAD_UNCHANGED)  # as stored: COLOR would convert
    if img is None:
        raise DriveLogError(root / "images.txt", f"image '{rel}' does not decode", line)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        got = f"{img.shape[2] if img.ndim == 3 else 1} channel(s) of {img.dtype}"
        raise DriveLogError(root / "images.txt", f"image '{rel}' has {got}; the format is 8-bit, 3 channels", line)
    if img.shape[1] != camera.width or img.shape[0] != camera.height:
        raise DriveLogError(root / "images.txt", f"image '{rel}' is {img.shape[1]}x{img.shape[0]}, camera.yaml says "
                                                 f"{camera.width}x{camera.height}", line)


def check_image_sample(drive: "DriveLog") -> None:
    """The first and the last image decode at camera.yaml's size: a cheap guard for readers that
    use the camera model without the pixels (labelling), where read_drive(check_images=True)
    would decode every frame."""
    _, rels, lines = read_image_list(drive.root / "images.txt")  # for the line numbers
    for i in sorted({0, len(rels) - 1}) if rels else ():
        _check_image(drive.root, rels[i], lines[i], drive.camera)


def read_drive(root, check_images: bool = False) -> DriveLog:
    """Read a drive log. check_images also decodes every image and checks its size (slow)."""
    root = Path(root)
    if not root.is_dir():
        raise DriveLogError(root, "not a drive log folder")
    camera = read_camera(root / "camera.yaml")
    poses = read_poses(root / "poses.txt")
    times, rels, lines = read_image_list(root / "images.txt")
    for rel, n in zip(rels, lines):
        if not (root / rel).is_file():
            raise DriveLogError(root / "images.txt", f"image '{rel}' does not exist", n)
    if check_images:
        for rel, n in zip(rels, lines):
            _check_image(root, rel, n, camera)
    truth = read_truth(root / "truth.jsonl", len(times), rels, times) if (root / "truth.jsonl").exists() else None
    meta = {}
    if (root / "meta.yaml").exists():
        meta = _load_yaml(root / "meta.yaml") or {}
        if not isinstance(meta, dict):  # the spec's "free-form description": a note, a list
            meta = {"description": meta}
    return DriveLog(root, camera, poses, times, rels, truth, meta)


def write_drive(root, camera: Camera, poses: Poses, frame_times, frame_paths, truth=None, meta=None):
    """Write the text parts of a drive log (the images are the caller's, already under root)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_text(root / "camera.yaml", yaml.safe_dump(camera.to_dict(), sort_keys=False))
    atomic_write_text(root / "poses.txt", format_poses(poses))
    atomic_write_text(root / "images.txt", "# timestamp path\n" + "".join(
        f"{t:.6f} {p}\n" for t, p in zip(frame_times, frame_paths)))
    if truth is not None:
        atomic_write_text(root / "truth.jsonl", "".join(json.dumps(r) + "\n" for r in truth))
    if meta is not None:
        atomic_write_text(root / "meta.yaml", yaml.safe_dump(meta, sort_keys=False))


def summarize(drive: DriveLog) -> dict:
    """Numbers `tracenet check` prints for one drive."""
    p = drive.poses.p
    dist = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))
    dur = float(drive.frame_times[-1] - drive.frame_times[0])
    pose_dur = float(drive.poses.t[-1] - drive.poses.t[0])
    _, _, valid = drive.frame_poses()
    return {
        "drive": str(drive.root),
        "frames": len(drive),
        "frames_with_pose": int(valid.sum()),
        "duration_s": dur,
        "distance_m": dist,
        "frame_rate_hz": (len(drive) - 1) / dur if dur > 0 else float("nan"),
        "pose_rate_hz": (len(drive.poses) - 1) / pose_dur if pose_dur > 0 else float("nan"),
        "truth": drive.truth is not None,
    }
