"""The one CLI: every subcommand has --help, and usage mistakes are one `error:` line, exit 2."""
import subprocess
import sys

import pytest

from tracenet.cli import _available_commands, main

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
