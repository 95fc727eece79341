"""Frame sources (image folder, drive log, video file, V4L2), pacing, the capture thread's newest-only
hand-over, and the crop/resize/stereo preprocessing with its camera model."""
import glob
import shutil
import threading
import time

import cv2
import numpy as np
import pytest

from runtime.capture import Capture
from runtime.config import CameraConfig
from runtime.preprocess import Preprocessor, make_plan, pinhole, transform_camera
from runtime.sources import (CameraLost, DriveLogSource, ImageFolderSource, Pacer, SourceEnded, V4L2Source,
                             VideoFileSource, source_factory, source_kind)
from tests.model_factory import write_painted_drive


def _folder(root, n, w=64, h=32):
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(root / f"{i:04d}.png"), np.full((h, w, 3), i * 20 % 256, np.uint8))
    return root


def test_kind_guessing(tmp_path):
    drive = write_painted_drive(tmp_path / "d", [{}] * 2, width=64 * 4, height=224)
    assert source_kind("/dev/video0") == "v4l2" and source_kind("0") == "v4l2"
    assert source_kind(str(tmp_path / "x.mp4")) == "video"
    assert source_kind(str(drive)) == "drive"
    assert source_kind(str(_folder(tmp_path / "imgs", 1))) == "images"
    assert source_kind(str(tmp_path / "not-yet-there")) == "images"
    assert source_kind(str(drive), "images") == "images"


def test_image_folder_is_paced_at_fps_and_ends(tmp_path):
    src = ImageFolderSource(_folder(tmp_path / "f", 5), Pacer(threading.Event()), fps=50.0, loop=False)
    times = []
    for i in range(5):
        img, t, idx = src.read()
        assert idx == i and img.shape == (32, 64, 3) and int(img[0, 0, 0]) == i * 20
        times.append(t)
    np.testing.assert_allclose(np.diff(times), 0.02, atol=1e-9)  # capture times are the due times
    assert time.monotonic() - times[0] >= 0.08 - 1e-3  # and reading really waited for them
    with pytest.raises(SourceEnded):
        src.read()


def test_image_folder_frames_come_as_stored_whatever_their_exif_orientation(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    (tmp_path / "f").mkdir()
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees clockwise to display": a phone's tag, not a camera's
    Image.fromarray(np.full((32, 64, 3), 90, np.uint8)).save(tmp_path / "f" / "0000.jpg", exif=exif.tobytes())
    src = ImageFolderSource(tmp_path / "f", Pacer(threading.Event()), fps=50.0, loop=False)
    assert src.read()[0].shape == (32, 64, 3)  # the calibration's size, not (64, 32)


def test_drive_log_paced_at_its_own_timestamps(tmp_path):
    drive = write_painted_drive(tmp_path / "d", [{}] * 4, fps=40.0, width=240, height=224)
    src = DriveLogSource(drive, Pacer(threading.Event()), fps=25.0, loop=True)
    assert src.camera is not None and src.camera.width == 240
    reads = [src.read() for _ in range(6)]
    assert [r[2] for r in reads] == [0, 1, 2, 3, 0, 1]  # loops
    np.testing.assert_allclose(np.diff([r[1] for r in reads]), 0.025, atol=1e-6)


def test_a_drive_log_at_another_rate_is_refused_on_every_open(tmp_path):
    """check_drive_rate at start passes a log that is not there yet; when it appears, recorded at
    40 fps under fps = 25, each open is a lost camera naming the rates (the robot stays stopped)."""
    cfg = CameraConfig(source=str(tmp_path / "d"), kind="drive", fps=25.0)
    open_source = source_factory(cfg, threading.Event())
    with pytest.raises(CameraLost):
        open_source()                     # not there yet
    write_painted_drive(tmp_path / "d", [{}] * 4, fps=40.0, width=240, height=224)
    with pytest.raises(CameraLost, match=r"fps = 25, but the drive log .* plays at its own 40 fps"):
        open_source()
    ok = source_factory(CameraConfig(source=str(tmp_path / "d"), kind="drive", fps=38.0), threading.Event())
    assert ok().n == 4                    # within 10 %


def test_pacing_survives_a_reopen_and_counts_missed_frames(tmp_path):
    folder = _folder(tmp_path / "f", 50)
    pacer = Pacer(threading.Event())
    a = ImageFolderSource(folder, pacer, fps=100.0, loop=False)
    a.read()
    time.sleep(0.1)  # "unplugged" for 10 frame periods
    b = ImageFolderSource(folder, pacer, fps=100.0, loop=False)
    _, t, idx = b.read()
    assert idx >= 9 and pacer.missed == idx - 1  # resumes with the frame due now, not the next in line
    assert time.monotonic() - t < 0.02


def test_missing_sources_are_camera_lost(tmp_path):
    p = Pacer(threading.Event())
    with pytest.raises(CameraLost):
        ImageFolderSource(tmp_path / "none", p, 25, False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraLost, match="no images"):
        ImageFolderSource(tmp_path / "empty", p, 25, False)
    with pytest.raises(CameraLost):
        DriveLogSource(tmp_path / "none", p, 25, False)
    with pytest.raises(CameraLost):
        VideoFileSource(tmp_path / "none.avi", p, 25, False)
    with pytest.raises(CameraLost):
        V4L2Source("/dev/video-tracenet-test-none", 25)


def test_unplugged_mid_read_is_camera_lost(tmp_path):
    folder = _folder(tmp_path / "f", 5)
    src = ImageFolderSource(folder, Pacer(threading.Event()), fps=200.0, loop=False)
    src.read()
    shutil.rmtree(folder)
    with pytest.raises(CameraLost):
        src.read()


def test_corrupt_and_empty_frames_come_back_as_none(tmp_path):
    folder = _folder(tmp_path / "f", 4)
    (folder / "0001.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    (folder / "0002.png").write_bytes(b"")
    # 10 fps: a paced source drops frames that came due while nothing read them, and at 200 fps
    # a loaded machine missed one (the test then read past the end)
    src = ImageFolderSource(folder, Pacer(threading.Event()), fps=10.0, loop=False)
    got = [src.read()[0] for _ in range(4)]
    assert got[0] is not None and got[1] is None and got[2] is None and got[3] is not None


def test_video_file(tmp_path):
    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    assert vw.isOpened()
    for i in range(6):
        vw.write(np.full((48, 64, 3), 40 * i, np.uint8))
    vw.release()
    src = VideoFileSource(path, Pacer(threading.Event()), fps=100.0, loop=False)
    assert src.n == 6
    vals = []
    for _ in range(6):
        img, _, _ = src.read()
        vals.append(int(img[24, 32, 0]))
    assert np.all(np.abs(np.array(vals) - 40 * np.arange(6)) <= 4)  # MJPEG is lossy
    with pytest.raises(SourceEnded):
        src.read()
    src.close()


@pytest.mark.skipif(not glob.glob("/dev/video*"), reason="no V4L2 camera on this machine (/dev/video* absent)")
def test_v4l2_camera_delivers_frames():
    src = V4L2Source(sorted(glob.glob("/dev/video*"))[0], 25)
    img, t, idx = src.read()
    assert img.ndim == 3 and img.shape[2] == 3 and idx == -1
    src.close()


def test_capture_keeps_only_the_newest_frame(tmp_path):
    stop = threading.Event()
    cfg = CameraConfig(source=str(_folder(tmp_path / "f", 40)), fps=200.0)
    cap = Capture(source_factory(cfg, stop), stop, log=lambda m: None).start()
    try:
        first = cap.wait_newer(0, 2.0)
        assert first is not None
        time.sleep(0.1)  # a slow consumer: ~20 frames arrive meanwhile
        newest = cap.wait_newer(first.seq, 1.0)
        assert newest.seq - first.seq >= 5  # it skipped the backlog
        assert newest.capture_time - first.capture_time == pytest.approx((newest.index - first.index) / 200, abs=1e-6)
    finally:
        cap.stop()
    assert not cap._thread.is_alive()


def test_capture_retries_until_the_camera_appears(tmp_path):
    stop = threading.Event()
    folder = tmp_path / "later"
    cfg = CameraConfig(source=str(folder), fps=100.0, retry_initial_s=0.02, retry_max_s=0.05)
    logs = []
    cap = Capture(source_factory(cfg, stop), stop, cfg.retry_initial_s, cfg.retry_max_s, logs.append).start()
    try:
        time.sleep(0.2)
        assert cap.state == "opening" and cap.latest is None and cap.counts["open_failures"] >= 3
        _folder(folder, 20)
        frame = cap.wait_newer(0, 2.0)
        assert frame is not None and cap.state == "ok"
        shutil.move(folder, tmp_path / "gone")  # unplug
        deadline = time.monotonic() + 1.0
        while cap.state != "lost" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cap.state == "lost"
        shutil.move(tmp_path / "gone", folder)  # plug back in
        again = cap.wait_newer(cap.latest.seq, 2.0)
        assert again is not None and cap.state == "ok" and cap.counts["opens"] == 2
    finally:
        cap.stop()
    assert any("camera lost" in m for m in logs) and any("camera back" in m for m in logs)


# --- preprocessing ------------------------------------------------------------------------
def test_frames_off_the_robot_path_are_fed_as_the_robots_default_camera_feeds_them():
    """runtime.preprocess.robot_input (int8 calibration and gate, the teacher) is the daemon's
    Preprocessor under a default [camera]: a same-aspect frame only resized, a frame 0.6 % wider
    than the input trimmed at the sides first (a plain resize would squeeze it)."""
    from runtime.preprocess import resize_to, robot_input

    rng = np.random.default_rng(0)
    same = rng.integers(0, 255, (628, 1256, 3), dtype=np.uint8)
    np.testing.assert_array_equal(robot_input(same, 628, 314), resize_to(same, 628, 314))
    wide = rng.integers(0, 255, (314, 632, 3), dtype=np.uint8)
    got = robot_input(wide, 628, 314)
    np.testing.assert_array_equal(got, Preprocessor(CameraConfig(), 628, 314)(wide))
    np.testing.assert_array_equal(got, wide[:, 2:630])
    assert not np.array_equal(got, resize_to(wide, 628, 314))


def test_stereo_left_half_and_crop_to_aspect():
    cfg = CameraConfig(stereo_side_by_side=True)
    frame = np.zeros((376, 1344, 3), np.uint8)
    frame[:, :672] = 50  # left image
    frame[:, 672:] = 200  # right image
    prep = Preprocessor(cfg, 628, 314)
    out = prep(frame)
    assert out.shape == (314, 628, 3) and int(out.max()) == 50
    plan = prep.plan
    assert plan.w / plan.h == pytest.approx(2.0, abs=0.01) and plan.x0 + plan.w <= 672
    assert plan.y0 + plan.h == 376  # a too-tall image loses its top, never the road at the bottom


def test_explicit_crop_then_stretch():
    cfg = CameraConfig(crop=(10, 20, 300, 100), fit="stretch")
    plan = make_plan(640, 480, cfg, 200, 100)
    assert (plan.x0, plan.y0, plan.w, plan.h) == (10, 20, 300, 100)
    img = np.zeros((480, 640, 3), np.uint8)
    img[20:120, 10:310] = 255
    out = Preprocessor(cfg, 200, 100)(img)
    assert out.shape == (100, 200, 3) and out.min() == 255


def test_camera_follows_the_crop_and_resize():
    cam = pinhole(1280, 720, 90.0)
    cfg = CameraConfig(crop=(320, 0, 960, 720))
    plan = make_plan(1280, 720, cfg, 628, 314)
    cm = transform_camera(cam, 1280, 720, plan)
    # the same scene point maps to the same bearing before and after
    for u, v in [(640.0, 500.0), (400.0, 600.0), (1100.0, 400.0)]:
        uu = (u - plan.x0 + 0.5) * 628 / plan.w - 0.5   # cv2.resize's mapping, pixel centres at integers
        vv = (v - plan.y0 + 0.5) * 314 / plan.h - 0.5
        assert cm.bearing_deg(uu, vv) == pytest.approx(cam.bearing_deg(u, v), abs=1e-6)
    level = pinhole(1280, 720, 90.0)
    level.rpy = np.zeros(3)
    assert level.bearing_deg(-0.5) == pytest.approx(45.0, abs=1e-6)  # left edge of a level 90-degree camera


def test_the_default_pinhole_looks_straight_ahead_through_the_image_centre():
    """Pixel centres are at integers (camera.resized_K, the synthetic campus's camera), so a W-px
    image spans -0.5 .. W - 0.5: its centre column (W - 1) / 2 is the optical axis and the field of
    view is edge to edge.  The principal point at W / 2 put every bearing half a pixel off
    (at 628 px and 90 degrees: 0.09 degrees, nine steps of the CAN signal)."""
    from train.sim.campus import default_camera

    level = pinhole(628, 314, 90.0)
    level.rpy = np.zeros(3)
    assert level.bearing_deg(313.5, 156.5) == pytest.approx(0.0, abs=1e-9)
    assert level.bearing_deg(-0.5) == pytest.approx(45.0, abs=1e-9)      # the left edge, not pixel 0's centre
    assert level.bearing_deg(627.5) == pytest.approx(-45.0, abs=1e-9)
    sim = default_camera(628, 314)
    same = pinhole(628, 314, float(np.degrees(2 * np.arctan(314 / sim.K[0, 0]))))
    np.testing.assert_allclose(same.K, sim.K, atol=1e-9)


@pytest.mark.parametrize("crop, size", [(None, (640, 320)), ((100, 40, 900, 450), (300, 150)),
                                        (None, (1280, 640))])
def test_the_camera_model_points_where_the_resized_image_shows(crop, size):
    """A bright dot at a projected point, pushed through the real crop and cv2 resize, lands
    where the transformed camera projects the same scene point (the half-pixel convention)."""
    cam = pinhole(1280, 640, 90.0)
    cfg = CameraConfig(crop=crop, fit="stretch")
    plan = make_plan(1280, 640, cfg, *size)
    cm = transform_camera(cam, 1280, 640, plan)
    pt = np.array([[8.0, 1.3, 0.4]])          # base frame: ahead, a little left, above ground
    (u, v), = cam.project_base(pt)[0]
    yy, xx = np.mgrid[0:640, 0:1280]
    dot = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0 ** 2))   # sigma 6 px: smooth at half size
    img = np.repeat((dot * 250).astype(np.float32)[:, :, None], 3, axis=2)
    out = Preprocessor(cfg, *size)(img)[:, :, 0].astype(np.float64)
    oy, ox = np.mgrid[0:out.shape[0], 0:out.shape[1]]
    seen = np.array([(ox * out).sum(), (oy * out).sum()]) / out.sum()
    (pu, pv), = cm.project_base(pt)[0]
    assert np.abs(seen - [pu, pv]).max() < 0.05, (seen, (pu, pv))


def test_capture_survives_errors_other_than_a_lost_camera(tmp_path):
    """A PermissionError opening the camera (the service user not yet in its group) and an
    OSError while reading are a lost camera: logged, retried with backoff, recovered; the
    capture thread never dies of them."""
    stop = threading.Event()
    cfg = CameraConfig(source=str(_folder(tmp_path / "f", 20)), fps=100.0, retry_initial_s=0.02, retry_max_s=0.05)
    real = source_factory(cfg, stop)
    calls = {"open": 0}

    def flaky_open():
        calls["open"] += 1
        if calls["open"] <= 2:
            raise PermissionError(13, "Permission denied", str(tmp_path / "f"))
        src = real()
        if calls["open"] == 3:  # the first source that opens breaks on its third read
            reads, read = {"n": 0}, src.read

            def broken_read():
                reads["n"] += 1
                if reads["n"] == 3:
                    raise OSError(5, "Input/output error")
                return read()
            src.read = broken_read
        return src

    logs = []
    cap = Capture(flaky_open, stop, cfg.retry_initial_s, cfg.retry_max_s, logs.append).start()
    try:
        deadline = time.monotonic() + 3.0
        while cap.counts["opens"] < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cap._thread.is_alive() and cap.counts["open_failures"] == 2 and cap.counts["losses"] == 1
        assert cap.counts["opens"] == 2 and cap.wait_newer(cap.latest.seq if cap.latest else 0, 2.0) is not None
        assert cap.state == "ok"
    finally:
        cap.stop()
    assert any("PermissionError" in m for m in logs) and any("OSError" in m and "Input/output" in m for m in logs)


def test_a_source_that_opens_but_never_reads_backs_off(tmp_path):
    """A camera that opens and then fails its first read (a half-unplugged USB device, a drive
    log whose images are gone) is retried with backoff like one that does not open: not
    reopened in a busy loop that takes the inference core and floods the journal."""
    stop = threading.Event()

    class Broken:
        name, camera = "broken", None

        def read(self):
            raise CameraLost("broken: read failed")

        def close(self):
            pass

    logs = []
    cap = Capture(Broken, stop, 0.05, 0.2, logs.append).start()
    try:
        time.sleep(0.5)
    finally:
        cap.stop()
    # waits of 0.05, 0.1, 0.2, 0.2 ...: a handful of opens in 0.5 s, not thousands
    assert cap.state == "lost" and 2 <= cap.counts["opens"] <= 6, cap.counts
    assert not any("camera back" in m for m in logs)  # it opened, but no frame came back
