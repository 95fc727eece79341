"""`tracenet bench`, short: daemon, controller and CAN bridge as three processes; the camera pulled
and plugged back; the numbers it reports are checked against what must hold on any machine."""
import json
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
    assert s["latency_to_bus_ms"]["median"] < s["latency_to_controller_ms"]["max"]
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
