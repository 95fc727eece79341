"""`tracenet bench`, short: daemon, controller and CAN bridge as three processes; the camera pulled
and plugged back; the numbers it reports are checked against what must hold on any machine."""
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_bench_three_processes_with_a_pulled_camera(tmp_path):
    out = tmp_path / "bench"
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "bench", "--seconds", "6", "--pull-at", "2.5",
                        "--pull-for", "1.5", "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads((out / "bench.json").read_text())
    assert "| steady state fps |" in r.stdout  # the report is printed
    s = res["steady"]
    assert s["frames"] > 50 and s["fps"] > 20  # 25 fps camera (a loaded 2-core machine may slip a little)
    assert s["dropped"] <= 0.05 * s["frames"]
    assert s["latency_to_controller_ms"]["matched"] >= 0.95 * s["frames"]
    # a command reaches the controller well inside its 200 ms timeout (a tiny model: capture to
    # controller is a few ms on an idle machine; 100 ms leaves room for a loaded 2-core CI box)
    assert s["latency_to_controller_ms"]["p99"] < 100
    assert res["truth"]["settled_agree"] >= 0.95  # the commanded direction follows the drive's truth
    f = res["fault"]
    assert f["stop_at_controller_ms"] is not None and f["stop_at_controller_ms"] <= 150
    assert f["non_stop_commands_while_pulled"] == 0 and f["commands_while_pulled"] >= 20
    assert "fault" in f["heartbeat_states_while_pulled"] and "camera_lost" in f["heartbeat_faults_while_pulled"]
    assert f["driving_again_after_ms"] is not None  # it recovered
    assert res["max_gap_between_commands_ms"] < 200  # the controller's timeout never fired
    sh = res["shutdown"]
    assert sh["exit_status"] == 0 and sh["exit_s"] < 1.0 and sh["last_command_at_controller"] == "stop"
    assert {"READY", "WATCHDOG", "STATUS", "STOPPING"} <= set(res["notify"])
    assert 0 < res["rss_mb"]["peak"] < 400


def test_bench_without_the_source_tree_names_the_option_to_pass(tmp_path, monkeypatch):
    """The built-in model and drive come from tests/ of the source tree; an install without it
    gets a one-line error naming --model / --drive, not an import error."""
    import pytest

    from runtime import bench
    from runtime.errors import TraceNetError

    monkeypatch.setitem(sys.modules, "tests", None)   # `from tests import ...` -> ImportError
    with pytest.raises(TraceNetError, match=r"no --drive given .* pass --drive DRIVE"):
        bench.generated_drive(tmp_path / "d")
    with pytest.raises(TraceNetError, match=r"no --model given .* pass --model MODEL.onnx"):
        bench.tiny_model(tmp_path / "m.onnx", heavy=False)


def _bench_args(tmp_path, **over):
    import argparse

    base = dict(model=None, drive=None, seconds=3.0, pull_at=None, pull_for=2.0, threads=1, heavy=False,
                out=str(tmp_path / "b"))
    return argparse.Namespace(**{**base, **over})


def test_default_half_way_pull_must_also_end_before_the_run(tmp_path, monkeypatch):
    """The default pull (half-way) is checked like an explicit --pull-at: 3 s with a 2 s pull would
    plug the camera back only after the run ended, so the report could show no recovery."""
    import pytest

    import runtime.bench
    from tracenet.commands import bench as cmd

    monkeypatch.setattr(runtime.bench, "run_bench", lambda opts: pytest.fail("ran a bench it should refuse"))
    with pytest.raises(ValueError, match=r"--pull-at \+ --pull-for must end before --seconds"):
        cmd.run(_bench_args(tmp_path, seconds=3.0))
    with pytest.raises(ValueError, match=r"--pull-for must be positive"):
        cmd.run(_bench_args(tmp_path, seconds=20.0, pull_for=-1.0))


def _analyse_frames(tmp_path, frames, t_pull=None, t_back=None, n=1000, frame_times=None, truth=None):
    import types

    import numpy as np

    from runtime import bench

    (tmp_path / "frames.jsonl").write_text("".join(json.dumps(f) + "\n" for f in frames))
    times = np.arange(n) * 0.04 if frame_times is None else np.asarray(frame_times, float)
    drive = type("Drive", (), {"truth": truth, "__len__": lambda self: n, "frame_times": times})()
    sampler = types.SimpleNamespace(samples=[], hwm_mb=0.0)
    t_term = frames[-1]["sent"] + 0.1
    return bench.analyse(tmp_path, drive, 25.0, 0.0, t_pull, t_back, t_term, t_term + 0.1, 0, sampler,
                         float("nan"), float("nan"), [])


def test_a_stall_longer_than_a_second_counts_its_frames_as_dropped(tmp_path):
    """A daemon that stops processing for 1.6 s in steady state dropped those 40 frames; only the
    gap across the camera pull is not a drop."""
    def frame(i):
        return {"index": i, "capture": i * 0.04, "sent": i * 0.04 + 0.01, "counter": i % 15, "wanted": "straight",
                "command": "straight"}

    stalled = [frame(i) for i in range(300) if not 100 <= i < 140]
    assert _analyse_frames(tmp_path, stalled)["steady"]["dropped"] == 40
    # the same with the camera pulled from 8 s to 9 s: the frames missed while it was gone are not drops
    pulled = [f for f in stalled if not 8.0 <= f["capture"] < 9.0]
    r = _analyse_frames(tmp_path, pulled, t_pull=8.0, t_back=9.0)
    assert r["steady"]["dropped"] == 40


def test_a_stall_longer_than_a_pass_of_the_drive_counts_every_frame(tmp_path):
    """The bench loops its drive; a stall of 1.5 passes (a 100-frame drive, 150 frames at 25 fps)
    used to count only the index step (50), the whole pass wrapped away."""
    n = 100

    def frame(k):  # the k-th frame due since the start, in a drive that starts over every n frames
        return {"index": k % n, "capture": k * 0.04, "sent": k * 0.04 + 0.01, "counter": k % 15,
                "wanted": "straight", "command": "straight"}

    stalled = [frame(k) for k in range(400) if not 100 <= k < 250]
    assert _analyse_frames(tmp_path, stalled, n=n)["steady"]["dropped"] == 150
    assert _analyse_frames(tmp_path, [frame(k) for k in range(400)], n=n)["steady"]["dropped"] == 0


def test_a_pause_in_the_recording_is_not_a_drop(tmp_path):
    """A 100-frame, 25 fps drive with a 3 s pause after frame 49: the daemon's source plays it at
    its own timestamps, so frames 49 and 50 come 3.04 s apart every pass. Counted against n / fps
    per pass that gap looked like a whole pass missed (100 dropped per pass)."""
    import numpy as np

    n = 100
    rel = np.arange(n) * 0.04 + np.where(np.arange(n) >= 50, 3.0, 0.0)   # (n,) s after frame 0
    span = rel[-1] + 0.04                                                  # one pass, then the restart

    def frame(k):
        cap = (k // n) * span + rel[k % n]
        return {"index": k % n, "capture": cap, "sent": cap + 0.01, "counter": k % 15,
                "wanted": "straight", "command": "straight"}

    every = [frame(k) for k in range(400)]
    assert _analyse_frames(tmp_path, every, n=n, frame_times=rel)["steady"]["dropped"] == 0
    # a stall is still one: the 20 frames after frame 120 (second pass) not processed
    stalled = [f for k, f in enumerate(every) if not 121 <= k < 141]
    assert _analyse_frames(tmp_path, stalled, n=n, frame_times=rel)["steady"]["dropped"] == 20


def test_settled_frames_are_counted_on_a_10_fps_drive(tmp_path):
    """Settled: the truth unchanged for 5 frames, all processed. A fixed 0.3 s window never held
    5 frames at 10 fps (the campus's rate), so the bench reported 'settled frames: nan %'."""
    import numpy as np

    n = 60
    truth = [{"affordances": [{"direction": "straight"}]}] * n

    def frame(k):
        return {"index": k % n, "capture": k * 0.1, "sent": k * 0.1 + 0.01, "counter": k % 15,
                "wanted": "straight", "command": "straight"}

    r = _analyse_frames(tmp_path, [frame(k) for k in range(120)], n=n, frame_times=np.arange(n) * 0.1, truth=truth)
    assert r["truth"]["settled_frames"] >= 100 and r["truth"]["settled_agree"] == 1.0
    # a frame skipped: the next four are not settled (the filter has not seen an unbroken run)
    gap = [frame(k) for k in range(120) if k != 50]
    r2 = _analyse_frames(tmp_path, gap, n=n, frame_times=np.arange(n) * 0.1, truth=truth)
    assert r2["truth"]["settled_frames"] == r["truth"]["settled_frames"] - 5


def _children(pid):
    """Pids whose parent is `pid` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
        except (OSError, IndexError, ValueError):
            pass
    return out


def _alive(pid):
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def test_sigterm_to_the_bench_stops_its_three_processes(tmp_path):
    """`tracenet bench` ended by SIGTERM (a CI timeout, systemd, kill) must not leave the bridge, the
    controller and the daemon running: the daemon would go on sending turn commands forever."""
    import signal
    import time

    out = tmp_path / "bench"
    proc = subprocess.Popen([sys.executable, "-m", "tracenet.cli", "bench", "--seconds", "60", "--pull-at", "-1",
                             "--out", str(out)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    kids = []
    try:
        for line in proc.stdout:
            if "daemon ready" in line:
                break
        kids = _children(proc.pid)
        assert len(kids) == 3, kids
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        end = time.monotonic() + 10
        while any(_alive(k) for k in kids) and time.monotonic() < end:
            time.sleep(0.1)
        left = [k for k in kids if _alive(k)]
    finally:
        for k in _children(proc.pid) + kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
    assert left == [], f"left running after SIGTERM: {left}"
    assert (out / "camera").is_symlink()


def test_a_controller_that_never_says_ready_is_an_error_not_a_hang(tmp_path, monkeypatch):
    """The bench waited for the controller's "ready" line without a timeout: a controller hung at
    start (a bus that never opens) hung the bench for ever."""
    import time

    import pytest

    from runtime import bench
    from runtime.errors import TraceNetError

    real, fake = sys.executable, tmp_path / "python"
    fake.write_text(f'#!/bin/sh\ncase "$*" in *runtime.bench_controller*) exec sleep 60;; esac\nexec "{real}" "$@"\n')
    fake.chmod(0o755)
    monkeypatch.setattr(bench.sys, "executable", str(fake))
    monkeypatch.setattr(bench, "CONTROLLER_START_S", 1.0)
    t0 = time.monotonic()
    with pytest.raises(TraceNetError, match=r"the controller process did not start within 1 s"):
        bench.run_bench(bench.BenchOptions(tmp_path / "b", None, None, 3.0, None, 1.0, 1, False))
    assert time.monotonic() - t0 < 30


def test_a_chatty_controller_does_not_block_on_its_log(tmp_path, monkeypatch):
    """The controller's stderr was a pipe the bench read only on failure: 200 kB of log (more than
    a pipe holds) blocked the controller before it said "ready", and the bench failed. Its log is
    a file in --out now; a controller that fails still has its last words in the error."""
    import pytest

    from runtime import bench
    from runtime.errors import TraceNetError

    real, fake = sys.executable, tmp_path / "python"
    fake.write_text(f'#!/bin/sh\ncase "$*" in *runtime.bench_controller*) head -c 200000 /dev/zero | tr "\\0" x >&2;; esac\n'
                    f'exec "{real}" "$@"\n')
    fake.chmod(0o755)
    monkeypatch.setattr(bench.sys, "executable", str(fake))
    monkeypatch.setattr(bench, "CONTROLLER_START_S", 20.0)
    r = bench.run_bench(bench.BenchOptions(tmp_path / "b", None, None, 2.0, -1.0, 1.0, 1, False))
    assert r["steady"]["frames"] > 0 and (tmp_path / "b" / "controller-stderr.log").stat().st_size >= 200000
    fake.write_text(f'#!/bin/sh\ncase "$*" in *runtime.bench_controller*) echo "no bus here" >&2; exec sleep 60;; esac\n'
                    f'exec "{real}" "$@"\n')
    monkeypatch.setattr(bench, "CONTROLLER_START_S", 1.0)
    with pytest.raises(TraceNetError, match=r"did not start within 1 s: no bus here"):
        bench.run_bench(bench.BenchOptions(tmp_path / "c", None, None, 2.0, -1.0, 1.0, 1, False))


def test_a_daemon_slow_to_exit_after_sigterm_is_a_one_line_error(tmp_path, monkeypatch):
    """A daemon that outlives the bench's wait after SIGTERM is a finding of the bench: it was a
    raw subprocess.TimeoutExpired (a traceback from the CLI)."""
    import pytest

    from runtime import bench
    from runtime.errors import TraceNetError

    monkeypatch.setattr(bench, "SIGTERM_EXIT_S", 1e-4)   # the real exit takes ~0.2 s
    with pytest.raises(TraceNetError, match=r"the daemon did not exit within 0.0001 s of SIGTERM"):
        bench.run_bench(bench.BenchOptions(tmp_path / "b", None, None, 2.0, -1.0, 1.0, 1, False))
