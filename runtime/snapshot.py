"""Low-rate debug snapshots: the model's input frame with the predictions drawn, written by a
background thread (JPEG encoding must not delay a frame), at most one per `every_s`, keeping
only the newest `keep` files.

Files are named snapshot-<sequence>-<wall-clock time>.jpg and "newest" is the sequence number,
which goes on from the highest one in the folder across restarts: a robot with no real-time
clock boots in 1970 and steps forward on its first NTP sync, so ordering by the time in a name
(or by mtime) would prune the newest snapshots first."""
from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path

_NAME = re.compile(r"^snapshot-(\d+)-.*\.jpg$")


def _sequence(path: Path):
    m = _NAME.match(path.name)
    return int(m.group(1)) if m else None


def draw(image, affordances, command):
    """A copy of image with the existing directions drawn (runtime.overlay, the project's one way of
    drawing affordances) and the command sent for this frame."""
    import cv2

    from .overlay import draw_affordances

    items = [{"direction": a.direction, "u": a.u, "v": a.v, "distance_m": a.distance_m}
             for a in affordances if a.exists]
    out = draw_affordances(image.copy(), items, "prediction")
    cv2.putText(out, f"command: {command.direction} {command.reason}".strip(), (6, 34), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class SnapshotWriter:
    def __init__(self, folder, every_s=5.0, keep=100, log=print):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.every_s, self.keep, self.log = every_s, keep, log
        self._last = None
        self._pending = None
        self._cond = threading.Condition()
        self._stop = False
        self.written = 0
        self._next = 1 + max((n for n in map(_sequence, self.folder.iterdir()) if n is not None), default=0)
        self._thread = threading.Thread(target=self._run, name="snapshots", daemon=True)
        self._thread.start()

    def offer(self, now: float, image, affordances, command):
        """Hand over a frame if one is due (cheap when not: the copy is made only then)."""
        if self._last is not None and now - self._last < self.every_s:
            return
        self._last = now
        with self._cond:
            self._pending = (image.copy(), list(affordances), command)
            self._cond.notify()

    def _run(self):
        import cv2

        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                if self._pending is None:
                    return
                image, affs, cmd = self._pending
                self._pending = None
            try:
                path = self.folder / f"snapshot-{self._next:08d}-{time.strftime('%Y%m%d-%H%M%S')}.jpg"
                tmp = path.with_name("." + path.name + ".tmp.jpg")
                if cv2.imwrite(str(tmp), draw(image, affs, cmd)):
                    os.replace(tmp, path)
                    self.written += 1
                    self._next += 1
                self._prune()
            except Exception as e:  # noqa: BLE001 - a full disk must not stop the robot
                self.log(f"snapshot failed: {e}")

    def _prune(self):
        numbered = [(n, f) for f in self.folder.glob("snapshot-*.jpg") if (n := _sequence(f)) is not None]
        for _, old in sorted(numbered)[:-self.keep]:
            old.unlink(missing_ok=True)

    def close(self):
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(1.0)
