"""KITTI raw importer: a tiny drive written here in KITTI's own file formats, imported and checked.

The calibration files are 2011_09_26's, formatted as KITTI ships them. Expected values are
computed independently of the importer: positions from the speed and heading that generated the
OXTS packets, and pixel positions with the devkit's projection chain
(P_rect_02 R_rect_00 Tr_velo_to_cam Tr_imu_to_velo, or K_02 + distortion for raw images).
"""
from __future__ import annotations

import datetime as dt
import math

import cv2
import numpy as np
import pytest

from runtime.camera import quat_to_matrix, quat_to_yaw, rpy_to_matrix
from runtime.drivelog import read_drive
from tracenet.cli import main
from train.importers.common import ImporterError, matrix_to_quat, matrix_to_rpy
from train.importers.kitti import KITTI_IMU_HEIGHT_M, import_kitti

CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_01: 1.392000e+03 5.120000e+02
K_01: 9.895267e+02 0.000000e+00 7.020000e+02 0.000000e+00 9.878386e+02 2.455590e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_01: -3.644661e-01 1.790019e-01 1.148107e-03 -6.298563e-04 -5.314062e-02
R_01: 9.993513e-01 1.860866e-02 -3.083487e-02 -1.887662e-02 9.997863e-01 -8.421873e-03 3.067156e-02 8.998467e-03 9.994890e-01
T_01: -5.370000e-01 4.822061e-03 -1.252488e-02
S_rect_01: 1.242000e+03 3.750000e+02
R_rect_01: 9.996878e-01 -8.976826e-03 2.331651e-02 8.876121e-03 9.999508e-01 4.418952e-03 -2.335503e-02 -4.210612e-03 9.997184e-01
P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_02: 1.392000e+03 5.120000e+02
K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_02: -3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02
R_02: 9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 4.570332e-03 3.389843e-03 9.999838e-01
T_02: 5.956621e-02 2.900141e-04 2.577209e-03
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_03: 1.392000e+03 5.120000e+02
K_03: 9.037596e+02 0.000000e+00 6.957519e+02 0.000000e+00 9.019653e+02 2.242509e+02 0.000000e+00 0.000000e+00 1.000000e+00
D_03: -3.639558e-01 1.788651e-01 6.029694e-04 -3.922424e-04 -5.382460e-02
R_03: 9.995599e-01 1.699522e-02 -2.431313e-02 -1.704422e-02 9.998531e-01 -1.809756e-03 2.427880e-02 2.223358e-03 9.997028e-01
T_03: -4.731050e-01 5.551470e-03 -5.250882e-03
S_rect_03: 1.242000e+03 3.750000e+02
R_rect_03: 9.998321e-01 -7.193136e-03 1.685599e-02 7.232804e-03 9.999712e-01 -2.293585e-03 -1.683901e-02 2.415116e-03 9.998553e-01
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""
VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""
IMU_TO_VELO = """calib_time: 25-May-2012 16:47:16
R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 2.024406e-03 1.482454e-02 9.998881e-01
T: -8.086759e-01 3.195559e-01 -7.997231e-01
"""
ER = 6378137.0
LAT0, LON0, ALT0 = 49.011212804408, 8.4228850417969, 112.83492279053
T0 = dt.datetime(2011, 9, 26, 13, 2, 25, tzinfo=dt.timezone.utc)


def calib(text):
    """KEY -> array, parsed here independently of the importer."""
    out = {}
    for line in text.splitlines():
        key, _, val = line.partition(":")
        try:
            out[key] = np.array([float(x) for x in val.split()])
        except ValueError:
            pass
    return out


def stamp(seconds: float) -> str:
    """KITTI's 'YYYY-MM-DD HH:MM:SS.nnnnnnnnn'."""
    whole = math.floor(seconds)
    ns = round((seconds - whole) * 1e9)
    return (T0 + dt.timedelta(seconds=whole)).strftime("%Y-%m-%d %H:%M:%S") + f".{ns:09d}"


def latlon(east: float, north: float):
    """Invert the devkit's Mercator projection at scale cos(LAT0) around (LAT0, LON0)."""
    scale = math.cos(LAT0 * math.pi / 180)
    mx0 = scale * LON0 * math.pi * ER / 180
    my0 = scale * ER * math.log(math.tan((90 + LAT0) * math.pi / 360))
    lon = (mx0 + east) * 180 / (scale * math.pi * ER)
    lat = 360 / math.pi * math.atan(math.exp((my0 + north) / (scale * ER))) - 90
    return lat, lon


def write_kitti(root, n_frames=5, speed=10.0, heading=0.0, rectified=True, oxts_offset=-0.004,
                n_oxts=None, image_offset=0.0):
    """A KITTI raw drive: constant speed along `heading` (0 = east, CCW), camera at 10 Hz.

    Returns (drive_dir, image_times (s after T0), oxts_times, positions east/north of each packet).
    """
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    (date / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (date / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    (date / "calib_imu_to_velo.txt").write_text(IMU_TO_VELO)
    w, h = (1242, 375) if rectified else (1392, 512)
    img_t = image_offset + 0.1 * np.arange(n_frames) + 0.0003 * np.arange(n_frames) ** 2  # a little jitter
    n_oxts = n_frames + 1 if n_oxts is None else n_oxts
    oxts_t = oxts_offset + 0.1 * np.arange(n_oxts)
    with open(drive / "image_02" / "timestamps.txt", "w") as f:
        for i, t in enumerate(img_t):
            img = np.full((h, w, 3), (40 * i % 255, 100, 200), np.uint8)
            cv2.putText(img, str(i), (50, 200), cv2.FONT_HERSHEY_SIMPLEX, 4, (255, 255, 255), 5)
            cv2.imwrite(str(drive / "image_02" / "data" / f"{i:010d}.png"), img)
            f.write(stamp(t) + "\n")
    positions = []
    with open(drive / "oxts" / "timestamps.txt", "w") as f:
        for i, t in enumerate(oxts_t):
            d = speed * (t - oxts_t[0])
            east, north = d * math.cos(heading), d * math.sin(heading)
            positions.append((east, north))
            lat, lon = latlon(east, north)
            vn, ve = speed * math.sin(heading), speed * math.cos(heading)
            fields = [lat, lon, ALT0, 0.0, 0.0, heading, vn, ve, speed, 0.0, 0.0,
                      0.0, 0.0, 9.81, 0.0, 0.0, 9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.39, 0.02]
            text = " ".join(f"{v:.14g}" for v in fields) + " 4 10 4 4 0"  # navstat numsats posmode velmode orimode
            (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(text + "\n")
            f.write(stamp(t) + "\n")
    return drive, img_t, oxts_t, np.array(positions)


def devkit_project(point_base, rectified=True):
    """Pixel of a base-frame point by KITTI's own chain (independent of the importer's Camera)."""
    c2c, v2c, i2v = calib(CAM_TO_CAM), calib(VELO_TO_CAM), calib(IMU_TO_VELO)
    x_imu = np.asarray(point_base, float) - [0, 0, KITTI_IMU_HEIGHT_M]
    x_velo = i2v["R"].reshape(3, 3) @ x_imu + i2v["T"]
    x_cam0 = v2c["R"].reshape(3, 3) @ x_velo + v2c["T"]
    if rectified:
        x = c2c["P_rect_02"].reshape(3, 4) @ np.append(c2c["R_rect_00"].reshape(3, 3) @ x_cam0, 1.0)
        return x[:2] / x[2]
    x_cam2 = c2c["R_02"].reshape(3, 3) @ x_cam0 + c2c["T_02"]
    uv, _ = cv2.projectPoints(x_cam2.reshape(1, 1, 3), np.zeros(3), np.zeros(3),
                              c2c["K_02"].reshape(3, 3), c2c["D_02"])
    return uv.reshape(2)


@pytest.fixture
def east_drive(tmp_path):
    drive, img_t, oxts_t, pos = write_kitti(tmp_path)
    out = tmp_path / "imported"
    log = import_kitti(drive, out, progress=False)
    return drive, out, log, img_t, oxts_t, pos


def test_import_validates_and_keeps_images(east_drive):
    drive, out, log, img_t, _, _ = east_drive
    again = read_drive(out, check_images=True)  # the validator, decoding every frame
    assert len(again) == 5
    assert again.camera.width == 1242 and again.camera.height == 375
    assert again.frame_paths[0] == "images/0000000000.png"
    for i, rel in enumerate(again.frame_paths):  # copied byte for byte, in order
        assert (out / rel).read_bytes() == (drive / "image_02" / "data" / f"{i:010d}.png").read_bytes()
    # frame times keep their spacing (jitter included) to the microsecond
    assert np.allclose(np.diff(again.frame_times), np.diff(img_t), atol=2e-6)
    assert again.meta["source"] == "kitti_raw" and again.meta["rectified"] is True
    assert not list(out.parent.glob(".imported.importing-*")), "temporary folder left behind"


def test_straight_east_gives_positions_along_x(east_drive):
    _, out, _, _, oxts_t, pos = east_drive
    log = read_drive(out)
    t = log.poses.t - log.poses.t[0]
    assert np.allclose(t, oxts_t - oxts_t[0], atol=2e-6)
    assert np.allclose(log.poses.p[:, 0], 10.0 * t, atol=1e-4)  # 10 m/s east = world x
    assert np.allclose(log.poses.p[:, 1:], 0.0, atol=1e-4)
    assert np.allclose(quat_to_yaw(log.poses.q), 0.0, atol=1e-9)
    # frames get interpolated poses: frame 3 at 0.3009 s (+4 ms oxts offset) is 3.049 m along
    p, _, valid = log.frame_poses()
    assert valid.all()
    assert p[3, 0] == pytest.approx(10.0 * (log.frame_times[3] - log.poses.t[0]), abs=1e-4)


def test_heading_north_turns_the_base(tmp_path):
    drive, _, oxts_t, _ = write_kitti(tmp_path, heading=math.pi / 2, speed=5.0)
    log = import_kitti(drive, tmp_path / "out", progress=False)
    t = log.poses.t - log.poses.t[0]
    assert np.allclose(log.poses.p[:, 1], 5.0 * t, atol=1e-4)  # north = world y
    assert np.allclose(log.poses.p[:, 0], 0.0, atol=1e-4)
    assert np.allclose(quat_to_yaw(log.poses.q), math.pi / 2, atol=1e-9)
    # a world point 10 m ahead of the vehicle (north) on the road is in front of the camera
    p, q, _ = log.frame_poses()
    uv, valid = log.camera.project_world(p[2] + [[0.0, 10.0, 0.0]], p[2], q[2])
    assert valid[0] and uv[0, 1] > log.camera.K[1, 2]
    assert abs(uv[0, 0] - log.camera.width / 2) < 0.1 * log.camera.width


def test_camera_extrinsics_match_the_kitti_rig(east_drive):
    _, _, log, _, _, _ = east_drive
    cam = log.camera
    # KITTI's rig: the IMU is 0.81 m behind and 0.32 m left of the Velodyne, camera 0 is 0.27 m
    # ahead of it and camera 2 is 0.06 m left of camera 0: camera 2 is ~1.08 m ahead of and
    # ~0.26 m right of the IMU, 1.65 m above the road (KITTI's published camera height)
    assert cam.translation == pytest.approx([1.08, -0.26, 1.65], abs=0.02)
    assert np.abs(cam.rpy).max() < 0.03  # mounted level, looking forward
    assert np.allclose(cam.K, calib(CAM_TO_CAM)["P_rect_02"].reshape(3, 4)[:, :3])
    assert not cam.dist.any()


def test_ground_point_projects_like_the_devkit(east_drive):
    _, _, log, _, _, _ = east_drive
    cam = log.camera
    pts = np.array([[10.0, 0.0, 0.0], [8.0, 1.0, 0.0], [25.0, -3.0, 1.0], [40.0, 5.0, 3.0]])
    uv, valid = cam.project_base(pts)
    assert valid.all()
    for pt, got in zip(pts, uv):
        assert got == pytest.approx(devkit_project(pt), abs=0.05)  # the same pixel, via KITTI's chain
    # 10 m ahead on the ground: below the principal point, near the centre column
    u, v = uv[0]
    assert v > cam.K[1, 2] + 50  # 1.65 m below the camera at 10 m: ~119 px lower
    assert abs(u - cam.K[0, 2]) < 40
    # and back: the ground pixel's ray hits the road 10 m ahead
    ground, ok = cam.pixel_to_ground(uv[:1])
    assert ok[0] and ground[0] == pytest.approx([10.0, 0.0, 0.0], abs=1e-6)


def test_unrectified_extract_data_uses_k02_and_distortion(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path, rectified=False)
    log = import_kitti(drive, tmp_path / "out", progress=False)
    cam = log.camera
    assert (cam.width, cam.height) == (1392, 512)
    assert np.allclose(cam.dist, calib(CAM_TO_CAM)["D_02"])
    assert log.meta["rectified"] is False
    for pt in ([10.0, 0.0, 0.0], [8.0, 3.0, 0.0], [20.0, -4.0, 1.5]):
        uv, valid = cam.project_base(np.array([pt]))
        assert valid[0]
        assert uv[0] == pytest.approx(devkit_project(pt, rectified=False), abs=0.05)


def test_rotation_helpers_invert_the_camera_model():
    rng = np.random.default_rng(0)
    for _ in range(200):
        rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        r = rpy_to_matrix(*rpy)
        assert np.allclose(matrix_to_rpy(r), rpy, atol=1e-9)
        assert np.allclose(quat_to_matrix(matrix_to_quat(r)), r, atol=1e-9)
    r180 = rpy_to_matrix(math.pi, 0, 0)  # Shepperd's branch for w = 0
    assert np.allclose(quat_to_matrix(matrix_to_quat(r180)), r180)


def test_frames_outside_the_oxts_span_are_left_out(tmp_path, capsys):
    # OXTS starts 50 ms after the first image: frame 0 has no pose
    drive, _, _, _ = write_kitti(tmp_path, oxts_offset=0.05)
    log = import_kitti(drive, tmp_path / "out", progress=False)
    assert len(log) == 4 and log.frame_paths[0] == "images/0000000001.png"
    assert "1 frames lie outside the OXTS time span" in capsys.readouterr().err
    _, _, valid = log.frame_poses()
    assert valid.all()


def test_every_keeps_every_nth_frame(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    log = import_kitti(drive, tmp_path / "out", every=2, progress=False)
    assert log.frame_paths == ["images/0000000000.png", "images/0000000002.png", "images/0000000004.png"]


# --- errors -------------------------------------------------------------------------------
def test_missing_calibration_names_the_file(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    (drive.parent / "calib_imu_to_velo.txt").unlink()
    with pytest.raises(ImporterError, match="missing calibration: calib_imu_to_velo.txt"):
        import_kitti(drive, tmp_path / "out", progress=False)


def test_missing_calibration_key_is_named(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    path = drive.parent / "calib_cam_to_cam.txt"
    path.write_text("\n".join(l for l in CAM_TO_CAM.splitlines() if not l.startswith("P_rect_02")))
    with pytest.raises(ImporterError, match="calib_cam_to_cam.txt: missing calibration 'P_rect_02'"):
        import_kitti(drive, tmp_path / "out", progress=False)


def test_bad_timestamp_names_file_and_line(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    ts = drive / "image_02" / "timestamps.txt"
    lines = ts.read_text().splitlines()
    lines[2] = "2011-09-26 13:02:25,3"
    ts.write_text("\n".join(lines) + "\n")
    with pytest.raises(ImporterError, match=r"image_02/timestamps.txt:3: not a KITTI timestamp"):
        import_kitti(drive, tmp_path / "out", progress=False)


def test_short_oxts_packet_is_named(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    (drive / "oxts" / "data" / "0000000002.txt").write_text("49.0 8.4 112.0\n")
    with pytest.raises(ImporterError, match=r"0000000002.txt: expected 30 OXTS fields .* found 3"):
        import_kitti(drive, tmp_path / "out", progress=False)


def test_timestamps_that_do_not_overlap(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path, image_offset=3600.0)  # camera clock an hour off
    with pytest.raises(ImporterError, match="do not overlap pose timestamps"):
        import_kitti(drive, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_image_size_must_match_the_calibration(tmp_path):
    drive, _, _, _ = write_kitti(tmp_path)
    cv2.imwrite(str(drive / "image_02" / "data" / "0000000000.png"), np.zeros((100, 200, 3), np.uint8))
    with pytest.raises(ImporterError, match=r"image is 200x100, .* S_rect_02 1242x375"):
        import_kitti(drive, tmp_path / "out", progress=False)


def test_existing_output_needs_force(east_drive):
    drive, out, _, _, _, _ = east_drive
    with pytest.raises(ImporterError, match="pass --force"):
        import_kitti(drive, out, progress=False)
    log = import_kitti(drive, out, force=True, progress=False)
    assert len(read_drive(out, check_images=True)) == len(log) == 5


def test_cli(tmp_path, capsys):
    drive, _, _, _ = write_kitti(tmp_path)
    rc = main(["import", "kitti", str(drive), "--out", str(tmp_path / "cli"), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 0 and "5 frames (5 with pose)" in out.out
    assert len(read_drive(tmp_path / "cli", check_images=True)) == 5
    rc = main(["import", "kitti", str(tmp_path / "nope"), "--out", str(tmp_path / "x"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("error: ") and "nope/image_02/data: missing" in err
