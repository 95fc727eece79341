"""The one CLI: every subcommand has --help, and usage mistakes are one `error:` line, exit 2."""
import subprocess
import sys

import pytest

from tracenet.cli import _available_commands, build_parser, main

COMMANDS = [name for name, _ in _available_commands()]


def test_the_commands_the_readme_names_are_there():
    assert {"sim", "label", "train", "evaluate", "export", "run", "bench", "demo", "import"} <= set(COMMANDS)


@pytest.mark.parametrize("name", COMMANDS)
def test_every_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: tracenet {name}") and "--debug" in out


@pytest.mark.parametrize("argv, says", [
    (["label", "d", "--out", "o", "--max-distance", "nan"], "argument --max-distance: expected a finite number, got 'nan'"),
    (["train", "l", "--out", "o", "--lr", "inf"], "argument --lr: expected a finite number, got 'inf'"),
    (["evaluate", "m.onnx", "d", "--out", "o", "--threshold", "abc"], "argument --threshold: expected a number, got 'abc'"),
    (["label", "--out", "o"], "the following arguments are required: DRIVE"),
    (["nosuch"], "argument COMMAND: invalid choice: 'nosuch'"),
])
def test_a_usage_mistake_is_one_error_line(argv, says):
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", *argv], capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and r.stderr.startswith("error: ") and says in r.stderr, r.stderr
    assert "--help)" in r.stderr


@pytest.mark.parametrize("argv, says", [
    (["label", "d", "--out", "o", "--window", "0"], "--window must be positive"),
    (["label", "d", "--out", "o", "--window", "-1"], "--window must be positive"),
    (["label", "d", "--out", "o", "--straight-below", "-0.1"], "--straight-below must be positive"),
    (["label", "d", "--out", "o", "--min-turn-deg", "-5"], "--min-turn-deg must be 0 or more"),
    (["label", "d", "--out", "o", "--overlays", "-1"], "--overlays must be 0 (none) or more"),
    (["train", "l", "--out", "o", "--threads", "-1"], "--threads must be 0"),
    (["train", "l", "--out", "o", "--straight-keep", "-1"], "--straight-keep is a fraction"),
    (["train", "l", "--out", "o", "--straight-keep", "2"], "--straight-keep is a fraction"),
    (["train", "l", "--out", "o", "--freeze-blocks", "-1"], "--freeze-blocks must be 0 or more"),
    (["evaluate", "m.onnx", "d", "--out", "o", "--threads", "-1"], "--threads must be 0"),
    (["evaluate", "m.onnx", "d", "--out", "o", "--threshold", "-1"], "--threshold is a probability, in (0, 1)"),
    (["evaluate", "m.onnx", "d", "--out", "o", "--threshold", "0"], "--threshold is a probability"),
    (["evaluate", "m.onnx", "d", "--out", "o", "--threshold", "2"], "--threshold is a probability"),
    (["run", "--config", "c.toml", "--max-frames", "0"], "--max-frames must be at least 1"),
    (["run", "--config", "c.toml", "--duration", "-2"], "--duration must be positive"),
    (["show", "d", "--out", "o", "--mp4", "--fps", "0"], "--fps must be positive"),
    (["label", "d", "./d", "--out", "o"], "./d: the same drive as d, given twice"),
    (["bench", "--model", "m.onnx", "--drive", "d", "--threads", "0"], "--threads must be at least 1"),
    (["bench", "--model", "m.onnx", "--drive", "d", "--pull-at", "1", "--pull-for", "-1"],
     "--pull-for must be positive"),
    (["controller-sim", "--interface", "virtual", "--bitrate", "-5"], "--bitrate must be positive"),
    (["controller-sim", "--interface", "virtual", "--log", "nodir/c.jsonl"], "--log nodir/c.jsonl: no folder"),
    (["run", "--config", "c.toml", "--stats", "."], "--stats .: is a folder"),
])
def test_a_meaningless_number_is_refused_naming_the_option_before_any_work(argv, says, tmp_path, monkeypatch,
                                                                            capsys):
    # These used to run: --window clamped, --straight-below -0.1 turned straight into 'right',
    # a threshold of -1 scored 33 %, --max-frames 0 started the daemon; or ended in numpy's or
    # torch's words ("a bug: ..."). Nothing named here exists: the check comes first.
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {says}"), err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["sim", "--out", "o", "--small"], ["label", "d", "--out", "o"],
                                  ["train", "l", "--out", "o"], ["demo", "--out", "o", "--small"]])
def test_a_negative_seed_is_a_usage_mistake_naming_seed(argv, tmp_path, monkeypatch, capsys):
    # numpy's "expected non-negative integer" named no option; `tracenet demo` called it a bug
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main([*argv, "--seed", "-1"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "argument --seed: expected an integer >= 0, got '-1'" in err
    assert list(tmp_path.iterdir()) == []
    assert build_parser().parse_args([*argv, "--seed", "7"]).seed == 7


def test_label_into_a_file_is_refused_before_labelling(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "o").write_text("a file\n")
    assert main(["label", "d", "--out", "o"]) == 1  # the drive 'd' does not exist: the check came first
    assert capsys.readouterr().err == "error: --out o: is a file; the labels go into a folder\n"


def test_run_stats_may_name_a_folder_still_to_be_made(tmp_path, monkeypatch, capsys):
    # its writer (atomic_write_text) makes the folder, as the [debug] stats_path key always could
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--config", "c.toml", "--stats", "newdir/s.json"]) == 1
    err = capsys.readouterr().err
    assert "c.toml" in err and "--stats" not in err
