"""ROS 2 bag importer: small bags written here with rosbags' Writer (sqlite3 and mcap), imported and
checked against what was written: images (channel order!), poses, calibration, projection.

The synthetic robot drives along x (or on a circle); its camera is mounted the ROS way:
base_link -> camera_link (body: 0.3 m ahead, 1.2 m up, pitched 0.12 rad down) -> camera_optical_frame
(the fixed REP-103 rotation), and the images carry the optical frame id.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from runtime.camera import quat_to_yaw
from runtime.drivelog import read_drive
from tracenet.cli import main
from train.importers.common import ImporterError
from train.importers.ros_images import image_to_bgr
from train.importers.rosbag import import_rosbag, looks_rectified

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
W, H = 64, 48
K = [50.0, 0.0, 32.0, 0.0, 50.0, 24.0, 0.0, 0.0, 1.0]
MOUNT_T, MOUNT_RPY = (0.3, 0.0, 1.2), (0.0, 0.12, 0.0)
T0 = 1_700_000_000  # s, header stamps
LATENCY_NS = 3_000_000  # bag receive time = stamp + 3 ms
STORAGES = [StoragePlugin.SQLITE3, StoragePlugin.MCAP]


def rpy_quat(roll, pitch, yaw):
    """(x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll): the textbook formula, not the importer's."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def header(ns, frame):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame)


def transform(ns, parent, child, xyz, q):
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                                                   rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def frame_image(i):
    """BGR test frame: left half red, right half blue, a green bar whose row is the frame index."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = (0, 0, 255)
    img[:, W // 2:] = (255, 0, 0)
    img[2 + 2 * i: 4 + 2 * i, :] = (0, 255, 0)
    return img


def encode(bgr, encoding):
    """bgr (H, W, 3) -> (data, step, is_bigendian) of a sensor_msgs/Image in `encoding`."""
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    if encoding == "bgr8":
        a = bgr
    elif encoding == "rgb8":
        a = bgr[:, :, ::-1]
    elif encoding == "bgra8":
        a = np.dstack([bgr, np.full(bgr.shape[:2], 255, np.uint8)])
    elif encoding == "rgba8":
        a = np.dstack([bgr[:, :, ::-1], np.full(bgr.shape[:2], 7, np.uint8)])
    elif encoding == "mono8":
        a = gray
    elif encoding == "mono16":
        a = (gray.astype(">u2") * 257)  # big-endian on purpose
        return a.tobytes(), a.shape[1] * 2, 1
    elif encoding in ("yuv422", "yuv422_yuy2"):
        # BT.601 studio range, as V4L2 cameras deliver it
        b, g, r = (bgr[:, :, k].astype(float) / 255 for k in range(3))
        y = np.round(16 + 65.481 * r + 128.553 * g + 24.966 * b)
        u = np.round(128 - 37.797 * r - 74.203 * g + 112.0 * b)
        v = np.round(128 + 112.0 * r - 93.786 * g - 18.214 * b)
        uu = ((u[:, 0::2] + u[:, 1::2]) / 2).round().astype(np.uint8)
        vv = ((v[:, 0::2] + v[:, 1::2]) / 2).round().astype(np.uint8)
        y0, y1 = y[:, 0::2].astype(np.uint8), y[:, 1::2].astype(np.uint8)
        quad = [uu, y0, vv, y1] if encoding == "yuv422" else [y0, uu, y1, vv]  # UYVY / YUYV
        a = np.stack(quad, axis=2).reshape(bgr.shape[0], -1)
    elif encoding.startswith("bayer_"):
        pattern = encoding[6:10]  # e.g. "rggb": the 2x2 cell, row by row
        chan = {"r": 2, "g": 1, "b": 0}
        a = np.zeros(bgr.shape[:2], np.uint8)
        for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
            a[dy::2, dx::2] = bgr[dy::2, dx::2, chan[pattern[k]]]
    else:
        raise ValueError(encoding)
    a = np.ascontiguousarray(a)
    step = a.shape[1] * (a.shape[2] if a.ndim == 3 else 1)
    pad = 8  # rows padded to test that `step` is honoured
    rows = np.zeros((a.shape[0], step + pad), np.uint8)
    rows[:, :step] = a.reshape(a.shape[0], step)
    return rows.tobytes(), step + pad, 0


def image_msg(ns, bgr, encoding, frame="camera_optical_frame"):
    data, step, big = encode(bgr, encoding)
    return T["sensor_msgs/msg/Image"](header=header(ns, frame), height=bgr.shape[0], width=bgr.shape[1],
                                      encoding=encoding, is_bigendian=big, step=step,
                                      data=np.frombuffer(data, np.uint8))


def camera_info_msg(ns, model="plumb_bob", d=(0.0, 0.0, 0.0, 0.0, 0.0), k=K, p=None):
    p = p or [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ns, "camera_optical_frame"), height=H, width=W, distortion_model=model,
        d=np.array(d, float), k=np.array(k, float), r=np.eye(3).ravel(), p=np.array(p, float),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def odometry_msg(ns, xyz, yaw, frame="odom", child="base_link"):
    q = rpy_quat(0, 0, yaw)
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=header(ns, frame), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                                                         covariance=np.zeros(36)))


def trajectory(t, speed, yaw_rate):
    """Base pose at t seconds: straight along x, or a circle for yaw_rate != 0."""
    if yaw_rate == 0:
        return (speed * t, 0.0, 0.0), 0.0
    r = speed / yaw_rate
    return (r * math.sin(yaw_rate * t), r * (1 - math.cos(yaw_rate * t)), 0.0), yaw_rate * t


def write_bag(path, storage=StoragePlugin.SQLITE3, *, n_frames=5, fps=10.0, odom_hz=20.0, speed=2.0, yaw_rate=0.0,
              encoding="rgb8", compressed=None, image_topic="/camera/image_raw", info=True, info_kwargs=None,
              tf_static=True, odom=True, tf_poses=False, odom_offset_s=0.0, zero_stamps=False,
              extra_image_topic=None, image_frame="camera_optical_frame"):
    """Write a bag like a robot would. Returns the written odometry [(t_s, xyz, yaw)]."""
    written = []
    with Writer(path, version=9, storage_plugin=storage) as w:
        conn = {}

        def add(topic, typ):
            conn[topic] = w.add_connection(topic, typ, typestore=TS)

        def put(topic, ns, msg):
            w.write(conn[topic], ns + LATENCY_NS, TS.serialize_cdr(msg, conn[topic].msgtype))

        add(image_topic, "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image")
        if extra_image_topic:
            add(extra_image_topic, "sensor_msgs/msg/Image")
        if info:
            add("/camera/camera_info", "sensor_msgs/msg/CameraInfo")
        if odom:
            add("/odom", "nav_msgs/msg/Odometry")
        if tf_static:
            add("/tf_static", "tf2_msgs/msg/TFMessage")
        if tf_poses:
            add("/tf", "tf2_msgs/msg/TFMessage")
        start = T0 * 10**9
        if tf_static:
            tfs = [transform(start, "base_link", "camera_link", MOUNT_T, rpy_quat(*MOUNT_RPY)),
                   transform(start, "camera_link", "camera_optical_frame", (0, 0, 0),
                             rpy_quat(-math.pi / 2, 0, -math.pi / 2))]
            if tf_poses:  # map -> odom is fixed: odom started 5 m east of the map origin, turned 0.5 rad
                tfs.append(transform(start, "map", "odom", (5.0, 0.0, 0.0), rpy_quat(0, 0, 0.5)))
            put("/tf_static", start, T["tf2_msgs/msg/TFMessage"](transforms=tfs))
        duration = (n_frames - 1) / fps
        n_odom = int(round((duration + 0.2) * odom_hz)) + 1
        for j in range(n_odom):  # poses from 0.1 s before the first frame to 0.1 s after the last
            t = -0.1 + j / odom_hz
            xyz, yaw = trajectory(t, speed, yaw_rate)
            ns = start + round((t + odom_offset_s) * 1e9)
            written.append((t, xyz, yaw))
            if odom:
                put("/odom", ns, odometry_msg(0 if zero_stamps else ns, xyz, yaw))
            if tf_poses:
                put("/tf", ns, T["tf2_msgs/msg/TFMessage"](
                    transforms=[transform(ns, "odom", "base_link", xyz, rpy_quat(0, 0, yaw))]))
        for i in range(n_frames):
            ns = start + round(i / fps * 1e9)
            if info:
                put("/camera/camera_info", ns, camera_info_msg(ns, **(info_kwargs or {})))
            bgr = frame_image(i)
            stamp_ns = 0 if zero_stamps else ns
            if compressed:
                ok, buf = cv2.imencode(f".{compressed}", bgr)
                fmt = "rgb8; jpeg compressed bgr8" if compressed == "jpg" else "png"
                msg = T["sensor_msgs/msg/CompressedImage"](header=header(stamp_ns, image_frame),
                                                           format=fmt, data=buf.ravel())
            else:
                msg = image_msg(stamp_ns, bgr, encoding, image_frame)
            put(image_topic, ns, msg)
            if extra_image_topic:
                put(extra_image_topic, ns, image_msg(ns, bgr, "bgr8"))
    return written


def expected_camera_checks(cam):
    assert cam.translation == pytest.approx(MOUNT_T, abs=1e-9)
    assert cam.rpy == pytest.approx(MOUNT_RPY, abs=1e-9)
    assert np.allclose(cam.K.ravel(), K)
    # 10 m ahead on the ground: below the principal point, in the centre column, exactly where
    # a camera 1.2 m up (0.3 m ahead of the base) pitched 0.12 rad down sees it
    uv, valid = cam.project_base(np.array([[10.0, 0.0, 0.0]]))
    assert valid[0]
    depression = math.atan2(1.2, 9.7) - 0.12
    assert uv[0, 0] == pytest.approx(32.0, abs=1e-9)
    assert uv[0, 1] == pytest.approx(24.0 + 50.0 * math.tan(depression), abs=1e-6)
    assert uv[0, 1] > 24.0


# --- the happy paths ----------------------------------------------------------------------
@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_odometry_bag_imports(tmp_path, storage):
    bag = tmp_path / "bag"
    written = write_bag(bag, storage)
    out = tmp_path / "drive"
    import_rosbag(bag, out, image_format="png", progress=False)
    log = read_drive(out, check_images=True)
    assert len(log) == 5 and (log.camera.width, log.camera.height) == (W, H)
    expected_camera_checks(log.camera)
    # images: exact (png), channel order right (rgb8 in the bag -> red on the left)
    for i in range(5):
        assert np.array_equal(log.image(i), frame_image(i))
    assert log.image(0)[10, 5].tolist() == [0, 0, 255]
    # poses: every odometry message, at its header time, exactly where it was written
    assert len(log.poses) == len(written)
    t_written = np.array([w[0] for w in written])
    assert np.allclose(log.poses.t - log.poses.t[0], t_written - t_written[0], atol=2e-6)
    assert np.allclose(log.poses.p, [w[1] for w in written], atol=1e-6)
    # frames at 10 Hz, 0.1 s after the first pose, and their interpolated poses
    assert np.allclose(log.frame_times - log.poses.t[0], 0.1 + 0.1 * np.arange(5), atol=2e-6)
    p, _, valid = log.frame_poses()
    assert valid.all() and np.allclose(p[:, 0], 2.0 * 0.1 * np.arange(5), atol=1e-6)
    assert log.meta["extrinsics"] == "tf_static" and log.meta["base_frame"] == "base_link"
    assert log.meta["camera_frame"] == "camera_optical_frame"


@pytest.mark.parametrize("storage", STORAGES, ids=lambda s: s.name.lower())
def test_tf_poses_compose_the_chain(tmp_path, storage):
    bag = tmp_path / "bag"
    written = write_bag(bag, storage, odom=False, tf_poses=True, yaw_rate=0.5, speed=3.0)
    log = import_rosbag(bag, tmp_path / "drive", tf_frames="map,base_link", progress=False)
    read_drive(tmp_path / "drive", check_images=True)
    # map -> base = (map -> odom: 5 m along x, turned 0.5) * (odom -> base: the written circle)
    c, s = math.cos(0.5), math.sin(0.5)
    exp_p = [(5 + c * x - s * y, s * x + c * y, z) for _, (x, y, z), _ in written]
    exp_yaw = [yaw + 0.5 for _, _, yaw in written]
    assert np.allclose(log.poses.p, exp_p, atol=1e-6)
    assert np.allclose(np.unwrap(quat_to_yaw(log.poses.q)), exp_yaw, atol=1e-6)
    expected_camera_checks(log.camera)
    assert log.meta["poses"] == "tf map -> base_link"


def test_turning_odometry_keeps_yaw(tmp_path):
    bag = tmp_path / "bag"
    written = write_bag(bag, yaw_rate=-0.8, speed=4.0)
    log = import_rosbag(bag, tmp_path / "drive", progress=False)
    assert np.allclose(quat_to_yaw(log.poses.q), [w[2] for w in written], atol=1e-9)
    # where the vehicle is 1 s later (4 m round a right turn), seen from frame 0: right and below
    p, q, _ = log.frame_poses()
    ahead, _ = trajectory(1.0, 4.0, -0.8)
    uv, valid = log.camera.project_world(np.array([ahead]), p[0], q[0])
    assert valid[0] and uv[0, 0] > 32.0 and uv[0, 1] > 24.0


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "bgra8", "rgba8", "mono8", "mono16"])
def test_image_encodings_end_to_end(tmp_path, encoding):
    bag = tmp_path / "bag"
    write_bag(bag, StoragePlugin.MCAP, encoding=encoding, n_frames=3)
    log = import_rosbag(bag, tmp_path / "drive", image_format="png", progress=False)
    img = read_drive(tmp_path / "drive", check_images=True).image(1)
    want = frame_image(1)
    if encoding.startswith("mono"):
        want = cv2.cvtColor(cv2.cvtColor(want, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    assert np.array_equal(img, want), encoding
    assert len(log) == 3


@pytest.mark.parametrize("encoding", ["yuv422", "yuv422_yuy2", "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8",
                                      "bayer_grbg8"])
@pytest.mark.parametrize("colour", [(30, 90, 200), (200, 60, 20), (128, 128, 128)])
def test_chroma_encodings_decode_the_colour(encoding, colour):
    bgr = np.full((8, 12, 3), colour, np.uint8)
    msg = image_msg(T0 * 10**9, bgr, encoding)
    got = image_to_bgr(msg, "test")
    assert got.shape == (8, 12, 3)
    assert np.abs(got[2:-2, 2:-2].astype(int) - colour).max() <= 4, (encoding, got[4, 4], colour)


@pytest.mark.parametrize("fmt", ["jpg", "png"])
def test_compressed_images_are_kept_as_recorded(tmp_path, fmt):
    bag = tmp_path / "bag"
    write_bag(bag, StoragePlugin.SQLITE3, compressed=fmt, image_topic="/camera/image_raw/compressed")
    log = import_rosbag(bag, tmp_path / "drive", progress=False)  # camera_info found two levels up
    read_drive(tmp_path / "drive", check_images=True)
    assert log.frame_paths[0] == f"images/000000.{fmt}"
    ok, buf = cv2.imencode(f".{fmt}", frame_image(0))
    assert (tmp_path / "drive" / log.frame_paths[0]).read_bytes() == buf.tobytes()  # not re-encoded
    img = log.image(0)
    assert img[10, 5, 2] > 200 and img[10, 5, 0] < 50  # red stays red
    expected_camera_checks(log.camera)


def test_base_to_camera_argument_equals_tf_static(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, tf_static=False)
    log = import_rosbag(bag, tmp_path / "drive", base_to_camera="0.3,0,1.2,0,0.12,0", progress=False)
    expected_camera_checks(log.camera)  # the same camera as from tf_static (test_odometry_bag_imports)
    assert log.meta["extrinsics"] == "--base-to-camera"


def test_body_frame_in_image_header_is_flagged(tmp_path, capsys):
    # a driver that stamps images with camera_link (body) instead of the optical frame: the
    # "camera" then looks up into the sky, and the importer says so
    write_bag(tmp_path / "bag", image_frame="camera_link")
    log = import_rosbag(tmp_path / "bag", tmp_path / "drive", progress=False)
    assert "warning: base_link -> camera_link (tf_static): the camera looks along base (+0.12, +0.00, +0.99)" \
        in capsys.readouterr().err
    assert log.camera.base_R_body[2, 0] > 0.9


def test_rectified_topic_uses_projection_matrix(tmp_path):
    p = [48.0, 0.0, 31.0, 0.0, 0.0, 48.0, 23.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    kw = {"d": (-0.3, 0.1, 0.001, 0.0, 0.0), "p": p}
    write_bag(tmp_path / "raw", info_kwargs=kw)
    raw = import_rosbag(tmp_path / "raw", tmp_path / "d_raw", progress=False)
    assert np.allclose(raw.camera.K.ravel(), K) and raw.camera.dist.tolist() == [-0.3, 0.1, 0.001, 0.0, 0.0]
    write_bag(tmp_path / "rect", info_kwargs=kw, image_topic="/camera/image_rect")
    rect = import_rosbag(tmp_path / "rect", tmp_path / "d_rect", progress=False)
    assert np.allclose(rect.camera.K, np.array(p).reshape(3, 4)[:, :3]) and not rect.camera.dist.any()


@pytest.mark.parametrize("topic, rect", [("/camera/image_rect", True), ("/camera/image_rect_color", True),
                                         ("/stereo/left/rect/image", True), ("/zed/left/image_rectified", True),
                                         ("/camera/image_raw", False), ("/camera/image_corrected", False),
                                         ("/direct_cam/image", False), ("/camera/color/image_raw", False)])
def test_rectified_is_guessed_from_whole_words_of_the_topic(topic, rect):
    # 'rect' inside a word (corrected, direct) used to pass as rectified: P and no distortion on raw images
    assert looks_rectified(topic) is rect


def test_a_frame_restamped_under_a_microsecond_later_is_dropped(tmp_path, monkeypatch, capsys):
    """Two frames 200 ns apart across a microsecond boundary print as one microsecond: the second
    is dropped as a repeat (docs/importers.md), not written as a duplicate timestamp."""
    stamps, real = [], image_msg

    def restamped(ns, bgr, encoding, frame="camera_optical_frame"):
        stamps.append(ns)
        if len(stamps) == 2:
            ns = ns - ns % 1000 + 900  # ...0.0000009 s
        if len(stamps) == 3:
            ns = stamps[1] - stamps[1] % 1000 + 1100  # 200 ns after it, in the next microsecond
        return real(ns, bgr, encoding, frame)
    monkeypatch.setitem(globals(), "image_msg", restamped)
    write_bag(tmp_path / "bag", n_frames=5)
    log = import_rosbag(tmp_path / "bag", tmp_path / "drive", progress=False)
    assert len(log) == 4 and np.all(np.diff(log.frame_times) > 0)


@pytest.mark.parametrize("source", ["odometry", "tf"])
def test_nan_poses_are_dropped_with_a_warning(tmp_path, monkeypatch, capsys, source):
    """An EKF that is not yet initialised publishes NaN: those poses are dropped, and said so
    with the topic, instead of a failure naming a temporary poses.txt that no longer exists."""
    real = trajectory

    def with_a_nan(t, speed, yaw_rate):
        return ((float("nan"), 0.0, 0.0), 0.0) if abs(t - 0.2) < 1e-9 else real(t, speed, yaw_rate)
    monkeypatch.setitem(globals(), "trajectory", with_a_nan)
    written = write_bag(tmp_path / "bag", n_frames=5, odom=source == "odometry", tf_poses=source == "tf")
    kw = {"tf_frames": "odom,base_link"} if source == "tf" else {}
    log = import_rosbag(tmp_path / "bag", tmp_path / "drive", progress=False, **kw)
    # tf: the lookup at the stamp before the NaN interpolates towards it, so that one goes too
    lost = 1 if source == "odometry" else 2
    assert len(log.poses) == len(written) - lost and np.isfinite(log.poses.p).all()
    assert f"dropped {lost} poses with NaN or infinite values" in capsys.readouterr().err


def test_bag_receive_times_when_stamps_are_zero(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, zero_stamps=True)
    with pytest.raises(ImporterError, match="zero header stamp; pass --time bag"):
        import_rosbag(bag, tmp_path / "drive", progress=False)
    log = import_rosbag(bag, tmp_path / "drive", time_source="bag", progress=False)
    assert len(log) == 5 and log.meta["time_source"] == "bag"


def test_progress_bar_on_longer_bags(tmp_path, capsys):
    bag = tmp_path / "bag"
    write_bag(bag, n_frames=60, fps=30.0)
    import_rosbag(bag, tmp_path / "drive", every=3, progress=True)
    err = capsys.readouterr().err
    assert "images: 100%" in err and "60/60" in err
    assert len(read_drive(tmp_path / "drive", check_images=True)) == 20


# --- errors -------------------------------------------------------------------------------
def test_missing_topic_lists_the_topics(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag)
    with pytest.raises(ImporterError, match=r"missing topic /front/image .* the bag has: "
                                            r"/camera/camera_info \(CameraInfo\), /camera/image_raw \(Image\), "
                                            r"/odom \(Odometry\), /tf_static \(TFMessage\)"):
        import_rosbag(bag, tmp_path / "drive", image_topic="/front/image", progress=False)
    with pytest.raises(ImporterError, match="missing topic /odometry/filtered"):
        import_rosbag(bag, tmp_path / "drive", odom_topic="/odometry/filtered", progress=False)
    with pytest.raises(ImporterError, match="is sensor_msgs/msg/CameraInfo, --image-topic needs"):
        import_rosbag(bag, tmp_path / "drive", image_topic="/camera/camera_info", progress=False)


def test_several_image_topics_need_a_choice(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, extra_image_topic="/rear/image_raw")
    with pytest.raises(ImporterError, match=r"several image topics \(/camera/image_raw, /rear/image_raw\)"):
        import_rosbag(bag, tmp_path / "drive", progress=False)
    assert len(import_rosbag(bag, tmp_path / "drive", image_topic="/camera/image_raw", progress=False)) == 5


def test_unknown_encoding_is_named(tmp_path):
    bag = tmp_path / "bag"
    with Writer(bag, version=9) as w:
        c = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=TS)
        msg = T["sensor_msgs/msg/Image"](header=header(T0 * 10**9, "cam"), height=2, width=2, encoding="32FC1",
                                         is_bigendian=0, step=8, data=np.zeros(16, np.uint8))
        w.write(c, T0 * 10**9, TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))
        o = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TS)
        for j in range(3):
            ns = T0 * 10**9 + j * 10**8
            w.write(o, ns, TS.serialize_cdr(odometry_msg(ns, (j, 0, 0), 0.0), "nav_msgs/msg/Odometry"))
    with pytest.raises(ImporterError, match=r"unsupported image encoding '32FC1' \(supported: rgb8, bgr8"):
        import_rosbag(bag, tmp_path / "drive", intrinsics="50,50,1,1", base_to_camera="0,0,1,0,0,0",
                      progress=False)


def test_missing_camera_info_is_missing_calibration(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, info=False)
    with pytest.raises(ImporterError, match="missing calibration: no sensor_msgs/CameraInfo topic"):
        import_rosbag(bag, tmp_path / "drive", progress=False)
    log = import_rosbag(bag, tmp_path / "drive", intrinsics="50,50,32,24", progress=False)
    expected_camera_checks(log.camera)


def test_missing_extrinsics_is_missing_calibration(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, tf_static=False)
    with pytest.raises(ImporterError, match=r"missing calibration: no tf_static path between frames 'base_link' "
                                            r"and 'camera_optical_frame'.*--base-to-camera"):
        import_rosbag(bag, tmp_path / "drive", progress=False)


def test_unsupported_distortion_model(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, info_kwargs={"model": "equidistant", "d": (0.1, 0.01, 0.0, 0.0)})
    with pytest.raises(ImporterError, match="distortion model 'equidistant'.*--rectified"):
        import_rosbag(bag, tmp_path / "drive", progress=False)


def test_timestamps_that_do_not_overlap(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag, odom_offset_s=100.0)  # odometry on another clock
    with pytest.raises(ImporterError, match=r"do not overlap pose timestamps .*images are -100\.\d+ s"):
        import_rosbag(bag, tmp_path / "drive", progress=False)
    assert not (tmp_path / "drive").exists()
    assert not list(tmp_path.glob(".drive.*")), "temporary folder left behind"


def test_not_a_bag(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ImporterError, match="not a ROS 2 bag folder"):
        import_rosbag(tmp_path / "empty", tmp_path / "drive", progress=False)


def test_cli(tmp_path, capsys):
    bag = tmp_path / "bag"
    write_bag(bag, StoragePlugin.MCAP, tf_static=False)
    out = tmp_path / "drive"
    args = ["import", "rosbag", str(bag), "--image-topic", "/camera/image_raw", "--odom-topic", "/odom",
            "--camera-info-topic", "/camera/camera_info", "--out", str(out), "--no-progress"]
    assert main(args) == 1
    assert "error: missing calibration" in capsys.readouterr().err
    assert main(args + ["--base-to-camera=0.3,0,1.2,0,0.12,0"]) == 0
    assert "5 frames (5 with pose)" in capsys.readouterr().out
    expected_camera_checks(read_drive(out, check_images=True).camera)
    assert main(args + ["--base-to-camera=0.3,0,1.2,0,0.12,0"]) == 1
    assert "pass --force" in capsys.readouterr().err
    assert main(args + ["--base-to-camera=0.3,0,1.2,0,0.12,0", "--force", "--image-format", "png"]) == 0
    assert read_drive(out).frame_paths[0] == "images/000000.png"


def test_a_republished_tf_static_replaces_the_earlier_one_whatever_its_stamp():
    """tf2 semantics: a later /tf_static message for a frame overrides it. A driver that re-latches
    a corrected extrinsic with the same (or an older) stamp used to keep the first value."""
    from types import SimpleNamespace as NS

    from train.importers.ros_tf import TfBuffer

    def msg(x, sec):
        return NS(transforms=[NS(header=NS(frame_id="base_link", stamp=NS(sec=sec, nanosec=0)),
                                 child_frame_id="camera_link",
                                 transform=NS(translation=NS(x=x, y=0.0, z=1.2),
                                              rotation=NS(x=0.0, y=0.0, z=0.0, w=1.0)))])

    tf = TfBuffer()
    for x, sec in ((1.0, 5), (2.0, 5), (3.0, 4)):   # same stamp, then an older one
        tf.add(msg(x, sec), static=True, where="/tf_static")
    tf.freeze(0)
    p, _, valid = tf.lookup("base_link", "camera_link", [0, 10 ** 9, 10 ** 10])
    assert valid.all() and np.allclose(p[:, 0], 3.0)
