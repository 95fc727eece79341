"""KITTI raw drive -> drive log (`tracenet import kitti RAW_DRIVE_DIR --out DRIVE`).

Input: a drive folder of the KITTI raw data set, e.g. 2011_09_26/2011_09_26_drive_0001_sync,
with image_02/{data/*.png, timestamps.txt} and oxts/{data/*.txt, timestamps.txt}; the three
calibration files lie in the date folder above it.

Frames of reference
- Base: the OXTS IMU's axes (KITTI's IMU is x forward, y left, z up: already REP-103) with the
  origin moved down by --imu-height (0.93 m in KITTI's sensor setup) to the ground under the
  IMU, as the drive-log spec asks (camera height above the base = height above the road).
- World: east-north-up with its origin at the first base pose (on the road under the first
  IMU pose). Positions use the devkit's Mercator convention (scale = cos(lat0),
  mx = scale*lon*pi*er/180, my = scale*er*log(tan((90+lat)*pi/360))) and the altitude.
  Unlike the devkit's convertOxtsToPose we keep the world axes (we do not rotate by the first
  pose), so the world z is up.
- Camera: image_02 (left colour) by default. Synced data is rectified: K = P_rect_02[:, :3]
  with no distortion, and the optical frame is rect-cam-0 moved by K^-1 P_rect_02[:, 3]
  (tx = P[0,3]/fx along the rectified x). Unsynced ("extract") images are not rectified: then
  K_02, D_02 and R_02/T_02 are used. Which one is recognised from the image size
  (S_rect_02 or S_02). The chain is imu -> velo -> cam0 (-> rect) -> cam2.
"""
from __future__ import annotations

import datetime as dt
import shutil
from pathlib import Path

import numpy as np

from runtime.camera import rpy_to_matrix
from runtime.drivelog import Poses

from .common import (DriveWriter, ImporterError, camera_from_optical, increasing_mask, matrix_to_quat,
                     note, overlap_mask, seconds, warn_if_not_forward)

EARTH_RADIUS_M = 6378137.0  # the devkit's er
KITTI_IMU_HEIGHT_M = 0.93  # OXTS RT3003 above the road (Geiger et al. 2013, fig. 3)
OXTS_FIELDS = 30
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")


# --- reading the files --------------------------------------------------------------------
def parse_timestamp(text: str, path: Path, line: int) -> int:
    """'2011-09-26 13:02:25.964389445' -> integer nanoseconds since the epoch (read as UTC)."""
    s = text.strip()
    try:
        whole, _, frac = s.partition(".")
        base = dt.datetime.strptime(whole, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.timezone.utc)
        if frac and not frac.isdigit():
            raise ValueError
        ns = int((frac + "000000000")[:9]) if frac else 0
    except ValueError:
        raise ImporterError(f"{path}:{line}: not a KITTI timestamp 'YYYY-MM-DD HH:MM:SS.nnnnnnnnn': '{s}'") from None
    return int(base.timestamp()) * 1_000_000_000 + ns


def read_timestamps(path: Path) -> np.ndarray:
    if not path.is_file():
        raise ImporterError(f"{path}: missing file")
    lines = path.read_text().splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise ImporterError(f"{path}: no timestamps")
    return np.array([parse_timestamp(s, path, n) for n, s in enumerate(lines, start=1)], dtype=np.int64)


def read_calib(path: Path) -> dict:
    """'KEY: v1 v2 ...' lines -> {KEY: text}; numbers are parsed on use (calib_time is a date)."""
    if not path.is_file():
        raise ImporterError(f"{path}: missing calibration file")
    out = {}
    for n, raw in enumerate(path.read_text().splitlines(), start=1):
        if not raw.strip():
            continue
        key, sep, value = raw.partition(":")
        if not sep:
            raise ImporterError(f"{path}:{n}: expected 'KEY: values'")
        out[key.strip()] = (value.strip(), n)
    out["__path__"] = path
    return out


def calib_array(calib: dict, key: str, shape) -> np.ndarray:
    path = calib["__path__"]
    if key not in calib:
        have = ", ".join(k for k in calib if k != "__path__")
        raise ImporterError(f"{path}: missing calibration '{key}' (has {have})")
    text, n = calib[key]
    try:
        vals = np.array([float(x) for x in text.split()])
    except ValueError:
        raise ImporterError(f"{path}:{n}: '{key}' is not a list of numbers") from None
    if vals.size != int(np.prod(shape)) or not np.all(np.isfinite(vals)):
        raise ImporterError(f"{path}:{n}: '{key}' needs {int(np.prod(shape))} finite numbers, found {vals.size}")
    return vals.reshape(shape)


def read_oxts(folder: Path, count: int) -> np.ndarray:
    """The (count, 30) OXTS packets of oxts/data/*.txt, one file per timestamp."""
    files = sorted((folder / "data").glob("*.txt"))
    if len(files) != count:
        raise ImporterError(f"{folder / 'timestamps.txt'}: lists {count} times but {folder / 'data'} "
                            f"has {len(files)} packet files")
    rows = np.empty((count, OXTS_FIELDS))
    for i, f in enumerate(files):
        parts = f.read_text().split()
        if len(parts) != OXTS_FIELDS:
            raise ImporterError(f"{f}: expected {OXTS_FIELDS} OXTS fields (lat lon alt roll pitch yaw ...), "
                                f"found {len(parts)}")
        try:
            rows[i] = [float(x) for x in parts]
        except ValueError:
            raise ImporterError(f"{f}: not a number among the OXTS fields") from None
        if not np.all(np.isfinite(rows[i, :6])):
            raise ImporterError(f"{f}: NaN or infinite lat/lon/alt/roll/pitch/yaw")
    return rows


# --- geometry -----------------------------------------------------------------------------
def oxts_to_poses(oxts: np.ndarray, imu_height: float):
    """OXTS packets -> base positions (N, 3) in east-north-up metres at the first pose, and
    rotations (N, 3, 3) of the base in that world (base = IMU axes, origin imu_height lower)."""
    lat, lon, alt = oxts[:, 0], oxts[:, 1], oxts[:, 2]
    scale = np.cos(lat[0] * np.pi / 180.0)
    mx = scale * lon * np.pi * EARTH_RADIUS_M / 180.0
    my = scale * EARTH_RADIUS_M * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    p_imu = np.stack([mx, my, alt], axis=1)
    # OXTS roll, pitch, heading (0 = east, counter-clockwise): R = Rz(yaw) Ry(pitch) Rx(roll)
    r = np.stack([rpy_to_matrix(ro, pi, ya) for ro, pi, ya in oxts[:, 3:6]])
    p_base = p_imu - r[:, :, 2] * imu_height  # straight down the IMU's own z axis
    return p_base - p_base[0], r


def optical_in_imu(cam2cam: dict, velo2cam: dict, imu2velo: dict, cam: int, rectified: bool):
    """(K, dist, imu_R_optical, imu_t_optical) of camera `cam`."""
    r_iv, t_iv = calib_array(imu2velo, "R", (3, 3)), calib_array(imu2velo, "T", (3,))
    r_vc, t_vc = calib_array(velo2cam, "R", (3, 3)), calib_array(velo2cam, "T", (3,))
    # x_cam0 = R_vc (R_iv x_imu + t_iv) + t_vc
    r_c0 = r_vc @ r_iv
    t_c0 = r_vc @ t_iv + t_vc
    if rectified:
        r_rect = calib_array(cam2cam, "R_rect_00", (3, 3))
        p = calib_array(cam2cam, f"P_rect_0{cam}", (3, 4))
        k = p[:, :3]
        # P = K [I | t]: the rectified camera sits at -t in rect-cam-0 (tx = P[0,3] / fx, ...)
        t_cam = np.linalg.solve(k, p[:, 3])
        r_ci, t_ci = r_rect @ r_c0, r_rect @ t_c0 + t_cam
        dist = np.zeros(5)
    else:
        r_0c = calib_array(cam2cam, f"R_0{cam}", (3, 3))
        t_0c = calib_array(cam2cam, f"T_0{cam}", (3,))
        k = calib_array(cam2cam, f"K_0{cam}", (3, 3))
        dist = calib_array(cam2cam, f"D_0{cam}", (5,))
        r_ci, t_ci = r_0c @ r_c0, r_0c @ t_c0 + t_0c
    # x_opt = r_ci x_imu + t_ci  ->  the optical frame in the IMU frame
    return k, dist, r_ci.T, -r_ci.T @ t_ci


def find_calib_dir(drive_dir: Path, calib_dir) -> Path:
    candidates = [Path(calib_dir)] if calib_dir else [drive_dir.parent, drive_dir]
    for c in candidates:
        if all((c / f).is_file() for f in CALIB_FILES):
            return c
    where = " or ".join(str(c) for c in candidates)
    missing = [f for f in CALIB_FILES if not (candidates[0] / f).is_file()]
    raise ImporterError(f"missing calibration: {', '.join(missing)} not found in {where} "
                        f"(KITTI keeps them in the date folder; pass --calib-dir)")


def image_size(path: Path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImporterError(f"{path}: image does not decode")
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ImporterError(f"{path}: expected an 8-bit colour image (image_02 or image_03), found shape "
                            f"{img.shape} {img.dtype}")
    return img.shape[1], img.shape[0]


# --- the import ---------------------------------------------------------------------------
def import_kitti(drive_dir, out, camera: int = 2, calib_dir=None, imu_height: float = KITTI_IMU_HEIGHT_M,
                 every: int = 1, force: bool = False, progress: bool = True):
    """Import one KITTI raw drive; returns the validated DriveLog."""
    from tqdm import tqdm

    drive_dir = Path(drive_dir)
    if camera not in (2, 3):
        raise ImporterError(f"--camera {camera}: only the colour cameras 2 (left) and 3 (right) are supported")
    if every < 1:
        raise ImporterError("--every must be at least 1")
    img_dir = drive_dir / f"image_0{camera}"
    for need in (img_dir / "data", img_dir / "timestamps.txt", drive_dir / "oxts" / "data",
                 drive_dir / "oxts" / "timestamps.txt"):
        if not need.exists():
            raise ImporterError(f"{need}: missing (expected a KITTI raw drive folder like "
                                f"2011_09_26/2011_09_26_drive_0001_sync)")
    cdir = find_calib_dir(drive_dir, calib_dir)
    cam2cam, velo2cam, imu2velo = (read_calib(cdir / f) for f in CALIB_FILES)

    frame_ns = read_timestamps(img_dir / "timestamps.txt")
    frames = sorted((img_dir / "data").glob("*.png"))
    if len(frames) != len(frame_ns):
        raise ImporterError(f"{img_dir / 'timestamps.txt'}: lists {len(frame_ns)} times but "
                            f"{img_dir / 'data'} has {len(frames)} PNG files")
    pose_ns = read_timestamps(drive_dir / "oxts" / "timestamps.txt")
    oxts = read_oxts(drive_dir / "oxts", len(pose_ns))

    keep = increasing_mask(pose_ns)
    if not keep.all():
        note(f"warning: dropped {int((~keep).sum())} OXTS packets whose timestamps do not increase")
    pose_ns, oxts = pose_ns[keep], oxts[keep]
    if len(pose_ns) < 2:
        raise ImporterError(f"{drive_dir / 'oxts'}: needs at least 2 OXTS packets with increasing times")
    p, r = oxts_to_poses(oxts, imu_height)

    # Camera: rectified (synced data) or raw ("extract" data), told apart by the image size.
    w, h = image_size(frames[0])
    sizes = {True: calib_array(cam2cam, f"S_rect_0{camera}", (2,)), False: calib_array(cam2cam, f"S_0{camera}", (2,))}
    rectified = next((k for k, s in sizes.items() if round(s[0]) == w and round(s[1]) == h), None)
    if rectified is None:
        raise ImporterError(f"{frames[0]}: image is {w}x{h}, but {cdir / CALIB_FILES[0]} gives "
                            f"S_rect_0{camera} {sizes[True][0]:.0f}x{sizes[True][1]:.0f} and "
                            f"S_0{camera} {sizes[False][0]:.0f}x{sizes[False][1]:.0f}")
    k, dist, imu_r_opt, imu_t_opt = optical_in_imu(cam2cam, velo2cam, imu2velo, camera, rectified)
    cam = camera_from_optical(w, h, k, dist, imu_r_opt, imu_t_opt + np.array([0.0, 0.0, imu_height]))
    warn_if_not_forward(cam, str(cdir))

    # Frames: increasing times, inside the pose span, every n-th.
    fkeep = increasing_mask(frame_ns)
    if not fkeep.all():
        note(f"warning: dropped {int((~fkeep).sum())} frames whose timestamps do not increase")
    inside = overlap_mask(frame_ns, pose_ns, str(drive_dir))
    fkeep &= inside
    outside = int((~inside).sum())
    if outside:
        note(f"note: {outside} frames lie outside the OXTS time span and are left out")
    idx = np.nonzero(fkeep)[0][::every]
    origin = int(min(pose_ns[0], frame_ns[idx[0]]))

    with DriveWriter(out, force=force) as writer:
        paths = []
        for i in tqdm(idx, desc="kitti frames", unit="frame", disable=not progress):
            dst, rel = writer.image_path(frames[i].name)
            shutil.copyfile(frames[i], dst)
            paths.append(rel)
        poses = Poses(seconds(pose_ns, origin), p, matrix_to_quat(r))
        meta = {
            "name": drive_dir.name,
            "source": "kitti_raw",
            "source_path": str(drive_dir.resolve()),
            "camera": f"image_0{camera}",
            "rectified": bool(rectified),
            "base_frame": f"KITTI IMU axes (x forward, y left, z up), origin {imu_height} m below the IMU",
            "world_frame": "east-north-up at the first OXTS pose (devkit Mercator scale)",
            "time_origin_unix_ns": origin,
        }
        drive = writer.finish(cam, poses, seconds(frame_ns[idx], origin), paths, meta)
    note(f"wrote {drive.root}: {len(paths)} frames, {len(poses)} poses")
    return drive
