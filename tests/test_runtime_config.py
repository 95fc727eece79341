"""runtime.toml: defaults, the documented default file, and one-line errors naming the key."""
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.config import ConfigError, RuntimeConfig, load_config, parse_config, to_toml

REPO = Path(__file__).resolve().parents[1]


def test_documented_default_file_is_exactly_the_defaults():
    cfg = load_config(REPO / "systemd" / "runtime.toml")
    assert dataclasses.replace(cfg, origin="x") == dataclasses.replace(RuntimeConfig(), origin="x")


def test_every_field_is_in_the_documented_file():
    text = (REPO / "systemd" / "runtime.toml").read_text()
    for section in ("model", "camera", "filter", "can", "heartbeat", "deadline", "debug"):
        assert f"[{section}]" in text
        for f in dataclasses.fields(type(getattr(RuntimeConfig(), section))):
            if f.name != "bus":
                assert f"\n{f.name} = " in text, f"[{section}] {f.name} is not documented in systemd/runtime.toml"


def test_empty_file_is_all_defaults(tmp_path):
    p = tmp_path / "runtime.toml"
    p.write_text("")
    cfg = load_config(p)
    assert cfg.model.threads == 1 and cfg.heartbeat.rate_hz == 10.0 and cfg.camera.source == "/dev/video0"


def test_values_and_relative_paths(tmp_path):
    p = tmp_path / "conf" / "runtime.toml"
    p.parent.mkdir()
    p.write_text('[model]\npath = "m.onnx"\nthreads = 2\n[camera]\nsource = "drive"\nfps = 30\ncrop = [0, 10, 600, 300]\n'
                 '[can]\ninterface = "virtual"\nchannel = "x"\nreceive_own_messages = false\nsend_retries = 3\n'
                 '[filter]\nk = 2\nn = 4\n')
    cfg = load_config(p)
    assert cfg.model.path == str(tmp_path / "conf" / "m.onnx")
    assert cfg.camera.source == str(tmp_path / "conf" / "drive")
    assert cfg.camera.fps == 30.0 and isinstance(cfg.camera.fps, float)
    assert cfg.camera.crop == (0, 10, 600, 300)
    # python-can kwargs pass through; the runtime's own keys do not
    assert cfg.can.bus == {"interface": "virtual", "channel": "x", "receive_own_messages": False}
    assert cfg.can.send_retries == 3
    assert (cfg.filter.k, cfg.filter.n) == (2, 4)


def test_round_trip_through_toml():
    import tomllib

    cfg = parse_config({"camera": {"source": "/data/drive", "crop": [1, 2, 3, 4]}, "can": {"channel": "can1"},
                        "debug": {"snapshot_dir": "/var/lib/tracenet/snap"}}, "x")
    again = parse_config(tomllib.loads(to_toml(cfg)), "x")
    assert again == cfg


@pytest.mark.parametrize("text, key", [
    ("[filter]\nk = 9\n", "[filter] k"),
    ("[filter]\nk = 0\n", "[filter] k"),
    ("[camera]\nfps = 'fast'\n", "[camera] fps"),
    ("[camera]\nfsp = 25\n", "[camera] fsp"),
    ("[camera]\ncrop = [1, 2, 3]\n", "[camera] crop"),
    ("[camera]\nkind = 'webcam'\n", "[camera] kind"),
    ("[camera]\nstereo_side_by_side = 1\n", "[camera] stereo_side_by_side"),
    ("[model]\nthreads = 1.5\n", "[model] threads"),
    ("[model]\nsha256 = 'abc'\n", "[model] sha256"),
    ("[model]\nthreshold = 0.0\n", "[model] threshold"),   # every direction always drivable
    ("[heartbeat]\nrate_hz = 0\n", "[heartbeat] rate_hz"),
    ("[deadline]\nstale_frame_ms = -1\n", "[deadline] stale_frame_ms"),
    ("[can]\ndefault_intent = 'up'\n", "[can] default_intent"),
    ("[can]\nsend_retries = -1\n", "[can] send_retries"),
    ("[camera]\nsource = ''\n", "[camera] source"),    # else the config's own folder, read as images
    ("[camera]\nwidth = 640\n", "[camera] width"),     # a width alone, silently dropped by V4L2 open
    ("[camera]\nheight = 480\n", "[camera] width"),
    ("[can]\nintent_timeout_ms = 100.0\n", "[can] intent_timeout_ms"),  # one NavigatorIntent cycle
    ("[camara]\nfps = 25\n", "[camara]"),
    ("model = 3\n", "[model]"),
])
def test_invalid_config_names_the_key(tmp_path, text, key):
    p = tmp_path / "runtime.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert key in msg and str(p) in msg and "\n" not in msg


def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "runtime.toml"
    p.write_text("[model\npath = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    p.write_bytes(b"\xff\xfe[model]\n")
    with pytest.raises(ConfigError, match=f"^{p}: not UTF-8 text \\(byte 0\\)"):
        load_config(p)
    with pytest.raises(ConfigError, match=f"^{tmp_path}: cannot read"):
        load_config(tmp_path)   # a folder


def test_a_camera_device_is_not_a_path_beside_the_config(tmp_path):
    """Relative sources are files beside the config; a V4L2 device spec is a device."""
    p = tmp_path / "runtime.toml"
    for source, kind in (("v4l2:/dev/video0", "auto"), ("v4l2:2", "auto"), ("video2", "v4l2"), ("1", "auto")):
        p.write_text(f'[camera]\nsource = "{source}"\nkind = "{kind}"\n')
        assert load_config(p).camera.source == source
    p.write_text('[camera]\nsource = "video2"\n')
    assert load_config(p).camera.source == str(tmp_path / "video2")


def test_cli_prints_one_line_error_and_exits_1(tmp_path):
    p = tmp_path / "runtime.toml"
    p.write_text("[filter]\nk = 7\nn = 5\n")
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "run", "--config", str(p)], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [f"error: {p}: [filter] k = 7 must be in [1, [filter] n (5)]"]


def test_check_refuses_a_calibration_the_daemon_would_refuse(tmp_path, capsys):
    """`tracenet run --check` must fail where the daemon would fail at start: a [camera]
    calibration that is missing or unreadable (else the service restarts until systemd gives up
    after a check that said "configuration valid")."""
    from tests.model_factory import save_model
    from tracenet.cli import main

    model = save_model(tmp_path / "m.onnx", height=256, width=384)
    p = tmp_path / "runtime.toml"
    p.write_text(f'[model]\npath = "{model}"\nwarmup_runs = 1\n[camera]\ncalibration = "nope/camera.yaml"\n')
    assert main(["run", "--config", str(p), "--check"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "camera.yaml" in err and "missing file" in err


@pytest.mark.parametrize("text, key", [
    # 3 fps: 333 ms between frames, over the default lost_after_ms (250): the heartbeat would say
    # fault, camera_lost between every two frames (and the controller stops on it)
    ("[camera]\nfps = 3.0\n", "[camera] lost_after_ms"),
    # 25 fps with a 30 ms reset: every gap (40 ms) clears the k-of-n history, so k = 3 is never
    # reached and the robot never drives
    ("[filter]\nreset_after_ms = 30.0\n", "[filter] reset_after_ms"),
    ("[camera]\nfps = 3.0\nlost_after_ms = 500.0\n", "[filter] reset_after_ms"),
])
def test_timeouts_shorter_than_a_frame_period_are_refused(tmp_path, text, key):
    """lost_after_ms and reset_after_ms are gaps between frames: one shorter than the camera's
    own frame period fires on every frame, so it is refused at load, naming the key."""
    p = tmp_path / "runtime.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert key in str(e.value) and "frame period" in str(e.value)
    p.write_text("[camera]\nfps = 8.0\n")  # 125 ms: the defaults (250, 300 ms) still fit
    load_config(p)


@pytest.mark.parametrize("text, key, says", [
    # one turn command per frame: at 5 fps the next comes exactly at the controller's 200 ms
    # timeout, so the robot stops between every two frames
    ("[camera]\nfps = 5.0\n", "[camera] fps", "must be above 7.5"),
    # 7 fps: the daemon's stop for a missing frame (1.5 periods, 214 ms) comes after the fail-safe's
    ("[camera]\nfps = 7.0\n", "[camera] fps", "TurnCommand timeout"),
    ("[deadline]\nstale_frame_ms = 200.0\n", "[deadline] stale_frame_ms", "must be < 200 ms"),
    ("[heartbeat]\nrate_hz = 3.0\n", "[heartbeat] rate_hz", "must be above 3.33333 Hz"),
])
def test_settings_that_leave_the_controller_to_time_out_are_refused(tmp_path, text, key, says):
    """The controller stops on its own when a message is overdue (RxTimeoutMs, tracenet.dbc):
    the daemon's commands, its stop for a missing frame and its heartbeat must come sooner."""
    p = tmp_path / "runtime.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert key in str(e.value) and says in str(e.value)
    p.write_text("[camera]\nfps = 7.6\n[heartbeat]\nrate_hz = 3.4\n[deadline]\nstale_frame_ms = 190.0\n"
                 "fault_hold_s = 1.0\n")
    load_config(p)   # just inside every bound
