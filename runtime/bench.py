"""The bench: the daemon as its own process, as systemd runs it, on a drive log's frames at the
camera rate, with the simulated drive controller in another process and a CAN bus between them
(firmware_bridge's loopback python-can-remote bridge on 127.0.0.1; no vcan needed).

Measured: frames processed and dropped, fps, latency from capture to the turn command on the
bus (the daemon's own clock) and to its arrival at the controller, the commanded direction
against the drive's truth (the selection rule applied to truth.jsonl's drivable directions and
the intent the daemon had), CPU % and RSS of the daemon process; then the camera is pulled for a
while (the drive folder disappears, as a USB camera would) and the bench shows the stop arriving
at the controller, and the recovery; finally SIGTERM, with the time to exit and the last command.

All processes share CLOCK_MONOTONIC, so times from their logs compare directly.
"""
from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import TraceNetError

# A route for the generated drive: (frames at 25 fps, drivable directions).
ROUTE = [(75, ("straight",)), (50, ("straight", "left")), (50, ("straight", "right")), (50, ("left", "right")),
         (25, ("right",)), (25, ()), (50, ("straight",))]
SPOTS = {"straight": (314, 100), "left": (100, 200), "right": (528, 200)}  # at 628x314


@dataclass
class BenchOptions:
    out: Path
    model: Path | None = None  # None: the tiny test model (tests/model_factory.py, needs onnx)
    drive: Path | None = None  # None: a generated drive the tiny model can read (colour-coded directions)
    seconds: float = 20.0  # how long the daemon runs after READY=1
    pull_at: float | None = None  # seconds after READY to pull the camera (None: half-way; < 0: never)
    pull_for: float = 2.0
    threads: int = 1
    heavy: bool = False  # the tiny model with a realistic compute load (~0.5 GMAC at 628x314)
    intents: str = "straight:2.3,left:2.9,right:3.1"  # the controller's intent schedule
    sample_s: float = 0.5  # CPU / RSS sampling period
    extra_config: dict = field(default_factory=dict)


def _log(msg):
    print(f"bench: {msg}", flush=True)


# --- inputs -------------------------------------------------------------------------------
INSTEAD = {"model": "--model MODEL.onnx (from `tracenet export`)", "drive": "--drive DRIVE (a drive log)"}


def _model_factory(needed: str):
    """tests.model_factory (the tiny model, the painted drive), found from the source tree; where
    it is not there (an install without tests/), the error says which option to pass instead."""
    try:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from tests import model_factory
    except ImportError as e:
        raise TraceNetError(f"no --{needed} given and the built-in test {needed} cannot be made here ({e}); "
                            f"pass {INSTEAD[needed]}") from None
    return model_factory


def tiny_model(path: Path, heavy: bool) -> Path:
    return _model_factory("model").save_model(path, heavy=heavy)


def generated_drive(root: Path, width=628, height=314) -> Path:
    write_painted_drive = _model_factory("drive").write_painted_drive
    scale_u, scale_v = width / 628, height / 314
    frames = []
    for n, dirs in ROUTE:
        spots = {d: (SPOTS[d][0] * scale_u, SPOTS[d][1] * scale_v) for d in dirs}
        frames += [spots] * n
    return write_painted_drive(root, frames, fps=25.0, width=width, height=height, ext="jpg")


def expected_command(drivable, wanted) -> str:
    """The selection rule (runtime.command) on a set of drivable directions."""
    if wanted == "stop":
        return "stop"
    for choice in (wanted, "straight"):
        if choice in drivable:
            return choice
    return "stop"


# --- process helpers ----------------------------------------------------------------------
class NotifyListener:
    """A systemd-style notify socket: records (time, message) of every datagram."""

    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="tn-bench-")  # AF_UNIX paths must stay short
        self.path = os.path.join(self.dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode(errors="replace")))

    def wait_for(self, text, timeout, proc=None):
        """The time `text` arrived, or None after `timeout` s or as soon as `proc` has exited."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in list(self.messages):
                if text in m.split("\n"):
                    return t
            if proc is not None and proc.poll() is not None:
                return None
            time.sleep(0.01)
        return None

    def close(self):
        self._stop.set()
        self._thread.join(1)
        self.sock.close()
        for p in (self.path,):
            if os.path.exists(p):
                os.unlink(p)
        os.rmdir(self.dir)


class ProcSampler:
    """CPU time and RSS of one process from /proc, every `period` seconds."""

    def __init__(self, pid, period=0.5):
        self.pid, self.period = pid, period
        self.tick = os.sysconf("SC_CLK_TCK")
        self.samples = []  # (time, cpu seconds, rss MB)
        self.hwm_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def read(self):
        with open(f"/proc/{self.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / self.tick  # utime + stime
        rss = hwm = 0.0
        with open(f"/proc/{self.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / 1024
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1]) / 1024
        return cpu, rss, hwm

    def _run(self):
        while not self._stop.is_set():
            try:
                cpu, rss, hwm = self.read()
            except (OSError, IndexError, ValueError):
                return  # the process is gone
            self.samples.append((time.monotonic(), cpu, rss))
            self.hwm_mb = max(self.hwm_mb, hwm)
            self._stop.wait(self.period)

    def cpu_percent(self, t0, t1):
        s = [x for x in self.samples if t0 <= x[0] <= t1]
        if len(s) < 2:
            return float("nan")
        return 100.0 * (s[-1][1] - s[0][1]) / (s[-1][0] - s[0][0])

    def close(self):
        self._stop.set()
        self._thread.join(1)


SIGTERM_EXIT_S = 10.0      # the daemon's exit after SIGTERM: past the unit's TimeoutStopSec (3 s), so a slow exit is timed, not cut
CONTROLLER_START_S = 60.0  # the controller process's "ready" (imports and bus open: ~1 s)


def _read_jsonl(path):
    p = Path(path)
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()] if p.exists() else []


def _stop_process(proc, sig=signal.SIGTERM, timeout=5.0):
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# --- the run ------------------------------------------------------------------------------
def run_bench(opts: BenchOptions) -> dict:
    from firmware_bridge.remote import spawn_loopback_bridge

    from .config import parse_config, to_toml
    from .drivelog import atomic_write_text, read_drive
    from .sources import drive_period

    out = Path(opts.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    model = Path(opts.model).resolve() if opts.model else tiny_model(out / "model.onnx", opts.heavy)
    drive_root = Path(opts.drive).resolve() if opts.drive else None
    if drive_root is None:
        drive_root = out / "drive"
        if not (drive_root / "images.txt").exists():
            _log("writing the generated drive ...")
            generated_drive(drive_root)
    drive = read_drive(drive_root)
    period = drive_period(drive)  # the daemon's [camera] fps must be the drive's own (check_drive_rate)
    fps = 1.0 / period if period else 25.0
    camera = out / "camera"  # the daemon's camera: a link that the bench pulls and plugs back
    if camera.is_symlink() or camera.exists():
        camera.unlink()
    pulled = out / "camera.pulled"
    if pulled.is_symlink():
        pulled.unlink()
    camera.symlink_to(drive_root, target_is_directory=True)
    for name in ("frames.jsonl", "controller.jsonl", "stats.json"):
        (out / name).unlink(missing_ok=True)

    procs = []
    notify = NotifyListener()
    previous_term = _sigterm_unwinds()
    try:
        bridge, url = spawn_loopback_bridge()
        procs.append(bridge)
        _log(f"CAN bridge {url} (loopback only)")
        # its log goes to a file, not a pipe: a pipe nobody reads during the run fills (64 KiB)
        # and then blocks the controller on its next log line
        ctl_log = open(out / "controller-stderr.log", "w")
        ctl = subprocess.Popen([sys.executable, "-m", "runtime.bench_controller", "--channel", url, "--out",
                                str(out / "controller.jsonl"), "--intents", opts.intents],
                               stdout=subprocess.PIPE, stderr=ctl_log, text=True,
                               cwd=str(Path(__file__).resolve().parents[1]))
        ctl_log.close()  # the child has its own copy
        procs.append(ctl)
        # the controller says "ready" once its bus is open; one that hangs must not hang the bench
        if not (select.select([ctl.stdout], [], [], CONTROLLER_START_S)[0] and ctl.stdout.readline().strip() == "ready"):
            _stop_process(ctl)
            raise TraceNetError(f"the controller process did not start within {CONTROLLER_START_S:g} s: "
                                f"{(out / 'controller-stderr.log').read_text(errors='replace')[-500:]}")
        cfg_data = {"model": {"path": str(model), "threads": opts.threads},
                    "camera": {"source": str(camera), "kind": "drive", "fps": float(round(fps, 3)), "loop": True,
                               "retry_initial_s": 0.05, "retry_max_s": 0.5},
                    "can": {"interface": "remote", "channel": url},
                    "debug": {"frame_log": str(out / "frames.jsonl"), "stats_path": str(out / "stats.json")}}
        for k, v in opts.extra_config.items():
            cfg_data.setdefault(k, {}).update(v)
        cfg = parse_config(cfg_data, str(out / "runtime.toml"))
        atomic_write_text(out / "runtime.toml", to_toml(cfg))
        env = {**os.environ, "NOTIFY_SOCKET": notify.path, "WATCHDOG_USEC": "5000000",
               "OMP_NUM_THREADS": str(opts.threads)}
        daemon_log = open(out / "daemon.log", "w")
        t_start = time.monotonic()
        daemon = subprocess.Popen([sys.executable, "-m", "tracenet.cli", "run", "--config", str(out / "runtime.toml")],
                                  env=env, stdout=daemon_log, stderr=subprocess.STDOUT,
                                  cwd=str(Path(__file__).resolve().parents[1]))
        procs.append(daemon)
        sampler = ProcSampler(daemon.pid, opts.sample_s)
        t_ready = notify.wait_for("READY=1", 120, daemon)
        if t_ready is None and daemon.poll() is not None:  # it failed at start: say why, now
            daemon_log.flush()
            lines = (out / "daemon.log").read_text(errors="replace").strip().splitlines()
            why = next((ln for ln in reversed(lines) if ln.startswith("error: ")), lines[-1] if lines else "no output")
            raise TraceNetError(f"the daemon exited before READY=1 (status {daemon.returncode}): "
                                f"{why.removeprefix('error: ')}; see {out / 'daemon.log'}")
        if t_ready is None:
            raise TraceNetError(f"the daemon did not report READY=1 in 120 s; see {out / 'daemon.log'}")
        _log(f"daemon ready after {t_ready - t_start:.2f} s; running {opts.seconds:g} s at {fps:.1f} fps")
        pull_at = opts.seconds / 2 if opts.pull_at is None else opts.pull_at
        t_pull = t_back = None
        if pull_at >= 0:
            _wait_until(t_ready + pull_at, daemon)
            os.rename(camera, pulled)
            t_pull = time.monotonic()
            _log(f"camera pulled at {t_pull - t_ready:.2f} s")
            _wait_until(t_pull + opts.pull_for, daemon)
            os.rename(pulled, camera)
            t_back = time.monotonic()
            _log(f"camera back at {t_back - t_ready:.2f} s")
        _wait_until(t_ready + opts.seconds, daemon)
        if daemon.poll() is not None:
            raise TraceNetError(f"the daemon exited early (status {daemon.returncode}); see {out / 'daemon.log'}")
        cpu_window = (t_ready + 1.0, (t_pull or time.monotonic()) - 0.05)
        cpu = sampler.cpu_percent(*cpu_window)
        cpu_all = sampler.cpu_percent(t_ready, time.monotonic())
        t_term = time.monotonic()
        daemon.send_signal(signal.SIGTERM)
        try:
            rc = daemon.wait(SIGTERM_EXIT_S)
        except subprocess.TimeoutExpired:  # a finding of the bench, not a crash of it
            raise TraceNetError(f"the daemon did not exit within {SIGTERM_EXIT_S:g} s of SIGTERM (systemd would "
                                f"kill it); see {out / 'daemon.log'}") from None
        t_exit = time.monotonic()
        sampler.close()
        daemon_log.close()
        time.sleep(0.3)  # the last frames reach the controller
        _stop_process(ctl)
        ctl_summary = ctl.stdout.read().strip().splitlines()
    finally:
        for p in reversed(procs):
            _stop_process(p)
        notify.close()
        if pulled.is_symlink() and not camera.exists():
            os.rename(pulled, camera)
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)

    result = analyse(out, drive, fps, t_ready, t_pull, t_back, t_term, t_exit, rc, sampler, cpu, cpu_all,
                     notify.messages)
    result["controller"] = json.loads(ctl_summary[-1]) if ctl_summary else {}
    result["model"] = str(model)
    result["drive"] = str(drive_root)
    result["threads"] = opts.threads
    atomic_write_text(out / "bench.json", json.dumps(result, indent=1))
    atomic_write_text(out / "bench.md", report_markdown(result))
    return result


class BenchTerminated(TraceNetError):
    """The bench itself got SIGTERM."""


def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the clean-up short
    raise BenchTerminated("stopped by SIGTERM (the daemon, the controller and the bridge were stopped)")


def _sigterm_unwinds():
    """SIGTERM raises, so that run_bench's finally stops the three processes: Python's default
    action ends the bench at once and leaves them running (the daemon sending commands for ever).
    Returns the previous handler, or None off the main thread (where none can be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _on_sigterm)


def _wait_until(t, proc):
    while time.monotonic() < t and proc.poll() is None:
        time.sleep(min(0.05, max(0.0, t - time.monotonic())))


# --- analysis -----------------------------------------------------------------------------
def _q(values, q):
    return float(np.quantile(values, q)) if len(values) else float("nan")


def drive_timeline(drive, fps):
    """(rel, span) of the looping drive as the daemon's source plays it (sources.PacedSource):
    each frame's seconds after frame 0 at the drive's own timestamps, and one pass's length
    (the last frame plus one frame period before the restart)."""
    from .sources import drive_period

    rel = np.asarray(drive.frame_times, float) - drive.frame_times[0]
    return rel, float(rel[-1] + (drive_period(drive) or 1.0 / fps))


def frames_between(a, b, rel, span) -> int:
    """Frames of a looping drive (rel, span: drive_timeline) that came due between processed
    frames a and b and were not processed.  The index step says it within one pass; the capture
    times, against the drive's own timeline (a pause in the recording is no drop), say how many
    whole passes a long stall spanned (the index alone wraps them away)."""
    n = len(rel)
    step = (b["index"] - a["index"]) % n
    expected = (rel[b["index"]] - rel[a["index"]]) % span       # seconds from a to b within one pass
    passes = max(0, round((b["capture"] - a["capture"] - expected) / span))
    return max(0, step + passes * n - 1)


def analyse(out, drive, fps, t_ready, t_pull, t_back, t_term, t_exit, rc, sampler, cpu, cpu_all, notify_msgs):
    frames = _read_jsonl(out / "frames.jsonl")
    events = _read_jsonl(out / "controller.jsonl")
    stats = json.loads((out / "stats.json").read_text()) if (out / "stats.json").exists() else {}
    turns = [e for e in events if "turn" in e]
    fault_window = (t_pull, t_back + 1.0) if t_pull is not None else None

    def in_fault(t):
        return fault_window is not None and fault_window[0] - 0.05 <= t <= fault_window[1]

    steady = [f for f in frames if f["capture"] >= t_ready + 1.0 and not in_fault(f["capture"]) and f["sent"] <= t_term]
    # dropped: frames of the drive that came due between two processed frames and were not processed
    rel, span = drive_timeline(drive, fps)
    dropped = 0
    for a, b in zip(steady, steady[1:]):
        # only the gap across the pull is not a drop; a stall in steady state is, however long
        if t_pull is not None and a["capture"] < t_pull <= b["capture"]:
            continue
        dropped += frames_between(a, b, rel, span)
    # fps over the steady windows (before the pull, and from 1 s after the camera came back)
    windows = [[f for f in steady if t_pull is None or f["capture"] < t_pull],
               [f for f in steady if t_pull is not None and f["capture"] > t_pull]]
    intervals = sum(len(w) - 1 for w in windows if len(w) > 1)
    span = sum(w[-1]["capture"] - w[0]["capture"] for w in windows if len(w) > 1)
    steady_fps = intervals / span if span > 0 else float("nan")

    # latency: capture -> sent (daemon) and capture -> arrival at the controller (same counter, soon after)
    by_counter = {}
    for e in turns:
        by_counter.setdefault(e["counter"], []).append(e["t"])
    lat_bus, lat_ctl = [], []
    for f in steady:
        lat_bus.append(f["sent"] - f["capture"])
        # ("sent" is read after bus.send returns; the controller may already have the frame by then)
        arrivals = [t for t in by_counter.get(f["counter"], []) if f["sent"] - 0.02 <= t <= f["sent"] + 0.5]
        if arrivals:
            lat_ctl.append(arrivals[0] - f["capture"])

    # commanded direction vs the truth of the drive
    truth_ok = truth_n = settled_ok = settled_n = 0
    k_settle = 5
    if drive.truth is not None:
        sets = [frozenset(a["direction"] for a in row["affordances"] if a.get("visible", True)) for row in drive.truth]
        for i, f in enumerate(frames):
            if f["sent"] > t_term:
                continue
            want = expected_command(sets[f["index"]], f["wanted"])
            ok = want == f["command"]
            truth_n += 1
            truth_ok += ok
            # settled: the truth has not changed for k frames and the filter has seen them (no gap)
            recent = [sets[(f["index"] - j) % len(rel)] for j in range(k_settle)]
            seen = frames[max(0, i - k_settle + 1): i + 1]
            # (no frame of the drive skipped between them; a fixed 0.3 s window never held 5 frames
            # of a 10 fps drive, so the campus bench reported no settled frame at all)
            warm = len(seen) == k_settle and all(frames_between(a, b, rel, span) == 0 for a, b in zip(seen, seen[1:]))
            if warm and all(s == recent[0] for s in recent):
                settled_n += 1
                settled_ok += ok

    fault = {}
    if t_pull is not None:
        # the fault's own stop: the first turn command after the pull that no processed frame sent
        sent_by_counter = {}
        for fr in frames:
            sent_by_counter.setdefault(fr["counter"], []).append(fr["sent"])

        def from_frame(e):
            return any(s0 - 0.02 <= e["t"] <= s0 + 0.5 for s0 in sent_by_counter.get(e["counter"], []))

        stop_at = next((e["t"] for e in turns if e["t"] >= t_pull and e["turn"] == "stop" and not from_frame(e)), None)
        before = [e for e in turns if e["t"] < t_pull]
        driving_at_pull = bool(before) and before[-1]["turn"] != "stop"
        decision_stop = next((e for e in events if "decision" in e and e["t"] >= t_pull and e["decision"] == "stop"),
                             None)
        resumed = next((e["t"] for e in turns if e["t"] >= t_back and e["turn"] != "stop"), None)
        beats = [e for e in events if "heartbeat" in e and t_pull + 0.2 <= e["t"] <= t_back]
        during = [e for e in turns if t_pull + 0.2 <= e["t"] <= t_back]
        fault = {
            "pulled_s": t_back - t_pull,
            "driving_at_pull": driving_at_pull,
            "stop_at_controller_ms": None if stop_at is None else (stop_at - t_pull) * 1e3,
            "controller_decision": None if decision_stop is None else
            {"after_ms": (decision_stop["t"] - t_pull) * 1e3, "reason": decision_stop["reason"]},
            "commands_while_pulled": len(during),
            "non_stop_commands_while_pulled": sum(e["turn"] != "stop" for e in during),
            "heartbeat_states_while_pulled": sorted({e["heartbeat"] for e in beats}),
            "heartbeat_faults_while_pulled": sorted({f for e in beats for f in e["faults"]}),
            "driving_again_after_ms": None if resumed is None else (resumed - t_back) * 1e3,
        }
    last_turn = turns[-1]["turn"] if turns else None
    gaps = np.diff([e["t"] for e in turns if t_ready <= e["t"] <= t_term]) if turns else np.array([])
    series = [(s[0] - t_ready, s[2]) for s in sampler.samples if t_ready <= s[0] <= t_term]
    rss = [r for _, r in series]
    third = max(1, len(rss) // 3)
    # growth: the slope of RSS over the second half of the run (start-up allocations excluded)
    half = series[len(series) // 2:]
    slope = float(np.polyfit([t for t, _ in half], [r for _, r in half], 1)[0] * 60) if len(half) >= 3 else float("nan")
    step = max(1, len(series) // 200)
    return {
        "camera_fps": fps,
        "frames_processed": stats.get("counts", {}).get("processed", len(frames)),
        "steady": {"frames": len(steady), "dropped": int(dropped), "fps": steady_fps,
                   "latency_to_bus_ms": {"median": _q(lat_bus, 0.5) * 1e3, "p99": _q(lat_bus, 0.99) * 1e3,
                                         "max": max(lat_bus, default=float("nan")) * 1e3},
                   "latency_to_controller_ms": {"median": _q(lat_ctl, 0.5) * 1e3, "p99": _q(lat_ctl, 0.99) * 1e3,
                                                "max": max(lat_ctl, default=float("nan")) * 1e3,
                                                "matched": len(lat_ctl)}},
        "daemon_stats": stats,
        "truth": {"frames": truth_n, "agree": truth_ok / truth_n if truth_n else float("nan"),
                  "settled_frames": settled_n, "settled_agree": settled_ok / settled_n if settled_n else float("nan")},
        "fault": fault,
        "max_gap_between_commands_ms": float(gaps.max() * 1e3) if len(gaps) else float("nan"),
        "cpu_percent": cpu, "cpu_percent_whole_run": cpu_all,
        "rss_mb": {"peak": sampler.hwm_mb, "first_third_median": _q(rss[:third], 0.5),
                   "last_third_median": _q(rss[-third:], 0.5), "second_half_slope_mb_per_min": slope,
                   "series": [(round(t, 1), round(r, 2)) for t, r in series[::step]]},
        "shutdown": {"exit_status": rc, "exit_s": t_exit - t_term, "last_command_at_controller": last_turn},
        "notify": sorted({m.split("=")[0] for _, m in notify_msgs for m in m.split("\n")}),
        "run_s": t_term - t_ready,
    }


def report_markdown(r: dict) -> str:
    s, f, sh = r["steady"], r["fault"], r["shutdown"]
    lines = [
        f"# Runtime bench ({r['run_s']:.0f} s, camera {r['camera_fps']:.1f} fps, {r['threads']} inference thread)",
        "",
        "| measure | value |", "|---|---|",
        f"| frames processed (whole run) | {r['frames_processed']} |",
        f"| steady state: frames / dropped | {s['frames']} / {s['dropped']} |",
        f"| steady state fps | {s['fps']:.2f} |",
        f"| capture → turn command on the bus, median / p99 / max | {s['latency_to_bus_ms']['median']:.1f} / "
        f"{s['latency_to_bus_ms']['p99']:.1f} / {s['latency_to_bus_ms']['max']:.1f} ms |",
        f"| capture → arrival at the controller, median / p99 / max | {s['latency_to_controller_ms']['median']:.1f} / "
        f"{s['latency_to_controller_ms']['p99']:.1f} / {s['latency_to_controller_ms']['max']:.1f} ms |",
        f"| commanded direction = rule on the drive's truth | {100 * r['truth']['agree']:.1f} % of "
        f"{r['truth']['frames']} (settled frames: {100 * r['truth']['settled_agree']:.1f} %) |",
        f"| longest gap between commands at the controller | {r['max_gap_between_commands_ms']:.0f} ms |",
        f"| daemon CPU (steady / whole run) | {r['cpu_percent']:.0f} % / {r['cpu_percent_whole_run']:.0f} % of one core |",
        f"| daemon RSS peak (first / last third median) | {r['rss_mb']['peak']:.0f} MB "
        f"({r['rss_mb']['first_third_median']:.0f} / {r['rss_mb']['last_third_median']:.0f} MB) |",
    ]
    if f:
        d = f["controller_decision"] or {}
        lines += [
            f"| camera pulled for | {f['pulled_s']:.1f} s |",
            f"| pull → the fault's stop command at the controller | {_fmt(f['stop_at_controller_ms'])} ms "
            f"(driving before: {'yes' if f['driving_at_pull'] else 'no'}) |",
            f"| pull → controller decides stop | {_fmt(d.get('after_ms'))} ms ({d.get('reason', '-')}) |",
            f"| commands while pulled (non-stop) | {f['commands_while_pulled']} "
            f"({f['non_stop_commands_while_pulled']}) |",
            f"| heartbeat while pulled | {', '.join(f['heartbeat_states_while_pulled'])}; "
            f"{', '.join(f['heartbeat_faults_while_pulled'])} |",
            f"| camera back → driving again | {_fmt(f['driving_again_after_ms'])} ms |",
        ]
    lines += [f"| SIGTERM → exit (status) | {1e3 * sh['exit_s']:.0f} ms ({sh['exit_status']}) |",
              f"| last command at the controller | {sh['last_command_at_controller']} |",
              f"| sd_notify messages seen | {', '.join(r['notify'])} |", ""]
    return "\n".join(lines)


def _fmt(v):
    return "-" if v is None else f"{v:.0f}"
