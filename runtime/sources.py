"""Frame sources through OpenCV: a V4L2 camera, a video file, an image folder, or a drive log.

A source delivers ``(image, capture_time, index)``: an 8-bit BGR image, the time.monotonic()
at which the camera took it, and its index in the source (-1 for a live camera).  File sources
are paced like a camera: frame i is due at a fixed time (i / fps, or a drive log's own
timestamps) after the first one, and the pacing survives a reopen, so a source that was gone
for two seconds resumes with the frame that is due *now* (the frames it missed are counted in
``Pacer.missed``), as a real camera would.

Errors: ``CameraLost`` when the source cannot be opened or read (device unplugged, folder
gone): the capture thread retries with backoff.  ``SourceEnded`` at the end of a file source
that does not loop.  A frame that does not decode or is empty comes back as image None
(counted as corrupt by the capture thread).
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from .errors import TraceNetError
from .files import imread_bgr

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg")


class CameraLost(Exception):
    """The source cannot deliver frames now (it may come back)."""


class SourceEnded(Exception):
    """A file source reached its end (and does not loop)."""


def source_kind(source: str, kind: str = "auto") -> str:
    """Which source a path is: v4l2 | video | images | drive (guessed when kind is auto)."""
    if kind != "auto":
        return kind
    p = Path(source)
    if source.startswith(("/dev/", "v4l2:")) or source.isdigit():
        return "v4l2"
    if p.suffix.lower() in VIDEO_SUFFIXES:
        return "video"
    if (p / "images.txt").exists() or (p / "camera.yaml").exists():
        return "drive"
    if p.is_file():
        return "video"
    return "images"  # a folder (possibly not there yet: a camera absent at start)


class Pacer:
    """The clock of a file source, shared by every reopen: frame g (counting across loops) is due
    at t0 + rel(g).  `missed` counts frames that came due while nothing could read them."""

    def __init__(self, stop: threading.Event, clock=time.monotonic):
        self.stop = stop
        self.clock = clock
        self.t0 = None
        self.next = 0  # global index of the next frame to deliver
        self.missed = 0
        self.due_count = 0  # frames that came due so far (delivered or missed)

    def start(self):
        if self.t0 is None:
            self.t0 = self.clock()

    def wait_until(self, t: float) -> bool:
        """Sleep until clock() >= t; False if stopped first."""
        while not self.stop.is_set():
            left = t - self.clock()
            if left <= 0:
                return True
            self.stop.wait(min(left, 0.05))
        return False


class PacedSource:
    """Base of the file sources: subclasses give n, rel(i) (seconds after frame 0) and load(i)."""

    n = 0

    def __init__(self, pacer: Pacer, period: float, loop: bool):
        self.pacer, self.period, self.loop = pacer, period, loop
        self.camera = None  # a Camera, when the source knows its calibration (drive logs)

    def rel(self, i: int) -> float:
        raise NotImplementedError

    def load(self, i: int):
        raise NotImplementedError

    def _global_rel(self, g: int) -> float:
        cycle, i = divmod(g, self.n)
        span = self.rel(self.n - 1) + self.period  # one loop, with one frame period before the restart
        return cycle * span + self.rel(i)

    def read(self):
        p = self.pacer
        p.start()
        if not self.loop and p.next >= self.n:
            raise SourceEnded(f"{self.name}: end of source ({self.n} frames)")
        # Late (after a reopen, or a slow decode)? Skip to the newest frame already due: a camera
        # does not wait for its reader.
        now = p.clock()
        while (self.loop or p.next + 1 < self.n) and p.t0 + self._global_rel(p.next + 1) <= now:
            p.next += 1
            p.missed += 1
            p.due_count += 1
        due = p.t0 + self._global_rel(p.next)
        if not p.wait_until(due):
            raise SourceEnded(f"{self.name}: stopped")
        g = p.next
        p.next += 1
        p.due_count += 1
        i = g % self.n
        return self.load(i), due, i

    def close(self):
        pass


def _decoded(img):
    """A frame as 3-channel uint8 BGR, or None when it is not one (empty, corrupt, odd type)."""
    if img is None or not isinstance(img, np.ndarray) or img.size == 0 or img.dtype != np.uint8:
        return None
    if img.ndim == 2:
        import cv2

        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        return None
    return img[:, :, :3] if img.shape[2] == 4 else img


def _imread(path: Path):
    import cv2

    if not path.exists():
        raise CameraLost(f"{path}: no longer there")
    try:
        return _decoded(imread_bgr(path))  # EXIF orientation ignored, as in drive logs
    except cv2.error:
        return None


class ImageFolderSource(PacedSource):
    def __init__(self, root, pacer, fps, loop):
        super().__init__(pacer, 1.0 / fps, loop)
        self.root = Path(root)
        self.name = str(self.root)
        if not self.root.is_dir():
            raise CameraLost(f"{self.root}: image folder not there")
        self.files = sorted(p for p in self.root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        self.n = len(self.files)
        if not self.n:
            raise CameraLost(f"{self.root}: no images ({', '.join(IMAGE_SUFFIXES)})")

    def rel(self, i):
        return i * self.period

    def load(self, i):
        return _imread(self.files[i])


def drive_period(drive) -> float | None:
    """A drive log's own frame period in seconds: the median gap, so that a stop in recording
    does not change it (None for a single frame)."""
    return float(np.median(np.diff(drive.frame_times))) if len(drive) > 1 else None


class DriveLogSource(PacedSource):
    """A drive log's frames at its own timestamps (runtime.drivelog.read_drive)."""

    def __init__(self, root, pacer, fps, loop):
        from .drivelog import read_drive

        try:
            self.drive = read_drive(root)
        except (TraceNetError, OSError) as e:
            raise CameraLost(str(e)) from None
        super().__init__(pacer, drive_period(self.drive) or 1.0 / fps, loop)
        self.name = str(root)
        self.n = len(self.drive)
        self.camera = self.drive.camera
        self._t = self.drive.frame_times - self.drive.frame_times[0]

    def rel(self, i):
        return float(self._t[i])

    def load(self, i):
        return _imread(self.drive.image_path(i))


class VideoFileSource(PacedSource):
    """A video file, paced at the configured camera rate (its own rate is often wrong)."""

    def __init__(self, path, pacer, fps, loop):
        import cv2

        super().__init__(pacer, 1.0 / fps, loop)
        self.name = str(path)
        if not Path(path).is_file():
            raise CameraLost(f"{path}: video file not there")
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise CameraLost(f"{path}: OpenCV cannot open this video")
        self.n = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if self.n <= 0:
            self.cap.release()
            raise CameraLost(f"{path}: video has no frames")
        self.pos = 0

    def rel(self, i):
        return i * self.period

    def load(self, i):
        import cv2

        if i != self.pos:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self.cap.read()
        self.pos = i + 1
        return _decoded(img) if ok else None

    def close(self):
        self.cap.release()


class V4L2Source:
    """A live camera.  The driver keeps one buffer, so a read returns a fresh frame."""

    period = None

    def __init__(self, device, fps, width=0, height=0):
        import cv2

        self.name = device
        dev = device[5:] if device.startswith("v4l2:") else device
        dev = int(dev) if dev.isdigit() else dev
        if isinstance(dev, str) and not Path(dev).exists():
            raise CameraLost(f"{dev}: no such camera device")
        self.cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
        if not self.cap.isOpened():
            raise CameraLost(f"{device}: cannot open the camera (busy, or not a capture device?)")
        self.cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        # a camera that stops without an error must not block a read for OpenCV's default 10 s
        self.cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 1000)
        self.cap.set(cv2.CAP_PROP_FPS, fps)
        if width and height:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.camera = None

    def read(self):
        ok, img = self.cap.read()
        t = time.monotonic()
        if not ok:
            raise CameraLost(f"{self.name}: read failed (unplugged?)")
        return _decoded(img), t, -1

    def close(self):
        self.cap.release()


# How far a drive log's own frame rate may be from [camera] fps.  The daemon's frame deadlines
# (no-frame stop, lost_after_ms, the filter's reset) follow [camera] fps, but a drive log plays
# at its own timestamps: a 10 fps log under fps = 25 would have the daemon send a stop and say
# camera lost between every two frames.
DRIVE_RATE_TOLERANCE = 0.10


def drive_rate_error(drive, fps: float, source) -> str | None:
    """Why a drive log cannot be played under [camera] fps (recorded more than
    DRIVE_RATE_TOLERANCE away from it), or None."""
    period = drive_period(drive)
    if period is None:
        return None
    own = 1.0 / period if period > 0 else float("inf")
    if abs(own - fps) <= DRIVE_RATE_TOLERANCE * fps:
        return None
    return (f"[camera] fps = {fps:g}, but the drive log {source} plays at its own {own:.3g} fps (median "
            f"frame period {period * 1000:.0f} ms): set [camera] fps = {own:.3g} so the daemon's frame "
            "deadlines fit the replay")


def check_drive_rate(cfg) -> None:
    """Refuse (ConfigError) a drive-log source recorded at another rate than [camera] fps.  A log
    that cannot be read now (or is not there yet) passes here: the capture thread checks it
    again on every open (source_factory) and keeps the robot stopped while it fails."""
    from .config import ConfigError
    from .drivelog import read_drive

    if source_kind(cfg.source, cfg.kind) != "drive":
        return
    try:
        drive = read_drive(cfg.source)
    except (TraceNetError, OSError):
        return
    err = drive_rate_error(drive, cfg.fps, cfg.source)
    if err:
        raise ConfigError(err)


def source_factory(cfg, stop: threading.Event):
    """A function that opens the configured source (CameraConfig) anew on each call, sharing one
    Pacer so the timeline of a file source survives reopening."""
    pacer = Pacer(stop)

    def open_source():
        kind = source_kind(cfg.source, cfg.kind)
        if kind == "v4l2":
            return V4L2Source(cfg.source, cfg.fps, cfg.width, cfg.height)
        cls = {"video": VideoFileSource, "images": ImageFolderSource, "drive": DriveLogSource}[kind]
        src = cls(cfg.source, pacer, cfg.fps, cfg.loop)
        # a drive log that appeared, or became readable, after start (check_drive_rate passed it)
        err = drive_rate_error(src.drive, cfg.fps, cfg.source) if kind == "drive" else None
        if err:
            raise CameraLost(err)
        return src

    open_source.pacer = pacer
    return open_source
