"""systemd: the units (systemd-analyze verify / security), install-service, and the notify and
watchdog protocol against a real AF_UNIX datagram socket, with the daemon run as systemd runs it."""
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from configparser import ConfigParser
from pathlib import Path

import numpy as np
import pytest

from runtime.sdnotify import Notifier
from tests.model_factory import save_model, write_painted_drive

REPO = Path(__file__).resolve().parents[1]
UNITS = REPO / "systemd"
needs_systemd = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze is not installed on this machine")


# --- the notify protocol ------------------------------------------------------------------
def _bind(addr):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(addr)
    s.settimeout(0.01)
    return s


def _drain(sock, until=None, timeout=0.0):
    """Datagrams received (with times) until `until(messages)` holds or timeout passes."""
    out, end = [], time.monotonic() + timeout
    while True:
        try:
            data = sock.recv(4096)
            out.append((time.monotonic(), data.decode()))
            if until is not None and until([m for _, m in out]):
                return out
        except (socket.timeout, BlockingIOError):
            if time.monotonic() >= end:
                return out


@pytest.mark.parametrize("abstract", [False, True])
def test_notifier_sends_datagrams(tmp_path, abstract):
    name = f"@tracenet-test-{os.getpid()}" if abstract else str(tmp_path / "notify")
    sock = _bind("\0" + name[1:] if abstract else name)
    n = Notifier(env={"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_s == 2.0
    assert n.ready("running, 25 fps") and n.status("degraded, 3 fps")
    assert n.watchdog(100.0) and not n.watchdog(100.1)  # at most 4 per watchdog interval
    assert n.watchdog(100.6) and n.stopping()
    msgs = [m for _, m in _drain(sock, timeout=0.2)]
    assert msgs == ["READY=1\nSTATUS=running, 25 fps", "STATUS=degraded, 3 fps", "WATCHDOG=1", "WATCHDOG=1",
                    "STOPPING=1"]
    n.close()
    sock.close()


def test_notifier_outside_systemd_and_for_another_pid(tmp_path):
    assert not Notifier(env={}).enabled and not Notifier(env={}).ready()
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "x"), "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_s is None  # the watchdog is meant for PID 1's child, not us
    assert not n.ready() and n.errors == 1  # no listener: counted, never raised


def _config(tmp_path, source, **extra):
    model = save_model(tmp_path / "m.onnx", height=256, width=384)
    lines = [f'[model]\npath = "{model}"\nwarmup_runs = 1\n',
             f'[camera]\nsource = "{source}"\nloop = true\nretry_initial_s = 0.05\nretry_max_s = 0.2\n',
             f'[can]\ninterface = "virtual"\nchannel = "notify-{os.getpid()}"\n',
             f'[debug]\ncandump_log = "{tmp_path / "can.log"}"\nframe_log = "{tmp_path / "frames.jsonl"}"\n']
    cfg = tmp_path / "runtime.toml"
    cfg.write_text("".join(lines))
    return cfg


def _start(cfg, notify_addr, tmp_path):
    env = {**os.environ, "NOTIFY_SOCKET": notify_addr, "WATCHDOG_USEC": "400000"}
    return subprocess.Popen([sys.executable, "-m", "tracenet.cli", "run", "--config", str(cfg)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _last_turn_command(log):
    import can

    from firmware_bridge.frames import TurnCommand, parse

    cmds = [f for f in map(parse, can.CanutilsLogReader(str(log))) if isinstance(f, TurnCommand)]
    return cmds[-1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_daemon_notify_watchdog_and_signal_stop(tmp_path, sig):
    import json

    source = write_painted_drive(tmp_path / "camera", [{"straight": (192, 48)}] * 25, width=384, height=256)
    cfg = _config(tmp_path, source)
    sock = _bind(str(tmp_path / "notify"))
    proc = _start(cfg, str(tmp_path / "notify"), tmp_path)
    try:
        got = _drain(sock, until=lambda ms: any("READY=1" in m for m in ms), timeout=30)
        t_ready = next(t for t, m in got if "READY=1" in m)
        assert not any("WATCHDOG=1" in m for t, m in got if t < t_ready)
        running = _drain(sock, until=lambda ms: any(m.startswith("STATUS=running") for m in ms), timeout=2.5)
        running += _drain(sock, timeout=0.3)
        watchdogs = [t for t, m in running if m == "WATCHDOG=1"]
        # WATCHDOG_USEC=400 ms: systemd needs one ping per interval; the daemon pings up to four
        # times per interval while frames flow, so no gap comes near 400 ms (a loaded machine
        # slows the frames, not the contract)
        gaps = np.diff([t_ready, *watchdogs, running[-1][0]])
        assert len(watchdogs) >= 3 and gaps.max() < 0.4, gaps.round(3).tolist()
        status = [m for _, m in running if m.startswith("STATUS=running")]
        assert status and re.search(r"running, \d+\.\d fps", status[-1])
        # unplug the camera: the watchdog is no longer petted
        shutil.move(source, tmp_path / "away")
        time.sleep(0.3)
        _drain(sock)  # what was sent before the loss was noticed
        lost = _drain(sock, until=lambda ms: any(m.startswith("STATUS=") and "camera_lost" in m for m in ms),
                      timeout=2.5)
        assert not any(m == "WATCHDOG=1" for _, m in lost)
        assert any("fault" in m and "camera_lost" in m for _, m in lost if m.startswith("STATUS="))
        shutil.move(tmp_path / "away", source)
        back = _drain(sock, until=lambda ms: "WATCHDOG=1" in ms, timeout=3)
        assert any(m == "WATCHDOG=1" for _, m in back)
        t0 = time.monotonic()
        proc.send_signal(sig)
        rc = proc.wait(5)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate()
        sock.close()
    assert rc == 0, err
    assert elapsed < 1.0, f"took {elapsed:.2f} s to exit"
    # READY=1 came only after the first frame was processed (one CLOCK_MONOTONIC for both processes)
    first = json.loads((tmp_path / "frames.jsonl").read_text().splitlines()[0])
    assert first["sent"] <= t_ready
    assert _last_turn_command(tmp_path / "can.log").direction == "stop"
    assert f"stopped ({signal.Signals(sig).name})" in err


# --- the units ----------------------------------------------------------------------------
def _install(tmp_path, *extra):
    root = tmp_path / "root"
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root),
                        "--venv", sys.prefix, "--vcan", *extra], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return root


def test_install_service_lays_out_everything(tmp_path):
    model = save_model(tmp_path / "m.onnx", height=256, width=384)
    root = _install(tmp_path, "--model", str(model))
    for rel in ("etc/tracenet/runtime.toml", "etc/systemd/system/tracenet-runtime.service",
                "etc/systemd/network/80-can0.network", "etc/systemd/network/80-vcan0.netdev",
                "usr/lib/sysusers.d/tracenet.conf", "var/lib/tracenet/model.onnx", "opt/tracenet/venv/bin/python"):
        assert (root / rel).exists(), rel
    from runtime.config import load_config
    from runtime.inference import sha256_file

    cfg = load_config(root / "etc/tracenet/runtime.toml")
    assert cfg.model.sha256 == sha256_file(model) and cfg.model.path == "/var/lib/tracenet/model.onnx"
    # a second run keeps the edited config
    (root / "etc/tracenet/runtime.toml").write_text("[filter]\nk = 2\n")
    _install(tmp_path)
    assert (root / "etc/tracenet/runtime.toml").read_text() == "[filter]\nk = 2\n"
    unit = (root / "etc/systemd/system/tracenet-runtime.service").read_text()
    assert unit == (UNITS / "tracenet-runtime.service").read_text()  # default prefix: the file as is
    assert "u tracenet" in (root / "usr/lib/sysusers.d/tracenet.conf").read_text()


def test_install_service_keeps_an_edited_unit_and_network_file(tmp_path):
    """A re-install (a model update) must not undo what an engineer changed in the unit or the
    CAN link: an edited file is kept and the new one written beside it; an unedited one is
    updated; --force replaces, saving the edit."""
    root = _install(tmp_path)
    net = root / "etc/systemd/network/80-can0.network"
    unit = root / "etc/systemd/system/tracenet-runtime.service"
    manifest = root / "opt/tracenet/install-manifest.json"
    assert manifest.is_file()
    net.write_text(net.read_text().replace("BitRate=500000", "BitRate=250000"))
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root),
                        "--venv", sys.prefix, "--vcan"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and f"warning: {net} was edited since the last install and is kept" in r.stderr, r.stderr
    assert "BitRate=250000" in net.read_text()
    assert (net.parent / "80-can0.network.tracenet-new").read_text() == (UNITS / "80-can0.network").read_text()
    assert unit.read_text() == (UNITS / "tracenet-runtime.service").read_text() and r.stderr.count("was edited") == 1
    # still edited against the version the installer wrote: kept again, not adopted as ours
    _install(tmp_path)
    assert "BitRate=250000" in net.read_text()
    # an install older than the manifest: the file is replaced and the old one saved
    manifest.unlink()
    unit.write_text(unit.read_text() + "# older\n")
    _install(tmp_path)
    assert unit.read_text() == (UNITS / "tracenet-runtime.service").read_text()
    assert (unit.parent / "tracenet-runtime.service.tracenet-old").read_text().endswith("# older\n")
    # --force replaces an edited file and keeps the edit aside
    net.write_text(net.read_text().replace("BitRate=500000", "BitRate=125000"))
    _install(tmp_path, "--force")
    assert net.read_text() == (UNITS / "80-can0.network").read_text()
    assert "BitRate=125000" in (net.parent / "80-can0.network.tracenet-old").read_text()
    # with a manifest, a file this installer never wrote is an admin's own: kept
    own = root / "etc/systemd/network/80-can1.network"
    own.write_text("[Match]\nName=can1\n# the admin's\n")
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root),
                        "--venv", sys.prefix, "--vcan", "--can-interface", "can1"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "# the admin's" in own.read_text() and "80-can1.network was edited" in r.stderr
    # ... and the last install's 80-can0.network, unedited and no longer written, goes
    assert not net.exists() and f"removed {net}" in r.stdout


def test_install_service_for_another_can_interface(tmp_path):
    """A controller on can1: the unit must wait for can1 (waiting for a can0 that never comes
    holds each start 90 s) and networkd must bring can1 up."""
    from tracenet.service_sandbox import read_sandbox

    root = _install(tmp_path, "--can-interface", "can1")
    unit = (root / "etc/systemd/system/tracenet-runtime.service").read_text()
    assert read_sandbox(unit).can_devices == ("can1",) and "can0.device" not in unit
    net = root / "etc/systemd/network/80-can1.network"
    assert "\nName=can1\n" in net.read_text() and not (root / "etc/systemd/network/80-can0.network").exists()
    assert read_sandbox((UNITS / "tracenet-runtime.service").read_text()).can_devices == ("can0",)
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(tmp_path / "r2"),
                        "--venv", sys.prefix, "--can-interface", "can 1/x"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 1 and r.stderr.startswith("error: --can-interface 'can 1/x': not a network interface name")


def test_install_service_refuses_a_bad_model(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"nope")
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(tmp_path / "r"),
                        "--venv", sys.prefix, "--model", str(bad)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "not a loadable ONNX model" in r.stderr
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").rglob("*"))  # checked before the venv step


@needs_systemd
def test_systemd_analyze_verify_prints_nothing(tmp_path):
    root = _install(tmp_path)
    # verify checks that ExecStart's program exists: point the installed unit at the staging root
    text = (root / "etc/systemd/system/tracenet-runtime.service").read_text()
    text = text.replace("/opt/tracenet", str(root / "opt/tracenet")).replace("/etc/tracenet", str(root / "etc/tracenet"))
    unit = tmp_path / "verify" / "tracenet-runtime.service"
    unit.parent.mkdir()
    unit.write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "" and r.stderr.strip() == "", r.stdout + r.stderr


@needs_systemd
def test_systemd_analyze_verify_catches_a_warning(tmp_path):
    # the check above must be able to fail: an unknown key only warns, with exit status 0
    unit = tmp_path / "bad.service"
    unit.write_text("[Service]\nExecStart=/bin/true\nProtectSytem=strict\n")
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)], capture_output=True, text=True,
                       timeout=60)
    assert "ProtectSytem" in r.stdout + r.stderr


@needs_systemd
def test_security_exposure_at_most_3():
    r = subprocess.run(["systemd-analyze", "security", "--offline=true", str(UNITS / "tracenet-runtime.service")],
                       capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for tracenet-runtime\.service: (\d+\.\d+)", r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) <= 3.0


def test_service_keeps_camera_and_can_reachable():
    cp = ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(UNITS / "tracenet-runtime.service")
    s = cp["Service"]
    assert s["Type"] == "notify" and s["Restart"] == "on-failure" and "WatchdogSec" in s
    assert s["WatchdogSignal"] == "SIGTERM"  # so the watchdog kill still ends with a stop command
    assert s["User"] != "root" and "video" in s["SupplementaryGroups"].split()
    assert s["ProtectSystem"] == "strict"
    assert set(s["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_CAN"}
    assert "char-video4linux" in s["DeviceAllow"]
    assert "PrivateDevices" not in s and "PrivateNetwork" not in s
    assert "StartLimitBurst" in cp["Unit"] and "StartLimitIntervalSec" in cp["Unit"]


def test_network_files():
    def read(name):
        cp = ConfigParser(strict=True, interpolation=None)
        cp.optionxform = str
        cp.read(UNITS / name)
        return cp

    can0 = read("80-can0.network")
    assert can0["Match"]["Name"] == "can0" and can0["CAN"]["BitRate"] == "500000"
    from firmware_bridge.protocol import database

    assert int(can0["CAN"]["BitRate"]) == database().dbc.attributes["Baudrate"].value  # the DBC's bitrate
    vcan = read("80-vcan0.netdev")
    assert vcan["NetDev"]["Name"] == "vcan0" and vcan["NetDev"]["Kind"] == "vcan"
    assert read("80-vcan0.network")["Match"]["Name"] == "vcan0"


def test_install_service_new_model_updates_the_kept_pin(tmp_path):
    """Updating the model on a robot whose runtime.toml was edited: the edits stay, the pin follows."""
    from runtime.config import load_config
    from runtime.inference import sha256_file

    first = save_model(tmp_path / "a.onnx", height=256, width=384)
    root = _install(tmp_path, "--model", str(first))
    conf = root / "etc/tracenet/runtime.toml"
    conf.write_text(conf.read_text().replace("[filter]", "# edited on the robot\n[filter]"))
    second = save_model(tmp_path / "b.onnx", height=256, width=320)
    assert sha256_file(first) != sha256_file(second)
    _install(tmp_path, "--model", str(second))
    assert "# edited on the robot" in conf.read_text()
    assert load_config(conf).model.sha256 == sha256_file(second)
    # another valid TOML spelling of the pin (the old pattern knew only 'sha256 = "..."', said
    # "pin updated" and left the old one, so the daemon refused the new model)
    conf.write_text(conf.read_text().replace(f'sha256 = "{sha256_file(second)}"', f"  sha256='{sha256_file(second)}'"))
    _install(tmp_path, "--model", str(first))
    assert load_config(conf).model.sha256 == sha256_file(first)


def test_install_service_leaves_the_old_model_when_the_kept_config_does_not_load(tmp_path):
    """The kept config is read before the model is replaced: with a typo in it the install fails,
    naming the key, and the old model stays under its old pin (it used to be replaced first, so
    once the typo was fixed the daemon refused the new model)."""
    from runtime.inference import sha256_file

    first = save_model(tmp_path / "a.onnx", height=256, width=384)
    root = _install(tmp_path, "--model", str(first))
    conf = root / "etc/tracenet/runtime.toml"
    conf.write_text(conf.read_text().replace("[filter]", "[filter]\nkk = 3"))
    second = save_model(tmp_path / "b.onnx", height=256, width=320)
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root), "--venv",
                        sys.prefix, "--model", str(second)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and r.stderr.startswith("error:") and "kk" in r.stderr, r.stderr
    assert sha256_file(root / "var/lib/tracenet/model.onnx") == sha256_file(first)


def test_install_service_files_are_readable_by_the_service_whatever_the_umask(tmp_path):
    """sudo keeps the caller's umask: under 077 the config folder, the config and the model were
    0700 / 0600 root, unreadable to the service user."""
    import stat

    model = save_model(tmp_path / "m.onnx", height=256, width=384)
    root = tmp_path / "root"
    r = subprocess.run(["sh", "-c", 'umask 077 && exec "$@"', "sh", sys.executable, "-m", "tracenet.cli",
                        "install-service", "--root", str(root), "--venv", sys.prefix, "--model", str(model)],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for rel in ("etc/tracenet", "etc/tracenet/runtime.toml", "var/lib/tracenet", "var/lib/tracenet/model.onnx"):
        mode = stat.S_IMODE((root / rel).stat().st_mode)
        assert mode & 0o004, f"{rel}: {oct(mode)} is not readable by others"
    # a second install (a model update) says to restart the running service; the first does not
    assert "systemctl restart tracenet-runtime.service" not in r.stdout
    again = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root), "--venv",
                            sys.prefix, "--model", str(model)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "systemctl restart tracenet-runtime.service" in again.stdout, again.stderr


def test_install_service_says_in_one_line_that_pip_failed(tmp_path):
    """No package index (PIP_NO_INDEX): the venv's pip install fails; that is an error naming the
    venv and what pip needs, not 'a bug'."""
    import os

    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_FIND_LINKS": str(tmp_path / "no-wheels")}
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(tmp_path / "root")],
                       cwd=REPO, capture_output=True, text=True, timeout=300, env=env)
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 1 and last.startswith("error: ") and "pip needs a package index" in last, r.stderr
    assert "a bug" not in r.stderr


def test_install_service_does_not_claim_a_pin_a_kept_config_lacks(tmp_path):
    root = tmp_path / "root"
    conf = root / "etc/tracenet/runtime.toml"
    conf.parent.mkdir(parents=True)
    conf.write_text('[model]\npath = "/var/lib/tracenet/model.onnx"\n')
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root), "--venv",
                        sys.prefix, "--model", str(save_model(tmp_path / "m.onnx", height=256, width=384))],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "pin updated" not in r.stdout and "no [model] sha256 pin" in r.stdout


def fake_venv(home: str) -> Path:
    """A venv (bin/python, pyvenv.cfg) made from a Python at `home`, in /dev/shm: outside /tmp,
    which PrivateTmp= hides too, so only the base Python's place is under test."""
    import tempfile

    if not os.path.isdir("/dev/shm"):
        pytest.skip("no /dev/shm for a venv outside the folders the unit hides")
    venv = Path(tempfile.mkdtemp(dir="/dev/shm")) / "venv"
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "python").write_text("")
    (venv / "pyvenv.cfg").write_text(f"home = {home}\ninclude-system-site-packages = false\n")
    return venv


def test_install_service_warns_when_protecthome_hides_the_python(tmp_path):
    """ProtectHome=yes hides /home, /root and /run/user from the service: a venv made from a
    Python there cannot start, and install-service says so (it still installs: a staging root
    may be built on a developer's machine)."""
    from tracenet.commands.install_service import hidden_python

    venv = fake_venv("/home/alice/.pyenv/versions/3.11.7/bin")
    assert hidden_python(venv) == "/home/alice/.pyenv/versions/3.11.7/bin"
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(tmp_path / "r"),
                        "--venv", str(venv)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "warning: the venv's Python lies under /home/alice" in r.stderr, r.stderr
    (venv / "pyvenv.cfg").write_text("home = /usr/bin\n")
    assert hidden_python(venv) == ""
    assert hidden_python("/root/x") == "/root/x" and hidden_python("/rooted") == ""
    assert hidden_python("/tmp/venv") == "/tmp/venv" and hidden_python("/var/tmp/v") == "/var/tmp/v"
    shutil.rmtree(venv.parent)


def test_install_service_leaves_the_pin_of_a_kept_config_that_loads_another_model(tmp_path):
    """A kept runtime.toml whose [model] path is not the installed file: pinning the new model's
    hash on the file it does load would make the daemon refuse that file at start."""
    from runtime.config import load_config
    from runtime.inference import sha256_file

    other = save_model(tmp_path / "other.onnx", height=256, width=384)
    root = tmp_path / "root"
    conf = root / "etc/tracenet/runtime.toml"
    conf.parent.mkdir(parents=True)
    conf.write_text(f'[model]\npath = "{other}"\nsha256 = "{sha256_file(other)}"\n')
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root), "--venv",
                        sys.prefix, "--model", str(save_model(tmp_path / "new.onnx", height=256, width=320))],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert load_config(conf).model.sha256 == sha256_file(other)   # still the file it loads
    assert f"its [model] path is {other}, not the model just installed" in r.stdout
    assert "pin updated" not in r.stdout


def test_the_units_sandbox_is_read_from_the_unit_file():
    """run --check and install-service warn from what the unit says, not from a copy of it."""
    from tracenet.service_sandbox import SOURCE_UNIT, read_sandbox, unreachable

    sb = read_sandbox(SOURCE_UNIT.read_text())
    assert sb.hidden == ("/home", "/root", "/run/user") and sb.private == ("/tmp", "/var/tmp")
    assert "/var/lib/tracenet" in sb.writable and "/var/log/tracenet" in sb.writable
    lines = unreachable({"model.path": "/home/bob/m.onnx", "camera.source": "/dev/video0",
                         "camera.calibration": "/tmp/camera.yaml"},
                        {"debug.stats_path": "/var/lib/tracenet/stats.json", "debug.snapshot_dir": "/srv/snaps",
                         "debug.frame_log": "/tmp/frames.csv", "debug.candump_log": ""}, sb)
    assert lines == ["model.path /home/bob/m.onnx: hidden from the service (ProtectHome= covers /home)",
                     "camera.calibration /tmp/camera.yaml: the service has its own empty /tmp (PrivateTmp=yes)",
                     "debug.snapshot_dir /srv/snaps: read-only to the service (ProtectSystem=strict; it may write "
                     "/var/lib/tracenet, /var/log/tracenet)",
                     "debug.frame_log /tmp/frames.csv: written to the service's private /tmp, gone when it stops "
                     "(PrivateTmp=yes)"]
    # a drop-in that relaxes the sandbox relaxes the warnings
    relaxed = read_sandbox(SOURCE_UNIT.read_text() + "\n[Service]\nProtectHome=read-only\nPrivateTmp=no\n"
                           "ReadWritePaths=/srv/snaps\n")
    assert unreachable({"model.path": "/home/bob/m.onnx", "camera.calibration": "/tmp/camera.yaml"},
                       {"debug.snapshot_dir": "/srv/snaps/today", "debug.stats_path": "/home/bob/s.json"},
                       relaxed) == ["debug.stats_path /home/bob/s.json: read-only to the service (ProtectHome=read-only)"]


def test_an_installed_units_drop_ins_count(tmp_path):
    from tracenet.service_sandbox import SOURCE_UNIT, unit_sandbox

    unit = tmp_path / "tracenet-runtime.service"
    unit.write_text(SOURCE_UNIT.read_text())
    assert unit_sandbox(unit)[1].private == ("/tmp", "/var/tmp")
    (tmp_path / "tracenet-runtime.service.d").mkdir()
    (tmp_path / "tracenet-runtime.service.d" / "10-tmp.conf").write_text("[Service]\nPrivateTmp=no\n")
    where, sb = unit_sandbox(unit)
    assert where == unit and sb.private == () and sb.hidden == ("/home", "/root", "/run/user")
    assert unit_sandbox(tmp_path / "absent.service")[0] == SOURCE_UNIT
    (tmp_path / "tracenet-runtime.service.d" / "20-gone.conf").symlink_to(tmp_path / "nowhere")
    assert unit_sandbox(unit)[1].private == ()   # a dangling drop-in is skipped, not an error


def test_drop_ins_are_read_from_systemds_folders_in_its_order(tmp_path):
    """systemd.unit(5): drop-ins of the unit type, of each dash prefix and of the unit itself, under
    /etc, /run, /usr/local/lib and /usr/lib; one file per name (the highest folder's), applied
    in name order."""
    from tracenet.service_sandbox import SOURCE_UNIT, dropin_dirs, dropins, unit_sandbox

    assert dropin_dirs("tracenet-runtime.service") == ["service.d", "tracenet-.service.d",
                                                       "tracenet-runtime.service.d"]
    etc, run, lib = tmp_path / "etc", tmp_path / "run", tmp_path / "lib"
    unit = etc / "tracenet-runtime.service"
    etc.mkdir()
    unit.write_text(SOURCE_UNIT.read_text())

    def conf(root, folder, name, text):
        (root / folder).mkdir(parents=True, exist_ok=True)
        (root / folder / name).write_text("[Service]\n" + text + "\n")

    conf(lib, "tracenet-runtime.service.d", "10-tmp.conf", "PrivateTmp=no")       # a package's
    conf(run, "service.d", "20-home.conf", "ProtectHome=read-only")                # every service's, at run time
    roots = (etc, run, lib)
    assert [p.parent.parent.name + "/" + p.name for p in dropins(unit.name, roots)] == \
        ["lib/10-tmp.conf", "run/20-home.conf"]
    sb = unit_sandbox(unit, roots)[1]
    assert sb.private == () and sb.hidden == () and sb.read_only_home
    # the same name in /etc hides the package's; a later name wins over an earlier one
    conf(etc, "tracenet-.service.d", "10-tmp.conf", "PrivateTmp=yes")
    conf(etc, "tracenet-runtime.service.d", "30-home.conf", "ProtectHome=yes")
    sb = unit_sandbox(unit, roots)[1]
    assert sb.private == ("/tmp", "/var/tmp") and sb.hidden == ("/home", "/root", "/run/user")
    assert unit_sandbox(unit, (etc,))[1].read_only_home is False   # only the roots given are read


def test_install_service_reads_the_drop_ins_already_installed(tmp_path):
    """A drop-in the robot already has (ProtectHome=read-only, as the warning itself advises)
    lets a venv under /home start: install-service does not warn about it then."""
    venv = fake_venv("/home/alice/py/bin")
    root = tmp_path / "r"
    cmd = [sys.executable, "-m", "tracenet.cli", "install-service", "--root", str(root), "--venv", str(venv)]
    first = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0 and "lies under /home/alice" in first.stderr, first.stderr
    d = root / "etc/systemd/system/tracenet-runtime.service.d"
    d.mkdir(parents=True)
    (d / "50-home.conf").write_text("[Service]\nProtectHome=read-only\n")
    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "lies under" not in again.stderr, again.stderr
    shutil.rmtree(venv.parent)


def test_run_check_warns_about_paths_the_service_cannot_reach(tmp_path, capsys):
    """A config valid for a shell (model in /tmp, stats into the repo) passes run --check, with a
    warning per path the service's sandbox hides or makes read-only."""
    from tracenet.cli import main

    import tempfile

    in_tmp = Path(tempfile.mkdtemp(dir="/tmp"))   # tmp_path need not be under /tmp (TMPDIR)
    model = save_model(in_tmp / "m.onnx", height=256, width=384)
    p = tmp_path / "runtime.toml"
    p.write_text(f'[model]\npath = "{model}"\nwarmup_runs = 1\n[camera]\nsource = "/dev/video0"\n'
                 f'[debug]\nstats_path = "/var/lib/tracenet/stats.json"\n')
    assert main(["run", "--config", str(p), "--check"]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"warning: model.path {model}: the service has its own empty /tmp"), err
    assert "stats_path" not in err and len(err.strip().splitlines()) == 1
    # a [can] channel the unit does not wait for
    p.write_text(p.read_text() + '[can]\ninterface = "socketcan"\nchannel = "can1"\n')
    assert main(["run", "--config", str(p), "--check"]) == 0
    err = capsys.readouterr().err
    assert 'warning: [can] channel = "can1", but' in err and "waits for can0" in err
    assert "install-service --can-interface can1" in err
    shutil.rmtree(in_tmp)
