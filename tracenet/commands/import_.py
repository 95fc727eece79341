"""tracenet import {kitti,rosbag} ...: real recordings -> drive logs (docs/importers.md)."""
import argparse

from tracenet.commands import finite_float

HELP = "import a KITTI raw drive or a ROS 2 bag as a drive log"
DESCRIPTION = ("Import a real recording as a drive log: `tracenet import kitti RAW_DRIVE_DIR --out DRIVE` or "
               "`tracenet import rosbag BAG --out DRIVE ...`. The result is validated before it is moved to --out.")


def _common(p):
    p.add_argument("--out", required=True, metavar="DRIVE", help="drive log folder to write")
    p.add_argument("--force", action="store_true", help="replace an existing drive log at --out")
    p.add_argument("--every", type=int, default=1, metavar="N", help="keep every N-th frame (default 1: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks instead of one-line errors")


def add_arguments(p):
    sub = p.add_subparsers(dest="source", metavar="SOURCE", required=True)

    k = sub.add_parser("kitti", help="a KITTI raw drive folder (e.g. 2011_09_26/2011_09_26_drive_0001_sync)",
                       description="KITTI raw: image_02 + OXTS poses + the date folder's calibration files.")
    k.add_argument("drive_dir", metavar="RAW_DRIVE_DIR", help="KITTI raw drive folder")
    k.add_argument("--camera", type=int, default=2, choices=(2, 3), help="colour camera: 2 left (default), 3 right")
    k.add_argument("--calib-dir", metavar="DIR",
                   help="folder with calib_*.txt (default: the drive folder's parent, then the drive folder)")
    k.add_argument("--imu-height", type=finite_float, default=0.93, metavar="M",
                   help="IMU height above the road; the base frame is this far below the IMU (default 0.93)")
    _common(k)

    r = sub.add_parser("rosbag", help="a ROS 2 bag (sqlite3 or mcap)",
                       description="ROS 2 bag: images + odometry or tf + camera_info + tf_static.")
    r.add_argument("bag", metavar="BAG", help="bag folder (with metadata.yaml)")
    r.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage topic (default: the only one)")
    r.add_argument("--camera-info-topic", help="sensor_msgs/CameraInfo topic (default: next to the image topic)")
    r.add_argument("--odom-topic", help="nav_msgs/Odometry topic for poses (default: the only one)")
    r.add_argument("--tf-frames", metavar="WORLD,BASE", help="take poses from tf instead: BASE in WORLD")
    r.add_argument("--base-frame", help="base frame for the tf_static camera lookup "
                                        "(default: the odometry child frame or BASE)")
    r.add_argument("--base-to-camera", metavar="X,Y,Z,ROLL,PITCH,YAW",
                   help="camera BODY frame (x forward, y left, z up) in the base frame, metres and radians, "
                        "as in camera.yaml; used instead of tf_static. Write --base-to-camera=-0.1,... "
                        "when the first number is negative")
    r.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="pinhole intrinsics instead of camera_info")
    r.add_argument("--rectified", action=argparse.BooleanOptionalAction, default=None,
                   help="the images are rectified: use camera_info's P and no distortion "
                        "(default: on for image_rect topics)")
    r.add_argument("--time", dest="time_source", choices=("header", "bag"), default="header",
                   help="message times: header stamps (default) or the bag's receive times")
    r.add_argument("--image-format", choices=("jpg", "png"), default="jpg",
                   help="how raw images are stored (compressed JPEG/PNG frames are kept as they are)")
    _common(r)


def run(args) -> int:
    progress = not args.no_progress
    if args.source == "kitti":
        from train.importers.kitti import import_kitti

        drive = import_kitti(args.drive_dir, args.out, camera=args.camera, calib_dir=args.calib_dir,
                             imu_height=args.imu_height, every=args.every, force=args.force, progress=progress)
    else:
        from train.importers.rosbag import import_rosbag

        drive = import_rosbag(args.bag, args.out, image_topic=args.image_topic,
                              camera_info_topic=args.camera_info_topic, odom_topic=args.odom_topic,
                              tf_frames=args.tf_frames, base_frame=args.base_frame,
                              base_to_camera=args.base_to_camera, intrinsics=args.intrinsics,
                              rectified=args.rectified, time_source=args.time_source,
                              image_format=args.image_format, every=args.every, force=args.force,
                              progress=progress)
    from runtime.drivelog import summarize

    s = summarize(drive)
    print(f"{s['drive']}: {s['frames']} frames ({s['frames_with_pose']} with pose), {s['duration_s']:.1f} s, "
          f"{s['distance_m']:.1f} m, {s['frame_rate_hz']:.1f} fps, poses at {s['pose_rate_hz']:.1f} Hz")
    return 0
