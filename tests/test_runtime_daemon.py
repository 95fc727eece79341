"""The daemon end to end on a python-can virtual bus: commands from painted drives, and each fault
(camera absent at start, unplugged mid-run, stale and corrupt frames, inference errors, CAN failures)
with the rule that the controller always has a fresh command or an explicit stop."""
import shutil
import time

import numpy as np
import pytest

from tests.model_factory import save_model, white_frame, write_painted_drive
from runtime.daemon import Daemon
from tests.runtime_harness import BusTap, DaemonThread, channel_name, make_config, run_to_end

H, W = 256, 384
LEFT, STRAIGHT, RIGHT = (64, 160), (192, 48), (320, 160)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return save_model(tmp_path_factory.mktemp("m") / "m.onnx", height=H, width=W)


def drive(path, frames, fps=25.0):
    return write_painted_drive(path, frames, fps=fps, width=W, height=H)


def test_commands_follow_intent_and_drivable_directions(tmp_path, model):
    ch = channel_name()
    frames = [{"left": LEFT, "straight": STRAIGHT}] * 15 + [{"straight": STRAIGHT, "right": RIGHT}] * 15 + \
             [{"right": RIGHT}] * 15
    cfg = make_config(model, drive(tmp_path / "d", frames), ch)
    tap = BusTap(ch, intent="left")
    try:
        tap.wait_for(lambda: tap.of("NavigatorIntent") is not None, what="tap")
        time.sleep(0.15)  # the daemon starts with a fresh intent on the bus
        with DaemonThread(cfg) as d:
            d.thread.join(10)
        assert d.rc == 0 and d.error is None and "end of source" in d.daemon.stop_reason
        time.sleep(0.05)
    finally:
        tap.close()
    st = d.daemon.stats()
    # every frame is either processed or, on a loaded machine, superseded by a newer one
    # before the loop got to it (never more than a couple here)
    c = st["counts"]
    assert c["processed"] + c["superseded"] == 45 and c["superseded"] <= 3 and st["camera"]["missed"] == 0
    cmds = [c for _, c in tap.commands()]
    assert tap.rx.rejected == 0  # every frame passes the controller's E2E checks
    assert len(cmds) >= 45 and cmds[-1].direction == "stop"  # shutdown ends with a stop
    driving = [c.direction for c in cmds[:-1] if c.direction != "stop" or c.drivable]
    # k-of-n = 3 of 5: from the third frame of a segment the filtered directions take over
    assert driving.count("left") >= 11 and driving.count("straight") >= 10
    assert "right" not in driving  # right is drivable but nobody wants it; straight wins, then stop
    tail = [c for c in cmds[-10:-1]]
    assert all(c.direction == "stop" and c.drivable == 4 for c in tail)  # only right left: stop
    left_cmd = next(c for c in cmds if c.direction == "left")
    assert left_cmd.distance_m == pytest.approx(6.0, abs=0.01) and left_cmd.confidence > 0.9 and left_cmd.valid
    # affordances: bearings from the drive's camera, positive to the left
    affs = [a for name in ("AffordanceLeft", "AffordanceRight") for _, a in tap.of(name) if a.exists]
    assert {a.direction for a in affs} == {"left", "right"}
    assert all((a.bearing_deg > 10) if a.direction == "left" else (a.bearing_deg < -10) for a in affs)
    # heartbeat at its own 10 Hz, whatever the frames do
    beats = tap.heartbeats()
    span = beats[-1][0] - beats[0][0]
    assert 9.0 * span - 2 <= len(beats) <= 11.0 * span + 2
    assert any(b.state == "running" and 20 <= b.rate_hz <= 30 for _, b in beats)


def test_camera_absent_at_start_then_plugged_in(tmp_path, model):
    ch = channel_name()
    source = tmp_path / "camera"
    cfg = make_config(model, source, ch, camera={"loop": True})
    tap = BusTap(ch)
    try:
        with DaemonThread(cfg) as d:
            tap.wait_for(lambda: tap.commands(), 5.0, "a first command")
            t_first = tap.commands()[0][0]
            time.sleep(0.5)
            before = tap.commands()
            assert all(c.direction == "stop" and c.valid for _, c in before)
            assert len(tap.commands(t_first)) >= 8  # stops at the frame rate while there is nothing to see
            # (the very first heartbeat, before the model is loaded, says "starting")
            beats = [b for _, b in tap.heartbeats(t_first + 0.1)]
            assert beats and all(b.state == "fault" and "camera_lost" in b.faults for b in beats)
            assert d.daemon.counts["processed"] == 0
            staged = drive(tmp_path / "staging", [{"straight": STRAIGHT}] * 20)
            shutil.move(staged, source)  # the camera appears
            t_plug = time.monotonic()
            tap.wait_for(lambda: any(c.direction == "straight" for _, c in tap.commands(t_plug)), 3.0,
                         "driving after the camera appeared")
            tap.wait_for(lambda: any(b.state == "running" for _, b in tap.heartbeats(t_plug)), 3.0, "running")
            d.stop()
    finally:
        tap.close()
    assert tap.commands()[-1][1].direction == "stop"
    assert any("camera not available" in m for m in d.logs)


def test_camera_unplugged_mid_run_stops_within_100ms_and_recovers(tmp_path, model):
    ch = channel_name()
    source = drive(tmp_path / "camera", [{"straight": STRAIGHT}] * 25)
    cfg = make_config(model, source, ch, camera={"loop": True})
    tap = BusTap(ch)
    try:
        with DaemonThread(cfg) as d:
            tap.wait_for(lambda: any(c.direction == "straight" for _, c in tap.commands()), 5.0, "driving")
            time.sleep(0.2)
            shutil.move(source, tmp_path / "unplugged")
            t_fault = time.monotonic()
            time.sleep(0.7)
            during = tap.commands(t_fault)
            first_stop = next(t for t, c in during if c.direction == "stop")
            assert first_stop - t_fault <= 0.100, f"stop came {1e3 * (first_stop - t_fault):.0f} ms after the fault"
            late = [c for t, c in during if t > first_stop]
            assert late and all(c.direction == "stop" for c in late)  # and it keeps coming
            gaps = np.diff([t for t, _ in during])
            assert gaps.max() < 0.1  # the controller is never left without a command (its timeout: 200 ms)
            assert any(b.state == "fault" and "camera_lost" in b.faults for _, b in tap.heartbeats(t_fault))
            shutil.move(tmp_path / "unplugged", source)
            t_back = time.monotonic()
            tap.wait_for(lambda: any(c.direction == "straight" for _, c in tap.commands(t_back)), 3.0,
                         "driving after replug")
            d.stop()
    finally:
        tap.close()
    st = d.daemon.stats()
    assert st["camera"]["losses"] >= 1 and st["camera"]["opens"] >= 2 and st["camera"]["missed"] > 0


def test_stale_frames_are_never_driven_on(tmp_path, model):
    from runtime.sdnotify import Notifier

    ch = channel_name()
    # deadline 0.5 ms: every frame is older than that once read and decoded
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 12), ch,
                      deadline={"stale_frame_ms": 0.5})
    sock, addr = _notify_socket(tmp_path)
    d, tap = run_to_end(cfg, ch, timeout=5, notifier=Notifier(addr, env={"WATCHDOG_USEC": "1000000"}))
    st = d.daemon.stats()
    assert st["counts"]["processed"] == 0 and st["counts"]["stale"] >= 10
    assert all(c.direction == "stop" for _, c in tap.commands())
    assert any("stale_frame" in b.faults for _, b in tap.heartbeats())
    msgs = _drain(sock)
    assert not any("READY=1" in m or "WATCHDOG=1" in m for m in msgs)  # never ready, never petted
    assert any("STOPPING=1" in m for m in msgs)  # ...and the notifier was heard (not a silent socket)


def test_corrupt_and_empty_frames_are_skipped(tmp_path, model):
    ch = channel_name()
    root = drive(tmp_path / "d", [{"straight": STRAIGHT}] * 20)
    (root / "images" / "000005.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    (root / "images" / "000006.png").write_bytes(b"")
    (root / "images" / "000007.png").write_bytes(np.random.default_rng(0).bytes(5000))
    cfg = make_config(model, root, ch)
    d, tap = run_to_end(cfg, ch, timeout=6, settle=0)
    st = d.daemon.stats()
    assert d.rc == 0 and st["camera"]["corrupt"] == 3 and st["counts"]["processed"] == 17


def test_inference_errors_stop_then_recover(tmp_path):
    import cv2

    ch = channel_name()
    model = save_model(tmp_path / "trap.onnx", height=H, width=W, fail_on_white=True)
    root = drive(tmp_path / "d", [{"straight": STRAIGHT}] * 30)
    for i in (10, 11, 12, 13):
        cv2.imwrite(str(root / "images" / f"{i:06d}.png"), white_frame(H, W))
    cfg = make_config(model, root, ch, deadline={"fault_hold_s": 0.2})
    d, tap = run_to_end(cfg, ch, timeout=6)
    st = d.daemon.stats()
    assert d.rc == 0 and st["counts"]["model_errors"] == 4 and st["counts"]["processed"] == 26
    cmds = [c.direction for _, c in tap.commands()]
    first_stop = cmds.index("stop", cmds.index("straight"))
    assert cmds[first_stop:first_stop + 4] == ["stop"] * 4  # each failed frame is covered by a stop
    assert "straight" in cmds[first_stop + 4:]  # and driving resumes
    states = [b.state for _, b in tap.heartbeats()]
    assert "fault" in states and states.index("running") < states.index("fault") < len(states) - 1 - \
        states[::-1].index("running")
    assert sum("inference failed" in m for m in d.logs) <= 2  # logged, not spammed per frame


def test_can_send_failures_degrade_and_reopen(tmp_path, model):
    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 25), ch,
                      camera={"loop": True}, can={"reopen_after": 5})
    tap = BusTap(ch)
    try:
        with DaemonThread(cfg) as d:
            tap.wait_for(lambda: len(tap.commands()) > 10, 5.0, "commands")
            d.daemon.link.bus.shutdown()  # the bus goes away under the daemon: every send fails
            t_fail = time.monotonic()
            tap.wait_for(lambda: d.daemon.link.counts["reopens"] >= 1, 3.0, "reopen")
            tap.wait_for(lambda: len(tap.commands(t_fail + 0.05)) > 5, 3.0, "commands after reopen")
            tap.wait_for(lambda: any("can_error" in b.faults for _, b in tap.heartbeats(t_fail)), 2.0,
                         "can_error in the heartbeat")
            d.stop()
    finally:
        tap.close()
    counts = d.daemon.link.counts
    assert counts["failed"] >= 5 and counts["reopens"] >= 1 and d.daemon.counts["processed"] > 15
    assert any("reopening the bus" in m for m in d.logs)


def test_no_bus_at_all_never_crashes(tmp_path, model):
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 10), "unused",
                      can={"interface": "socketcan", "channel": "tracenet-none0"})
    with DaemonThread(cfg) as d:
        d.thread.join(6)
    assert d.rc == 0 and d.error is None
    st = d.daemon.stats()
    assert st["counts"]["processed"] == 10 and st["can"]["sent"] == 0 and st["can"]["failed"] > 0
    assert any("cannot open the CAN bus" in m for m in d.logs)


def test_untrusted_intent_frames_are_validated(tmp_path, model):
    import can

    from firmware_bridge.frames import navigator_intent

    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT, "right": RIGHT}] * 30), ch)
    tap = BusTap(ch)
    try:
        with DaemonThread(cfg) as d:
            tap.wait_for(lambda: len(tap.commands()) > 3, 5.0, "commands")
            for i in range(10):  # "right", with a broken CRC: must be ignored
                m = navigator_intent("right", i)
                m.data[0] ^= 0xFF
                tap.bus.send(m)
                tap.bus.send(can.Message(arbitration_id=0x130, data=b"\x01\x02", is_extended_id=False))
                time.sleep(0.02)
            ignored = [c.direction for _, c in tap.commands()]
            t_err = time.monotonic()
            tap.bus.send(can.Message(is_error_frame=True, arbitration_id=0, data=b""))  # a bus error report
            tap.wait_for(lambda: any("can_error" in b.faults for _, b in tap.heartbeats(t_err)), 2.0,
                         "can_error after an error frame")
            tap.intent = "right"  # now a valid one
            t_valid = time.monotonic()
            tap.wait_for(lambda: any(c.direction == "right" for _, c in tap.commands(t_valid)), 3.0, "right")
            d.stop()
    finally:
        tap.close()
    assert "right" not in ignored
    kinds = d.daemon.stats()["can_rx"]["kinds"]
    assert kinds["bad_crc"] == 10 and kinds["bad_length"] == 10 and kinds["error_frame"] == 1
    assert d.daemon.link.counts["error_frames"] == 1


def test_max_frames(tmp_path, model):
    cfg = make_config(model, drive(tmp_path / "d", [{}] * 30), channel_name(), camera={"loop": True})
    with DaemonThread(cfg, max_frames=7) as d:
        d.thread.join(5)
    assert d.rc == 0 and d.daemon.counts["processed"] == 7


def _notify_socket(tmp_path):
    import socket

    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    addr = str(tmp_path / "notify.sock")
    sock.bind(addr)
    sock.setblocking(False)
    return sock, addr


def _drain(sock):
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_debug_candump_and_snapshots(tmp_path, model):
    import can
    import cv2

    from firmware_bridge.frames import parse

    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"left": LEFT, "straight": STRAIGHT}] * 30), ch,
                      debug={"candump_log": str(tmp_path / "can.log"), "snapshot_dir": str(tmp_path / "snap"),
                             "snapshot_every_s": 0.2, "snapshot_keep": 3})
    tap = BusTap(ch, intent="left")
    try:
        with DaemonThread(cfg) as d:
            d.thread.join(6)
    finally:
        tap.close()
    assert d.rc == 0
    recorded = list(can.CanutilsLogReader(str(tmp_path / "can.log")))
    names = {type(parse(m)).__name__ for m in recorded}
    assert {"TurnCommand", "Affordance", "Heartbeat", "NavigatorIntent"} <= names  # both directions
    sent_turns = [parse(m) for m in recorded if type(parse(m)).__name__ == "TurnCommand"]
    assert len(sent_turns) == len(tap.commands()) and sent_turns[-1].direction == "stop"
    snaps = sorted((tmp_path / "snap").glob("snapshot-*.jpg"))
    assert 0 < len(snaps) <= 3  # at most one per 0.2 s, only the newest 3 kept
    img = cv2.imread(str(snaps[-1]))
    assert img.shape == (H, W, 3)


def test_non_finite_model_outputs_are_a_model_error(tmp_path):
    ch = channel_name()
    model = save_model(tmp_path / "nan.onnx", height=H, width=W, distances=(float("nan"), 6.0, 8.0))
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 10), ch)
    d, tap = run_to_end(cfg, ch, timeout=5)
    assert d.rc == 0 and d.daemon.counts["model_errors"] == 10 and d.daemon.counts["processed"] == 0
    assert tap.commands() and all(c.direction == "stop" for _, c in tap.commands())


def test_python_can_own_configuration_is_honoured(tmp_path, model, monkeypatch):
    from runtime.config import parse_config

    ch = channel_name()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")  # no bus keys in [can]: python-can's env config applies
    monkeypatch.setenv("CAN_CHANNEL", ch)
    cfg = parse_config({"model": {"path": str(model), "warmup_runs": 1},
                        "camera": {"source": str(drive(tmp_path / "d", [{"straight": STRAIGHT}] * 8))}}, "test")
    assert cfg.can.bus == {}
    d, tap = run_to_end(cfg, ch, timeout=5)
    assert d.rc == 0 and len(tap.commands()) >= 8 and tap.commands()[-1][1].direction == "stop"


def test_a_slow_camera_gets_no_stop_between_frames(tmp_path, model):
    """8 fps (125 ms between frames, the default stale_frame_ms 100; the slowest the config
    allows is above 7.5): the no-fresh-frame deadline is 1.5 frame periods, so the controller sees
    one command per frame and no stop between them; a frame's own age is still held to
    stale_frame_ms (none is stale here)."""
    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 12, fps=8.0), ch, camera={"fps": 8.0})
    tap = BusTap(ch, intent="straight")
    try:
        tap.wait_for(lambda: tap.of("NavigatorIntent") is not None, what="tap")
        with DaemonThread(cfg) as d:
            d.thread.join(8)
        time.sleep(0.05)
    finally:
        tap.close()
    assert d.rc == 0 and d.daemon.counts["processed"] + d.daemon.counts["superseded"] == 12
    assert d.daemon.counts["deadline_misses"] == 0 and d.daemon.counts["stale"] == 0
    dirs = [c.direction for _, c in tap.commands()]
    first = dirs.index("straight")
    # from the first straight (k-of-n needs a few frames) to the shutdown stop: straight only
    assert dirs[first:-1] == ["straight"] * (len(dirs) - 1 - first) and dirs[-1] == "stop"


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="no /dev/full on this system")
def test_a_frame_log_on_a_full_disk_is_turned_off_not_a_stop(tmp_path, model):
    """debug.frame_log on a full disk (/dev/full): the command is already sent, so the log is
    turned off with one line, and no frame gets a stop for it."""
    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 30), ch,
                      debug={"frame_log": "/dev/full"})
    tap = BusTap(ch, intent="straight")
    try:
        tap.wait_for(lambda: tap.of("NavigatorIntent") is not None, what="tap")
        with DaemonThread(cfg) as d:
            d.daemon._frame_log_buffering = 1   # line-buffered: the disk is full from the first line
            d.thread.join(8)
        time.sleep(0.05)
    finally:
        tap.close()
    assert d.rc == 0 and d.error is None and d.daemon.counts["loop_errors"] == 0
    assert sum("frame log /dev/full" in m and "frame log off" in m for m in d.logs) == 1
    dirs = [c.direction for _, c in tap.commands()]
    first = dirs.index("straight")
    assert dirs[first:-1] == ["straight"] * (len(dirs) - 1 - first)


def test_a_drive_log_at_another_rate_than_camera_fps_is_refused(tmp_path, model):
    """A drive log plays at its own timestamps while the daemon's frame deadlines follow
    [camera] fps: a 10 fps log under fps = 25 had the daemon stop the robot between every two
    frames. It is refused at start (and by run --check), naming both rates; the last command
    on the bus is still a stop."""
    from runtime.config import ConfigError
    from tracenet.cli import main

    ch = channel_name()
    cfg = make_config(model, drive(tmp_path / "d", [{"straight": STRAIGHT}] * 10, fps=10.0), ch)
    tap = BusTap(ch)
    try:
        with pytest.raises(ConfigError, match=r"fps = 25, but the drive log .* plays at its own 10 fps"):
            Daemon(cfg, max_frames=5).run()
        tap.wait_for(lambda: tap.commands(), what="the stop at shutdown")
    finally:
        tap.close()
    assert tap.commands()[-1][1].direction == "stop"
    conf = tmp_path / "runtime.toml"
    conf.write_text(f'[model]\npath = "{model}"\nwarmup_runs = 1\n[camera]\nsource = "{tmp_path / "d"}"\n')
    assert main(["run", "--config", str(conf), "--check"]) == 1
    conf.write_text(conf.read_text() + "fps = 10.0\n")
    assert main(["run", "--config", str(conf), "--check"]) == 0
