"""CLI commands with outputs they cannot write or inputs that are not what they seem: one error
line naming the file or option, found before the work, and nothing half-written left behind
(fixes from a review of the CLI, each failing before its fix)."""
import time

import pytest

from tests.drive_factory import make_drive
from tests.model_factory import write_painted_drive
from tracenet.cli import main

BINARY = b"\x08\x00\x12\x97\xff\xfe\x00 not text" * 8


def one_error(capsys, starts):
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {starts}"), err
    return err


def test_a_show_that_fails_midway_leaves_no_partial_mp4(tmp_path, capsys):
    drive = make_drive(tmp_path / "d", n_frames=5)
    (drive / "images" / "000003.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    assert main(["show", str(drive), "--out", str(out), "--mp4", "--every", "1"]) == 1
    assert "000003.png" in one_error(capsys, "")
    assert not list(out.glob("*.mp4")) and not list(out.glob(".*.mp4"))


@pytest.mark.parametrize("opt, where", [("--log", "folder"), ("--candump", "missing"), ("--summary-json", "missing"),
                                        ("--summary-json", "folder")])
def test_controller_sim_refuses_an_output_it_cannot_write_before_it_runs(tmp_path, capsys, opt, where):
    # it used to run the whole duration, then fail (or print two lines) and leave FILE.partial
    target = tmp_path / "out" if where == "folder" else tmp_path / "nodir" / "out.txt"
    if where == "folder":
        target.mkdir()
    assert main(["controller-sim", "--interface", "virtual", "--channel", f"outs-{tmp_path.name}",
                 "--duration", "0.3", "--quiet", opt, str(target)]) == 1
    one_error(capsys, f"{opt} {target}: ")
    assert not [p for p in tmp_path.rglob("*") if "partial" in p.name]


def test_controller_sim_still_writes_its_outputs(tmp_path):
    assert main(["controller-sim", "--interface", "virtual", "--channel", f"outs-ok-{tmp_path.name}",
                 "--duration", "0.3", "--quiet", "--log", str(tmp_path / "c.jsonl"), "--candump",
                 str(tmp_path / "c.log"), "--summary-json", str(tmp_path / "s.json")]) == 0
    assert all((tmp_path / n).is_file() for n in ("c.jsonl", "c.log", "s.json"))
    assert not [p for p in tmp_path.rglob("*") if "partial" in p.name]


def test_bench_says_at_once_why_the_daemon_did_not_start(tmp_path, capsys):
    # it waited the whole 120 s for READY=1, then said only "see daemon.log"
    drive = write_painted_drive(tmp_path / "d", [{"straight": (314, 150)}] * 4)
    model = tmp_path / "m.onnx"
    model.write_text("not a model\n")
    t0 = time.monotonic()
    assert main(["bench", "--model", str(model), "--drive", str(drive), "--seconds", "2", "--pull-at", "-1",
                 "--out", str(tmp_path / "b")]) == 1
    assert time.monotonic() - t0 < 60
    err = one_error(capsys, "the daemon exited before READY=1")
    assert str(model) in err and "not a loadable ONNX model" in err


@pytest.mark.parametrize("name", ["camera.yaml", "poses.txt", "images.txt", "truth.jsonl", "meta.yaml"])
def test_a_binary_file_under_a_drive_logs_name_is_named(tmp_path, capsys, name):
    # "error: 'utf-8' codec can't decode byte 0x97 in position 13" named no file
    drive = make_drive(tmp_path / "d", truth=True)
    (drive / name).write_bytes(BINARY)
    assert main(["check", str(drive)]) == 1
    assert "not UTF-8 text" in one_error(capsys, drive / name)


def test_binary_labels_files_are_named(tmp_path, capsys):
    index = tmp_path / "labels" / "labels-index.json"
    index.parent.mkdir()
    index.write_bytes(BINARY)
    assert main(["train", str(index), "--out", str(tmp_path / "train")]) == 1
    assert "not UTF-8 text" in one_error(capsys, index)
    drive, labels = make_drive(tmp_path / "d"), tmp_path / "labels.jsonl"
    labels.write_bytes(b'{"affordances": []}\n' + BINARY)
    assert main(["show", str(drive), "--out", str(tmp_path / "out"), "--labels", str(labels)]) == 1
    assert "not UTF-8 text" in one_error(capsys, labels)


def test_controller_sim_that_fails_midway_keeps_its_outputs_as_partial(tmp_path, capsys, monkeypatch):
    # they used to be renamed to their final names as if the run had ended well
    from firmware_bridge.controller import DriveController

    def broken(self, *a, **kw):
        raise OSError("bus went away")

    monkeypatch.setattr(DriveController, "run", broken)
    log, dump = tmp_path / "c.jsonl", tmp_path / "c.log"
    assert main(["controller-sim", "--interface", "virtual", "--channel", f"outs-fail-{tmp_path.name}",
                 "--duration", "0.3", "--quiet", "--log", str(log), "--candump", str(dump)]) == 1
    err = capsys.readouterr().err
    assert "bus went away" in err and "kept " in err
    assert not log.exists() and not dump.exists()
    assert (tmp_path / "c.jsonl.partial").is_file() and (tmp_path / "c.log.partial.log").is_file()
