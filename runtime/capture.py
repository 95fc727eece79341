"""The capture thread: opens the source (retrying with backoff), reads frames as they come, and
keeps only the newest one, so the frame loop never works through a backlog.

Each published Frame keeps its capture time.  The loop waits with `wait_newer`, which also
wakes on a change of state (lost, ended), so a fault reaches the loop at once rather than at
its next deadline.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from .sources import CameraLost, SourceEnded


@dataclass(frozen=True)
class Frame:
    image: np.ndarray
    capture_time: float  # time.monotonic() when the camera took it
    seq: int  # 1, 2, ... in the order the capture thread published them
    index: int  # index in the source (drive-log frame), -1 for a live camera


class Capture:
    def __init__(self, open_source, stop_event: threading.Event, retry_initial_s=0.1, retry_max_s=2.0, log=print):
        self.open_source = open_source  # see sources.source_factory; shares stop_event with it
        self.stop_event = stop_event
        self.retry_initial_s, self.retry_max_s = retry_initial_s, retry_max_s
        self.log = log
        self.cond = threading.Condition()
        self.latest: Frame | None = None
        self.state = "opening"  # opening | ok | lost | ended
        self.error = ""
        self.camera = None  # the source's own calibration, if it has one
        self.counts = {"published": 0, "corrupt": 0, "opens": 0, "open_failures": 0, "losses": 0}
        self.last_good_time = None  # capture time of the newest good frame
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    # --- thread ---------------------------------------------------------------------------
    def start(self):
        self._thread.start()
        return self

    def stop(self, timeout=0.5):
        self.stop_event.set()
        with self.cond:
            self.cond.notify_all()
        self._thread.join(timeout)

    def _set_state(self, state, error=""):
        with self.cond:
            changed = state != self.state
            self.state, self.error = state, error
            self.cond.notify_all()
        if changed and state in ("lost", "ended"):
            self.log(f"camera {state}: {error}")

    def _run(self):
        backoff = self.retry_initial_s
        while not self.stop_event.is_set():
            try:
                src = self.open_source()
            except Exception as e:  # noqa: BLE001 - CameraLost, or e.g. PermissionError: retry, never die
                e = e if isinstance(e, CameraLost) else CameraLost(f"{type(e).__name__}: {e}")
                self.counts["open_failures"] += 1
                self._set_state("lost" if self.counts["opens"] or self.state == "lost" else "opening", str(e))
                if self.state == "opening" and self.counts["open_failures"] == 1:
                    self.log(f"camera not available yet: {e}")
                self.stop_event.wait(backoff)
                backoff = min(backoff * 2, self.retry_max_s)
                continue
            self.counts["opens"] += 1
            self.camera = getattr(src, "camera", None)
            published = self.counts["published"]
            try:
                self._read_loop(src)
                backoff = self.retry_initial_s
            except SourceEnded as e:
                self._set_state("ended", str(e))
                return
            except Exception as e:  # noqa: BLE001 - CameraLost, or any read error: reopen
                e = e if isinstance(e, CameraLost) else CameraLost(f"{type(e).__name__}: {e}")
                self.counts["losses"] += 1
                self._set_state("lost", str(e))
                if self.counts["published"] > published:
                    backoff = self.retry_initial_s  # it was working: reopen at once, then back off
                else:  # it opens but gives no frame: back off as for a failed open, not a busy loop
                    self.stop_event.wait(backoff)
                    backoff = min(backoff * 2, self.retry_max_s)
            finally:
                try:
                    src.close()
                except Exception:  # noqa: BLE001 - a broken device must not kill the thread
                    pass

    def _read_loop(self, src):
        while not self.stop_event.is_set():
            image, t, index = src.read()
            if image is None:
                self.counts["corrupt"] += 1
                continue
            with self.cond:
                back = self.state == "lost"  # back when frames come again, not when it reopens
                self.counts["published"] += 1
                self.latest = Frame(image, t, self.counts["published"], index)
                self.last_good_time = t
                self.state, self.error = "ok", ""
                self.cond.notify_all()
            if back:
                self.log(f"camera back: {src.name}")

    # --- consumer side --------------------------------------------------------------------
    def wait_newer(self, seq: int, timeout: float):
        """The newest frame with a seq above `seq`, waiting up to timeout; None if none came (or
        the state changed: see .state)."""
        deadline = time.monotonic() + max(0.0, timeout)
        with self.cond:
            state = self.state
            while not (self.latest is not None and self.latest.seq > seq):
                left = deadline - time.monotonic()
                if left <= 0 or self.state != state or self.stop_event.is_set():
                    return None
                self.cond.wait(left)
            return self.latest

    @property
    def missed(self) -> int:
        pacer = getattr(self.open_source, "pacer", None)
        return pacer.missed if pacer else 0

    @property
    def due(self) -> int:
        """Frames the camera produced so far (file sources: due by the clock); live: published."""
        pacer = getattr(self.open_source, "pacer", None)
        return pacer.due_count if pacer and pacer.t0 is not None else self.counts["published"]
