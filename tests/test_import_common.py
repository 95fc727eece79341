"""The importers' shared timestamp rule (train/importers/common.py)."""
import numpy as np

from runtime.camera import Camera, yaw_to_quat
from runtime.drivelog import Poses
from train.importers.common import DriveWriter, increasing_mask, seconds


def test_kept_times_stay_distinct_in_the_drive_logs_microseconds():
    """Kept samples are >= 1 µs apart, so after any integer origin and the drive log's rounding
    to microseconds they still strictly increase; repeats and steps back are dropped."""
    t = np.array([999_999_900, 1_000_000_100, 1_000_000_900, 1_000_001_000, 1_000_000_500, 1_000_005_000])
    keep = increasing_mask(t)
    assert keep.tolist() == [True, False, True, False, False, True]
    for origin in (0, 400, 999_999_450, 999_999_900):
        written = [f"{x:.6f}" for x in seconds(t[keep], origin)]
        assert all(float(b) > float(a) for a, b in zip(written, written[1:])), (origin, written)


# kept importer times stay distinct once written in microseconds, ties included (review fix)
def test_samples_1000_ns_apart_on_half_microseconds_print_apart():
    t = np.array([3_077_859_500, 3_077_860_500, 1_500, 2_500], dtype=np.int64)
    for a, b in ((t[0], t[1]), (t[2], t[3])):
        pair = np.array([a, b], dtype=np.int64)
        assert increasing_mask(pair).all()
        written = [f"{x:.6f}" for x in seconds(pair, 0)]
        assert written[0] != written[1], written


def test_random_origins_never_collapse_kept_samples():
    rng = np.random.default_rng(0)
    for _ in range(5000):
        origin = int(rng.integers(0, 10 ** 18))
        a = origin + int(rng.integers(0, 10 ** 10))
        pair = np.array([a, a + 1000], dtype=np.int64)
        written = [f"{x:.6f}" for x in seconds(pair, origin)]
        assert float(written[1]) > float(written[0]), (a - origin, written)


def test_import_of_such_poses_passes_its_own_validation(tmp_path):
    pose_ns = np.array([0, 3_077_859_500, 3_077_860_500, 6_000_000_000], dtype=np.int64)
    keep = increasing_mask(pose_ns)
    n = int(keep.sum())
    cam = Camera(32, 16, [[16, 0, 16], [0, 16, 8], [0, 0, 1]])
    with DriveWriter(tmp_path / "drive") as w:
        rel = w.save_bgr("000000", np.zeros((16, 32, 3), np.uint8), "png")
        poses = Poses(seconds(pose_ns[keep], 0), np.c_[np.arange(n), np.zeros(n), np.zeros(n)].astype(float),
                      yaw_to_quat(np.zeros(n)))
        drive = w.finish(cam, poses, np.array([1.0]), [rel], {"name": "x"})
    assert len(drive.poses) == 4
