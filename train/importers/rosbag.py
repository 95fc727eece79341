"""ROS 2 bag -> drive log (`tracenet import rosbag BAG --out DRIVE ...`), via the rosbags library.

Both rosbag2 storage plugins (sqlite3, mcap) are read. Two passes: first the small topics
(camera_info, odometry, tf, tf_static), so that a missing topic or calibration fails within
seconds; then the images, streamed to disk one by one.

Frames of reference
- Poses: nav_msgs/Odometry (pose of child_frame_id in header.frame_id) or tf between two
  frames (--tf-frames WORLD,BASE). The base frame is that child / BASE frame.
- Camera: sensor_msgs/Image's header.frame_id is the camera's *optical* frame (z forward,
  x right, y down; the Image message definition says so). The base -> optical transform comes
  from tf_static and is turned into the drive log's camera *body* frame.
- --base-to-camera x,y,z,roll,pitch,yaw is the camera *body* frame (x forward, y left, z up,
  e.g. a URDF's camera_link) in the base frame: the same numbers as camera.yaml's extrinsics.
- Times: header stamps (default) or the bag's receive times (--time bag), in both cases for
  images and poses alike.
"""
from __future__ import annotations

import re
from contextlib import closing
from pathlib import Path

import numpy as np

from runtime.camera import Camera
from runtime.drivelog import Poses

from .common import (DriveWriter, ImporterError, camera_from_optical, check_out, increasing_mask, matrix_to_quat, note,
                     overlap_mask, parse_floats, seconds, warn_if_not_forward)
from .ros_images import check_encoding, compressed_to_frame, image_to_bgr
from .ros_tf import TfBuffer, frame_name

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"


# --- topics -------------------------------------------------------------------------------
def list_topics(topics: dict) -> str:
    return ", ".join(f"{name} ({typ.split('/')[-1]})" for name, typ in sorted(topics.items())) or "none"


def pick_topic(topics: dict, requested, types, what: str, option: str, required: bool = True):
    """The topic to read for `what`: the one asked for, else the only one of the right type."""
    if requested:
        if requested not in topics:
            raise ImporterError(f"missing topic {requested} ({option}); the bag has: {list_topics(topics)}")
        if topics[requested] not in types:
            raise ImporterError(f"topic {requested} is {topics[requested]}, {option} needs "
                                f"{' or '.join(types)}")
        return requested
    found = sorted(name for name, typ in topics.items() if typ in types)
    if len(found) == 1:
        note(f"using {what} topic {found[0]}")
        return found[0]
    if not found and not required:
        return None
    if not found:
        raise ImporterError(f"no {what} topic ({' or '.join(types)}) in the bag; topics: {list_topics(topics)}")
    raise ImporterError(f"several {what} topics ({', '.join(found)}); choose one with {option}")


def camera_info_for(topics: dict, image_topic: str, requested):
    """CameraInfo next to the image topic (/cam/image_raw -> /cam/camera_info), else the only one."""
    if requested:
        return pick_topic(topics, requested, (CAMERA_INFO,), "camera info", "--camera-info-topic")
    parts = image_topic.rstrip("/").split("/")
    for n in range(len(parts) - 1, 0, -1):
        candidate = "/".join(parts[:n]) + "/camera_info"
        if topics.get(candidate) == CAMERA_INFO:
            note(f"using camera info topic {candidate}")
            return candidate
    return pick_topic(topics, None, (CAMERA_INFO,), "camera info", "--camera-info-topic", required=False)


# --- reading ------------------------------------------------------------------------------
def open_bag(bag):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = Path(bag)
    if bag.is_file() and bag.suffix in (".db3", ".mcap") and (bag.parent / "metadata.yaml").exists():
        bag = bag.parent  # the user pointed at the storage file inside the bag folder
    if not bag.exists():
        raise ImporterError(f"{bag}: no such bag")
    if bag.is_dir() and not (bag / "metadata.yaml").exists():
        raise ImporterError(f"{bag}: not a ROS 2 bag folder (no metadata.yaml)")
    try:
        # Bags from older ROS 2 releases carry no message definitions: fall back to Humble's.
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # noqa: BLE001 - rosbags raises several unrelated types for a bad bag
        raise ImporterError(f"{bag}: cannot read the bag: {e}") from None
    return bag, reader


class Clock:
    """Message time in ns: header stamp (default) or the bag's receive time."""

    def __init__(self, source: str):
        if source not in ("header", "bag"):
            raise ImporterError(f"--time {source}: expected 'header' or 'bag'")
        self.source = source

    def __call__(self, msg, bag_ns: int, topic: str) -> int:
        if self.source == "bag":
            return int(bag_ns)
        stamp = msg.header.stamp
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if ns == 0:
            raise ImporterError(f"{topic}: message with a zero header stamp; pass --time bag to use the "
                                f"bag's receive times instead")
        return ns


def messages(reader, topic_names, progress: bool, desc: str):
    """(topic, bag time ns, deserialized message) for the given topics, with a progress bar."""
    from rosbags.highlevel import AnyReaderError
    from tqdm import tqdm

    conns = [c for c in reader.connections if c.topic in topic_names]
    total = sum(c.msgcount for c in conns)
    if not conns:
        return
    bar = tqdm(total=total, desc=desc, unit="msg", disable=not progress or total < 50)
    try:
        for conn, t, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except AnyReaderError as e:
                raise ImporterError(f"{conn.topic}: message at {t / 1e9:.3f} s does not deserialize: {e}") from None
            bar.update(1)
            yield conn.topic, t, msg
    finally:
        bar.close()


# --- calibration --------------------------------------------------------------------------
def looks_rectified(topic: str) -> bool:
    """image_proc's names: /camera/image_rect, image_rect_color, /stereo/left/rect/image, ...; a
    whole word 'rect' or 'rectified' between '/' and '_', not any 'rect' inside a word
    (/camera/image_corrected is not rectified)."""
    return any(word in ("rect", "rectified") for word in re.split(r"[/_]", topic.lower()))


def intrinsics_from_info(info, width: int, height: int, rectified: bool, topic: str):
    """(K, dist) for images of width x height from a CameraInfo message."""
    if (info.width, info.height) != (width, height) and info.width and info.height:
        raise ImporterError(f"{topic}: camera_info is for {info.width}x{info.height} images, the images are "
                            f"{width}x{height}; pass --intrinsics fx,fy,cx,cy for these images")
    roi = info.roi
    if max(info.binning_x, info.binning_y) > 1 or roi.width or roi.height:
        raise ImporterError(f"{topic}: camera_info uses binning or a region of interest, which is not supported; "
                            f"pass --intrinsics fx,fy,cx,cy for the images as recorded")
    if rectified:
        # image_proc's image_rect shares camera_info with image_raw: the rectified camera is P
        p = np.asarray(info.p, dtype=float).reshape(3, 4)
        if p[0, 0] <= 0:
            raise ImporterError(f"{topic}: camera_info has no projection matrix P for the rectified image")
        return p[:, :3], np.zeros(5)
    k = np.asarray(info.k, dtype=float).reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ImporterError(f"missing calibration: {topic} has an empty camera matrix K (uncalibrated camera); "
                            f"pass --intrinsics fx,fy,cx,cy")
    d = np.asarray(info.d, dtype=float)
    model = str(info.distortion_model)
    if not np.any(d):
        return k, np.zeros(5)
    if model == "plumb_bob" or (model == "rational_polynomial" and not np.any(d[5:])):
        return k, np.pad(d[:5], (0, 5 - len(d[:5])))
    raise ImporterError(f"{topic}: distortion model '{model}' with coefficients {list(np.round(d, 4))} is not "
                        f"plumb_bob; drive logs hold plumb_bob only: import a rectified image topic "
                        f"(image_rect) with --rectified")


def extrinsics(tf: TfBuffer, base: str, camera_frame: str, base_to_camera):
    """(base_R_optical, base_t) from tf_static, or None when --base-to-camera (body frame) is given."""
    if base_to_camera is not None:
        try:
            tf.path(base, camera_frame, static_only=True)
            note(f"note: --base-to-camera overrides tf_static's {base} -> {camera_frame}")
        except ImporterError:
            pass
        return None, np.asarray(base_to_camera[:3], dtype=float), "--base-to-camera"
    if not camera_frame:
        raise ImporterError("missing calibration: the images have no header.frame_id to look up in tf_static; "
                            "pass --base-to-camera x,y,z,roll,pitch,yaw")
    try:
        p, r, _ = tf.lookup(base, camera_frame, [tf.origin_ns], static_only=True)
    except ImporterError as e:
        raise ImporterError(f"missing calibration: {e}; pass --base-to-camera x,y,z,roll,pitch,yaw") from None
    return r[0], p[0], "tf_static"


# --- poses --------------------------------------------------------------------------------
def poses_from_odometry(odom: list, topic: str):
    t = np.array([o[0] for o in odom], dtype=np.int64)
    order = np.argsort(t, kind="stable")
    rows = [odom[i] for i in order]
    t = t[order]
    keep = increasing_mask(t)
    if not keep.all():
        note(f"warning: {topic}: dropped {int((~keep).sum())} poses with repeated or decreasing stamps")
    t, p, q = drop_non_finite(t[keep], np.array([r[1] for r in rows])[keep], np.array([r[2] for r in rows])[keep],
                              topic)
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm - 1) > 1e-2):
        raise ImporterError(f"{topic}: odometry orientation is not a unit quaternion (norm {norm.min():.3f})")
    return t, p, q / norm[:, None]


def drop_non_finite(t, p, q, source: str):
    """Drop poses with a NaN or infinite value (an EKF that is not yet initialised publishes
    them), saying how many and when; the labeller treats the hole as a pose gap."""
    bad = ~(np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1))
    if bad.any():
        note(f"warning: {source}: dropped {int(bad.sum())} poses with NaN or infinite values "
             f"(the first at {t[bad][0] / 1e9:.3f} s)")
    if bad.all():
        raise ImporterError(f"{source}: every pose has NaN or infinite values")
    return t[~bad], p[~bad], q[~bad]


def poses_from_tf(tf: TfBuffer, world: str, base: str):
    t = tf.dynamic_times(world, base)
    p, r, valid = tf.lookup(world, base, t)
    return drop_non_finite(t[valid], p[valid], matrix_to_quat(r[valid]), f"tf {world} -> {base}")


# --- the import ---------------------------------------------------------------------------
def read_small_topics(reader, info_topic, odom_topic, tf_topics, clock, progress):
    """Pass 1: the first CameraInfo, all odometry as (t_ns, xyz, xyzw, frame, child), and tf."""
    info, odom, tf = None, [], TfBuffer()
    wanted = set(tf_topics) | {t for t in (info_topic, odom_topic) if t}
    for topic, bag_ns, msg in messages(reader, wanted, progress, "poses+calibration"):
        if topic == info_topic:
            info = info or msg
        elif topic == odom_topic:
            pos, ori = msg.pose.pose.position, msg.pose.pose.orientation
            odom.append((clock(msg, bag_ns, topic), [pos.x, pos.y, pos.z], [ori.x, ori.y, ori.z, ori.w],
                         frame_name(msg.header.frame_id), frame_name(msg.child_frame_id)))
        else:
            static = topic.rstrip("/").endswith("tf_static")
            tf.add(msg, static, topic, None if static or clock.source == "header" else bag_ns)
    tf.freeze(reader.start_time)
    if info_topic and info is None:
        raise ImporterError(f"missing calibration: {info_topic} has no messages; pass --intrinsics fx,fy,cx,cy")
    return info, odom, tf


def build_poses(odom, odom_topic, tf, tf_frames, base_frame, topics):
    """(pose_ns, p, q, base frame name, description) from odometry or tf."""
    if odom_topic:
        if len(odom) < 2:
            raise ImporterError(f"{odom_topic}: needs at least 2 odometry messages, found {len(odom)}")
        pose_ns, p, q = poses_from_odometry(odom, odom_topic)
        base = frame_name(base_frame or odom[0][4])
        source = f"odometry {odom_topic} ({odom[0][3] or '?'} -> {odom[0][4] or '?'})"
    elif tf_frames:
        if not tf.edges:
            raise ImporterError(f"--tf-frames needs tf messages; the bag has: {list_topics(topics)}")
        pose_ns, p, q = poses_from_tf(tf, *tf_frames)
        base = frame_name(base_frame or tf_frames[1])
        source = f"tf {tf_frames[0]} -> {tf_frames[1]}"
    else:
        raise ImporterError(f"no nav_msgs/Odometry topic in the bag: pass --odom-topic, or --tf-frames "
                            f"WORLD,BASE (tf has: {tf.describe()}); topics: {list_topics(topics)}")
    if len(pose_ns) < 2:
        raise ImporterError(f"{source}: fewer than 2 usable poses")
    return pose_ns, p, q, base, source


def first_image(reader, image_topic: str, compressed: bool):
    """(width, height, frame_id) of the first frame, checking its encoding before the long pass."""
    stream = messages(reader, {image_topic}, False, "")
    first = next(stream, (None, None, None))[2]
    stream.close()
    if first is None:
        raise ImporterError(f"{image_topic}: no messages")
    if compressed:
        width, height = compressed_to_frame(first, image_topic)[2].shape[1::-1]
    else:
        check_encoding(first.encoding, image_topic)
        width, height = int(first.width), int(first.height)
    return width, height, frame_name(first.header.frame_id)


def write_frames(reader, writer: DriveWriter, image_topic, compressed, clock, pose_ns, every, image_format,
                 size, progress):
    """Pass 2: every `every`-th frame inside the pose span, saved; returns (frame_ns, paths)."""
    width, height = size
    frame_ns, paths, seen_ns = [], [], []
    outside = repeated = in_span = 0
    for _, bag_ns, msg in messages(reader, {image_topic}, progress, "images"):
        t = clock(msg, bag_ns, image_topic)
        seen_ns.append(t)
        if not pose_ns[0] <= t <= pose_ns[-1]:
            outside += 1
            continue
        if frame_ns and t - frame_ns[-1] < 1000:  # common.increasing_mask's rule, not floored microseconds
            repeated += 1
            continue
        in_span += 1
        if (in_span - 1) % every:
            continue
        where = f"{image_topic} frame at {t / 1e9:.3f} s"
        stem = f"{len(paths):06d}"
        if compressed:
            data, ext, bgr = compressed_to_frame(msg, where)
            rel = writer.save_bytes(f"{stem}.{ext}", data) if data else writer.save_bgr(stem, bgr, image_format)
        else:
            bgr = image_to_bgr(msg, where)
            rel = writer.save_bgr(stem, bgr, image_format)
        if bgr.shape[:2] != (height, width):
            raise ImporterError(f"{where}: image is {bgr.shape[1]}x{bgr.shape[0]}, the first was {width}x{height}")
        frame_ns.append(t)
        paths.append(rel)
    if not paths:
        overlap_mask(np.sort(np.array(seen_ns, dtype=np.int64)), pose_ns, image_topic)  # raises
        raise ImporterError(f"{image_topic}: no frames left to import")
    if outside:
        note(f"note: left out {outside} frames outside the pose span")
    if repeated:
        note(f"note: left out {repeated} frames with repeated or decreasing stamps")
    return frame_ns, paths


def import_rosbag(bag, out, image_topic=None, camera_info_topic=None, odom_topic=None, tf_frames=None,
                  base_frame=None, base_to_camera=None, intrinsics=None, rectified=None, time_source="header",
                  image_format="jpg", every: int = 1, force: bool = False, progress: bool = True):
    """Import a ROS 2 bag; returns the validated DriveLog.

    base_to_camera / intrinsics / tf_frames accept the CLI's comma-separated text or sequences.
    """
    if odom_topic and tf_frames:
        raise ImporterError("pass either --odom-topic or --tf-frames, not both")
    if image_format not in ("jpg", "png"):
        raise ImporterError(f"--image-format {image_format}: expected jpg or png")
    if every < 1:
        raise ImporterError("--every must be at least 1")
    if isinstance(base_to_camera, str):
        base_to_camera = parse_floats(base_to_camera, 6, "--base-to-camera")
    if isinstance(intrinsics, str):
        intrinsics = parse_floats(intrinsics, 4, "--intrinsics")
    if isinstance(tf_frames, str):
        tf_frames = [frame_name(f) for f in tf_frames.split(",")]
        if len(tf_frames) != 2 or not all(tf_frames):
            raise ImporterError("--tf-frames: expected WORLD,BASE, e.g. --tf-frames odom,base_link")
    clock = Clock(time_source)
    check_out(Path(out), force)  # fail before reading anything

    bag, reader = open_bag(bag)
    with closing(reader):  # opened by open_bag, so not `with reader`
        topics = {name: info.msgtype for name, info in reader.topics.items()}
        image_topic = pick_topic(topics, image_topic, (IMAGE, COMPRESSED), "image", "--image-topic")
        compressed = topics[image_topic] == COMPRESSED
        info_topic = None if intrinsics else camera_info_for(topics, image_topic, camera_info_topic)
        if not intrinsics and not info_topic:
            raise ImporterError(f"missing calibration: no sensor_msgs/CameraInfo topic in the bag; pass "
                                f"--camera-info-topic or --intrinsics fx,fy,cx,cy (topics: {list_topics(topics)})")
        if not tf_frames:
            odom_topic = pick_topic(topics, odom_topic, (ODOMETRY,), "odometry", "--odom-topic", required=False)
        if rectified is None:
            rectified = looks_rectified(image_topic)
            if rectified and info_topic:
                note(f"note: {image_topic} looks rectified: using camera_info's P, no distortion "
                     f"(--no-rectified to use K and D)")
        tf_topics = [n for n, typ in topics.items() if typ == TF]

        info, odom, tf = read_small_topics(reader, info_topic, odom_topic, tf_topics, clock, progress)
        pose_ns, p, q, base, pose_source = build_poses(odom, odom_topic, tf, tf_frames, base_frame, topics)

        width, height, camera_frame = first_image(reader, image_topic, compressed)
        if intrinsics:
            fx, fy, cx, cy = intrinsics
            k, dist = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), np.zeros(5)
        else:
            k, dist = intrinsics_from_info(info, width, height, rectified, info_topic)
        r_opt, t_cam, ext_source = extrinsics(tf, base, camera_frame, base_to_camera)
        if r_opt is None:  # --base-to-camera: already the body frame, as camera.yaml stores it
            camera = Camera(width, height, k, dist, t_cam, base_to_camera[3:])
        else:
            camera = camera_from_optical(width, height, k, dist, r_opt, t_cam)
        warn_if_not_forward(camera, f"{base} -> {camera_frame} ({ext_source})")
        note(f"poses: {len(pose_ns)} from {pose_source}; camera {width}x{height}, extrinsics from {ext_source}")

        with DriveWriter(out, force=force) as writer:
            frame_ns, paths = write_frames(reader, writer, image_topic, compressed, clock, pose_ns, every,
                                           image_format, (width, height), progress)
            origin = int(min(pose_ns[0], frame_ns[0]))
            meta = {
                "name": bag.name,
                "source": "rosbag2",
                "source_path": str(bag.resolve()),
                "image_topic": image_topic,
                "camera_info_topic": info_topic,
                "intrinsics": "--intrinsics" if intrinsics else ("camera_info P (rectified)" if rectified
                                                                 else "camera_info K, D"),
                "poses": pose_source,
                "base_frame": base,
                "camera_frame": camera_frame,
                "extrinsics": ext_source,
                "time_source": time_source,
                "time_origin_unix_ns": origin,
            }
            poses = Poses(seconds(pose_ns, origin), p, q)
            drive = writer.finish(camera, poses, seconds(frame_ns, origin), paths, meta)
    note(f"wrote {drive.root}: {len(paths)} frames, {len(poses)} poses")
    return drive
