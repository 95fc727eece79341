"""The on-robot daemon: camera frames in, CAN commands out, through faults.

    cfg = load_config("/etc/tracenet/runtime.toml")
    Daemon(cfg).run()          # until SIGTERM/SIGINT, the end of a file source, or max_frames

Threads: capture (newest frame only), heartbeat (its own fixed rate), CAN receive (intent),
snapshots (optional); the frame loop runs in the caller's thread.

The frame loop runs at the camera rate: it takes each new frame as soon as the capture thread
publishes it and, when none comes, wakes at the frame deadline.  Rules that keep the controller
covered — whatever goes wrong, it always has a fresh command or an explicit stop:
- a processed frame sends the turn command (then the three affordance frames);
- no frame by the deadline (camera lost, unplugged, stalled, only corrupt frames), a frame older
  than the deadline, a frame that cannot be preprocessed, an exception in inference: an explicit
  stop, repeated every frame period while it lasts, and the fault in the heartbeat;
- shutdown (SIGTERM, SIGINT, end of source, any exception) ends with a stop as the last command.
sd_notify: READY=1 after the model is loaded and the first frame processed; WATCHDOG=1 only
after frames processed on time; STATUS= with state and fps once a second.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time

from firmware_bridge.protocol import FAULTS

from .capture import Capture
from .command import Command, select_command, stop_command
from .config import RuntimeConfig, no_frame_deadline_ms
from .sdnotify import Notifier
from .sources import check_drive_rate, source_factory
from .stats import LatencyHistogram, RateMeter


def stderr_log(msg: str):
    print(f"tracenet-runtime: {msg}", file=sys.stderr, flush=True)


class Daemon:
    def __init__(self, cfg: RuntimeConfig, bus=None, notifier: Notifier | None = None, log=stderr_log,
                 max_frames: int | None = None, duration_s: float | None = None, clock=time.monotonic):
        self.cfg, self.bus, self.log, self.clock = cfg, bus, log, clock
        self.notifier = notifier if notifier is not None else Notifier()
        self.max_frames, self.duration_s = max_frames, duration_s
        self.stop_event = threading.Event()
        self.stop_reason = ""
        self.period = 1.0 / cfg.camera.fps
        self.stale_s = cfg.deadline.stale_frame_ms / 1000.0
        # no new frame this long after the newest: cover the controller with a stop
        self.no_frame_s = no_frame_deadline_ms(cfg) / 1000.0
        self.counts = {"processed": 0, "stale": 0, "model_errors": 0, "prep_errors": 0, "fault_stops": 0,
                       "overruns": 0, "deadline_misses": 0, "loop_errors": 0, "superseded": 0}
        self.latency = LatencyHistogram()  # capture -> turn command on the bus
        self.compute = LatencyHistogram()  # preprocess + inference + decode
        self.rate = RateMeter()
        self._last_fault = {}  # fault name -> last time it happened
        self.consecutive_model_errors = 0
        self._model_fault_time = None  # when the model last failed model_errors_to_fault times in a row
        self.last_processed_time = None
        self.ready_sent = False
        self.last_command: Command | None = None
        self.state = "starting"
        self.capture = self.link = self.model = None
        self._frame_log = None
        self._frame_log_buffering = 1 << 16  # bytes (tests: 1, line-buffered)
        self._snapshots = None

    # --- health ---------------------------------------------------------------------------
    def fault(self, name: str, now: float):
        self._last_fault[name] = now

    def health(self, now: float):
        """(state, active fault names) for the heartbeat and STATUS."""
        hold = self.cfg.deadline.fault_hold_s
        # a copy: the frame loop adds a fault's first entry while the heartbeat thread reads
        faults = [f for f, t in list(self._last_fault.items()) if now - t <= hold]
        cap = self.capture
        # "opening" is a fault once the first try failed (camera absent at start), not before
        lost = cap is not None and (cap.state == "lost" or (cap.state == "opening" and cap.counts["open_failures"])
                                    or (cap.last_good_time is not None
                                        and now - cap.last_good_time > self.cfg.camera.lost_after_ms / 1000))
        if lost and "camera_lost" not in faults:
            faults.append("camera_lost")
        if self.link is not None and self.link.error_active(now, hold) and "can_error" not in faults:
            faults.append("can_error")
        faults = [f for f in FAULTS if f in faults]
        model_fault = self._model_fault_time is not None and now - self._model_fault_time <= hold
        if lost or model_fault:
            state = "fault"
        elif self.last_processed_time is None:
            state = "starting"
        elif faults or now - self.last_processed_time > self.no_frame_s:
            state = "degraded"
        else:
            state = "running"
        self.state = state
        return state, faults

    # --- threads --------------------------------------------------------------------------
    def _heartbeat_loop(self):
        period = 1.0 / self.cfg.heartbeat.rate_hz
        next_t = self.clock()
        last_status = 0.0
        while not self.stop_event.is_set():
            now = self.clock()
            try:
                state, faults = self.health(now)
                fps = self.rate.rate(now)
                self.link.send_heartbeat(state, faults, fps)
                if now - last_status >= 1.0:
                    last_status = now
                    self.notifier.status(f"{state}, {fps:.1f} fps, {self.counts['processed']} frames"
                                         + (f", faults: {' '.join(faults)}" if faults else ""))
            except Exception as e:  # noqa: BLE001 - the heartbeat thread must outlive any bug in one beat
                self.log(f"heartbeat: {type(e).__name__}: {e}")
            next_t += period
            if next_t < now:  # fell behind (suspended?): no burst of heartbeats, restart the schedule
                next_t = now + period
            self.stop_event.wait(max(0.0, next_t - self.clock()))

    # --- frame loop -----------------------------------------------------------------------
    def _send_stop(self, reason: str, now: float):
        cmd = stop_command(reason)
        self.link.send_command(cmd)
        self.last_command = cmd
        self.counts["fault_stops"] += 1

    def _process(self, frame, now: float):
        t0 = self.clock()
        try:
            image = self.prep(frame.image)
        except Exception as e:  # noqa: BLE001 - a frame that cannot be cropped/resized is a bad frame
            self.counts["prep_errors"] += 1
            self.fault("stale_frame", now)
            self._send_stop("bad frame", now)
            self.log(f"frame {frame.seq}: preprocessing failed: {e}")
            return
        try:
            affs = self.model.infer(image)
            if not all(math.isfinite(a.probability) and math.isfinite(a.distance_m) for a in affs):
                raise ValueError("the model's outputs are not finite (NaN or infinity)")
        except Exception as e:  # noqa: BLE001 - ONNX Runtime or decode failing on one frame
            self.counts["model_errors"] += 1
            self.consecutive_model_errors += 1
            self.fault("model_error", now)
            if self.consecutive_model_errors >= self.cfg.deadline.model_errors_to_fault:
                self._model_fault_time = now  # held for fault_hold_s, so the heartbeat cannot miss it
            self._send_stop("model error", now)
            if self.consecutive_model_errors in (1, self.cfg.deadline.model_errors_to_fault):
                self.log(f"inference failed ({self.consecutive_model_errors} in a row): "
                         f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            return
        self.consecutive_model_errors = 0
        filtered = self.filter.update(affs, frame.capture_time)
        wanted = self.link.intent(now)
        cmd = select_command(filtered, wanted)
        self.link.send_command(cmd)
        sent = self.clock()
        self.last_command = cmd
        cam = self.prep.camera
        branches = {}
        for a in affs:
            f = filtered[a.direction]
            branches[a.direction] = {"exists": f.exists, "probability": f.probability, "distance_m": f.distance_m,
                                     "bearing_deg": cam.bearing_deg(a.u, a.v)}
        self.link.send_affordances(branches)
        done = self.clock()
        self.compute.add(sent - t0)
        self.latency.add(sent - frame.capture_time)
        self.counts["processed"] += 1
        self.rate.tick(done)
        self.last_processed_time = done
        if done - t0 > self.period:
            self.counts["overruns"] += 1
            self.fault("overrun", done)
        on_time = sent - frame.capture_time <= self.stale_s
        if not self.ready_sent:
            self.ready_sent = True
            self.notifier.ready(f"running, first frame processed in {(sent - t0) * 1e3:.0f} ms")
            self.log(f"ready: first frame processed ({(sent - frame.capture_time) * 1e3:.1f} ms after capture)")
        if on_time:
            self.notifier.watchdog(done)
        if self._frame_log is not None:
            self._log_frame({
                "seq": frame.seq, "index": frame.index, "capture": round(frame.capture_time, 6),
                "sent": round(sent, 6), "counter": self.link.last_turn_counter, "wanted": wanted,
                "command": cmd.direction,
                "drivable": list(cmd.drivable)})
        if self._snapshots is not None:
            self._snapshots.offer(done, image, affs, cmd)

    def _log_frame(self, record: dict):
        """One line of the debug frame log.  The command is already on the bus: a full disk or a
        lost file turns the log off (said once) rather than failing the frame, which would put
        a stop after every command."""
        try:
            self._frame_log.write(json.dumps(record) + "\n")
        except OSError as e:
            self.log(f"frame log {self.cfg.debug.frame_log}: {e.strerror or e}; frame log off")
            self._close_frame_log()

    def _close_frame_log(self):
        log, self._frame_log = self._frame_log, None
        try:
            log.close()
        except OSError:  # its last buffer could not be written: said already, or said now
            self.log(f"frame log {self.cfg.debug.frame_log}: its last lines could not be written")

    def _loop(self):
        cap = self.capture
        last_seq = 0
        wait_s = self.period
        start = self.clock()
        last_stop = -1.0
        while not self.stop_event.is_set():
            if self.max_frames is not None and self.counts["processed"] >= self.max_frames:
                self.stop_reason = f"processed {self.max_frames} frames"
                return
            if self.duration_s is not None and self.clock() - start >= self.duration_s:
                self.stop_reason = f"ran {self.duration_s:g} s"
                return
            if cap.camera is not None:
                self.prep.set_calibration(self.calibration or cap.camera)
            frame = cap.wait_newer(last_seq, wait_s)
            now = self.clock()
            if frame is None:
                if cap.state == "ended":
                    self.stop_reason = cap.error or "source ended"
                    return
                newest = cap.last_good_time if cap.last_good_time is not None else start
                if cap.state in ("lost", "opening") or now - newest >= self.no_frame_s:
                    # nothing usable by the deadline: cover the controller with a stop, every period
                    if now - last_stop >= self.period * 0.9 or self.last_command is None or \
                            self.last_command.direction != "stop":
                        self.counts["deadline_misses"] += 1
                        if cap.state == "ok" and self.last_processed_time is not None:
                            self.fault("stale_frame", now)
                        elif cap.state == "lost":
                            self.fault("camera_lost", now)  # held, so a short outage still shows
                        self._send_stop("camera lost" if cap.state != "ok" else "no fresh frame", now)
                        last_stop = now
                    wait_s = self.period
                else:
                    wait_s = max(0.001, newest + self.no_frame_s - now)  # wake exactly at the deadline
                continue
            if frame.seq > last_seq + 1:
                # frames captured while the last one was processed: the newest wins, the rest are
                # never looked at (a loaded CPU; counted so that a bench can tell it from a loss)
                self.counts["superseded"] += frame.seq - last_seq - 1
            last_seq = frame.seq
            if now - frame.capture_time > self.stale_s:
                self.counts["stale"] += 1
                self.fault("stale_frame", now)
                self._send_stop("stale frame", now)
                last_stop = now
                wait_s = self.period
                continue
            try:
                self._process(frame, now)
            except Exception as e:  # noqa: BLE001 - a bug on one frame: cover it with a stop, keep going
                self.counts["loop_errors"] += 1
                self.fault("model_error", now)
                self._send_stop("internal error", now)
                if self.counts["loop_errors"] <= 3:
                    self.log(f"frame {frame.seq}: {type(e).__name__}: {e}")
            wait_s = max(0.001, frame.capture_time + self.no_frame_s - self.clock())

    # --- life -----------------------------------------------------------------------------
    def _setup_parts(self):
        from .canlink import CanLink
        from .drivelog import read_camera
        from .inference import ModelSession
        from .preprocess import Preprocessor
        from .temporal import TemporalFilter

        cfg = self.cfg
        self.link = CanLink(cfg.can, cfg.debug.candump_log, bus=self.bus, log=self.log, clock=self.clock)
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        self._hb_thread.start()
        m = cfg.model
        try:
            self.model = ModelSession(m.path, m.threads, m.providers, m.sha256,
                                      None if m.threshold < 0 else m.threshold, m.warmup_runs)
        except Exception:
            self.fault("model_error", self.clock())
            self._model_fault_time = float("inf")  # the heartbeat says fault until the process ends
            raise
        layout = self.model.layout
        self.log(f"model {m.path}: {self.model.width}x{self.model.height} {layout.input.layout}, "
                 f"classes {', '.join(layout.classes)}, threshold {self.model.threshold:g}, {m.threads} thread(s)")
        self.calibration = read_camera(cfg.camera.calibration) if cfg.camera.calibration else None
        self.prep = Preprocessor(cfg.camera, self.model.width, self.model.height, self.calibration)
        f = cfg.filter
        self.filter = TemporalFilter(layout.classes, f.k, f.n, f.distance_alpha, f.reset_after_ms / 1000.0)
        if cfg.debug.frame_log:
            self._frame_log = open(cfg.debug.frame_log, "w", buffering=self._frame_log_buffering)
        if cfg.debug.snapshot_dir:
            from .snapshot import SnapshotWriter

            self._snapshots = SnapshotWriter(cfg.debug.snapshot_dir, cfg.debug.snapshot_every_s,
                                             cfg.debug.snapshot_keep, self.log)
        c = cfg.camera
        check_drive_rate(c)
        self.capture = Capture(source_factory(c, self.stop_event), self.stop_event, c.retry_initial_s,
                               c.retry_max_s, self.log).start()

    def request_stop(self, reason: str = "stop requested"):
        if not self.stop_event.is_set():
            self.stop_reason = reason
        self.stop_event.set()
        cap = self.capture
        if cap is not None:
            with cap.cond:
                cap.cond.notify_all()

    def _on_signal(self, signum, _frame):
        self.request_stop(signal.Signals(signum).name)

    def run(self) -> int:
        """Run until stopped; 0 on a normal stop.  A bad model or config raises (one-line message)."""
        handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                handlers[sig] = signal.signal(sig, self._on_signal)
        try:
            self._setup_parts()
            self._loop()
            return 0
        finally:
            self._shutdown()
            for sig, h in handlers.items():
                signal.signal(sig, h)

    def _shutdown(self):
        self.stop_event.set()
        self.notifier.stopping()
        if self.capture is not None:
            self.capture.stop(0.5)
        if hasattr(self, "_hb_thread"):
            self._hb_thread.join(0.5)
        if self.link is not None:
            now = self.clock()
            try:
                state, faults = self.health(now)
                self.link.send_heartbeat(state, faults, 0.0)
            except Exception:  # noqa: BLE001
                pass
            self._send_stop("shutdown", now)  # the last command is always a stop
            self.link.close()
        if self._snapshots is not None:
            self._snapshots.close()
        if self._frame_log is not None:
            self._close_frame_log()
        self.notifier.close()
        self.log(f"stopped ({self.stop_reason or 'error'}): {self.counts['processed']} frames processed")
        if self.cfg.debug.stats_path:
            from .drivelog import atomic_write_text

            atomic_write_text(self.cfg.debug.stats_path, json.dumps(self.stats(), indent=1))

    def stats(self) -> dict:
        cap = self.capture
        return {
            "stop_reason": self.stop_reason,
            "counts": dict(self.counts),
            "camera": {**(cap.counts if cap else {}), "due": cap.due if cap else 0,
                       "missed": cap.missed if cap else 0, "state": cap.state if cap else "none"},
            "latency_capture_to_can": self.latency.summary_ms(),
            "compute": self.compute.summary_ms(),
            "can": dict(self.link.counts) if self.link else {},
            "can_rx": self.link.rx_summary() if self.link else {},
            "last_command": self.last_command.direction if self.last_command else None,
            "notify_errors": self.notifier.errors,
        }
