"""The demo's stage runner: stages run through the real CLI, are skipped when current, redone when
their command changes, when an upstream stage was redone, or with --fresh; a failing stage stops
the run with its log's last line."""
import pytest

from runtime.errors import TraceNetError
from tests.drive_factory import make_drive
from tracenet.demo import Stage, run_stages


def flagged(drive, code=()):
    """One stage whose continue flag is --quick and whose replace flag is --debug: the flag a run
    printed says which way it ran."""
    return [Stage("down", ["check", str(drive)], [drive / "images.txt"], continue_args=["--quick"],
                  replace_args=["--debug"], code=code)]


def last_flag(capsys):
    """The last argument of the `[down] tracenet ...` line printed since the last call (None: skipped)."""
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[down] tracenet")]
    return line[0].split()[-1] if line else None


def stages(drive, out, quick=True):
    return [Stage("check", ["check", str(drive), *(["--quick"] if quick else [])], [drive / "poses.txt"]),
            Stage("check-again", ["check", "--quick", str(drive)], [drive / "images.txt"])]


def test_stages_run_then_skip_then_redo(tmp_path, capsys):
    drive = make_drive(tmp_path / "d")
    out = tmp_path / "out"
    first = run_stages(out, stages(drive, out))
    assert [s.skipped for s in first] == [False, False]
    assert "frames" in (out / "logs" / "check.log").read_text()  # the CLI's own output, logged
    again = run_stages(out, stages(drive, out))
    assert [s.skipped for s in again] == [True, True]
    changed = run_stages(out, stages(drive, out, quick=False))  # first stage's command changed
    assert [s.skipped for s in changed] == [False, False]  # ... and everything after it is redone
    fresh = run_stages(out, stages(drive, out), fresh=True)
    assert [s.skipped for s in fresh] == [False, False]


def test_failing_stage_stops_with_its_error(tmp_path):
    out = tmp_path / "out"
    bad = [Stage("check", ["check", str(tmp_path / "nope")], [tmp_path / "never"])]
    with pytest.raises(RuntimeError, match=r"stage 'check' failed \(exit 1\): error: .*nope") as e:
        run_stages(out, bad)
    assert isinstance(e.value, TraceNetError)  # the CLI prints it as an error, not "(a bug: ...)"
    import json                  # the failed stage's stamp stays pending: never taken as current
    assert json.loads((out / ".stages" / "check.json").read_text())["pending"] is True


@pytest.mark.parametrize("small", [True, False])
def test_every_planned_command_parses(tmp_path, small):
    """A renamed or removed flag in any subcommand breaks the demo: catch it here, not after 15 minutes."""
    from tracenet.cli import build_parser
    from tracenet.demo import plan

    parser = build_parser()
    for st in plan(tmp_path, small):
        args = parser.parse_args(st.args)
        assert args.command == st.args[0]


def test_a_stage_that_failed_is_not_skipped_on_its_old_stamp(tmp_path):
    """A stage redone after its upstream changed, and failing, must not be taken as current on the
    next run because of the stamp its earlier success left: its outputs are the old upstream's."""
    a, b = make_drive(tmp_path / "a"), make_drive(tmp_path / "b")
    out = tmp_path / "out"

    def chain(quick):
        return [Stage("up", ["check", str(a), *(["--quick"] if quick else [])], [a / "poses.txt"]),
                Stage("down", ["check", "--quick", str(b)], [b / "images.txt"])]

    run_stages(out, chain(True))
    (b / "poses.txt").write_text("not a pose file\n")   # the downstream stage now fails
    with pytest.raises(RuntimeError, match="stage 'down' failed"):
        run_stages(out, chain(False))                   # upstream redone, downstream fails
    with pytest.raises(RuntimeError, match="stage 'down' failed"):
        run_stages(out, chain(False))                   # upstream current: downstream is still not


def test_the_stage_flags_continue_unless_fresh_and_stay_out_of_the_stamp(tmp_path, capsys):
    """The training stage runs with --resume --overwrite (the trainer continues its own killed
    run and replaces another one), with --overwrite alone under --fresh; neither is part of
    the stamp's command, so adding them re-runs nothing."""
    a = make_drive(tmp_path / "a")
    out = tmp_path / "out"

    run_stages(out, flagged(a))
    assert last_flag(capsys) == "--quick"
    run_stages(out, flagged(a))
    assert last_flag(capsys) is None             # current: skipped
    (out / ".stages" / "down.json").unlink()     # as a run killed mid-stage leaves it
    run_stages(out, flagged(a))
    assert last_flag(capsys) == "--quick"
    run_stages(out, flagged(a), fresh=True)
    assert last_flag(capsys) == "--debug"
    stamp = (out / ".stages" / "down.json").read_text()
    assert '"--debug"' not in stamp and '"--quick"' not in stamp


def test_a_stage_whose_code_changed_starts_over_and_other_code_does_not_count(tmp_path, capsys):
    """The stamp holds a hash of the stage's source: a changed module reruns the stage with its
    replace flags (a finished run of older code is not continued); Python's bytecode cache and
    anything outside the stage's code do not count."""
    a = make_drive(tmp_path / "a")
    out, root = tmp_path / "out", tmp_path / "src"
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "sub" / "mod.py").write_text("X = 1\n")
    (root / "pkg" / "__pycache__").mkdir()
    (root / "other.py").write_text("Y = 1\n")

    run_stages(out, flagged(a, ("pkg",)), root=root)
    assert last_flag(capsys) == "--quick"
    (root / "pkg" / "__pycache__" / "mod.cpython-311.pyc").write_bytes(b"\0")
    (root / "other.py").write_text("Y = 2\n")
    assert run_stages(out, flagged(a, ("pkg",)), root=root)[0].skipped
    (root / "pkg" / "sub" / "mod.py").write_text("X = 2\n")
    capsys.readouterr()
    redone = run_stages(out, flagged(a, ("pkg",)), root=root)
    printed = capsys.readouterr().out
    assert not redone[0].skipped and "its code changed since it ran (pkg): starting over" in printed
    assert [ln for ln in printed.splitlines() if ln.startswith("[down] tracenet")][0].endswith("--debug")
    assert run_stages(out, flagged(a, ("pkg",)), root=root)[0].skipped   # the new stamp holds the new hash


def test_a_killed_stage_continues_only_under_the_code_it_ran(tmp_path, capsys):
    """A stage killed mid-run leaves its pending stamp: the next run continues it (continue flags)
    under the same code, starts over (replace flags) under changed code, and never skips it."""
    import json

    a = make_drive(tmp_path / "a")
    out, root = tmp_path / "out", tmp_path / "src"
    (root / "pkg").mkdir(parents=True)
    (root / "pkg" / "mod.py").write_text("X = 1\n")

    run_stages(out, flagged(a, ("pkg",)), root=root)
    stamp = out / ".stages" / "down.json"
    finished = json.loads(stamp.read_text())
    assert "pending" not in finished and finished["seconds"] >= 0
    killed = {"args": finished["args"], "code": finished["code"], "pending": True}  # what a kill leaves
    stamp.write_text(json.dumps(killed))
    last_flag(capsys)
    assert not run_stages(out, flagged(a, ("pkg",)), root=root)[0].skipped and last_flag(capsys) == "--quick"
    stamp.write_text(json.dumps(killed))
    (root / "pkg" / "mod.py").write_text("X = 2\n")
    assert not run_stages(out, flagged(a, ("pkg",)), root=root)[0].skipped and last_flag(capsys) == "--debug"


@pytest.mark.parametrize("damage", ['{"args": [', "[1, 2]", "\xff\xfe"])
def test_a_damaged_stamp_just_reruns_the_stage(tmp_path, capsys, damage):
    a = make_drive(tmp_path / "a")
    out = tmp_path / "out"
    chain = [Stage("down", ["check", str(a)], [a / "images.txt"])]
    run_stages(out, chain)
    (out / ".stages" / "down.json").write_bytes(damage.encode("latin-1"))
    assert not run_stages(out, chain)[0].skipped
    (out / ".stages" / "down.json").write_bytes(damage.encode("latin-1"))
    assert not run_stages(out, chain, fresh=True)[0].skipped
    assert run_stages(out, chain)[0].skipped


def test_a_stamp_from_before_code_hashing_says_so(tmp_path, capsys):
    import json

    a = make_drive(tmp_path / "a")
    out = tmp_path / "out"
    chain = [Stage("down", ["check", str(a)], [a / "images.txt"], code=("tracenet/cli.py",))]
    run_stages(out, chain)
    stamp = out / ".stages" / "down.json"
    old = json.loads(stamp.read_text())
    del old["code"]
    stamp.write_text(json.dumps(old))
    capsys.readouterr()
    assert not run_stages(out, chain)[0].skipped
    assert "[down] its stamp predates code hashing: starting over" in capsys.readouterr().out


def test_code_hash_counts_package_data_not_bytecode(tmp_path):
    from tracenet.demo import code_hash

    (tmp_path / "pkg" / "__pycache__").mkdir(parents=True)
    (tmp_path / "pkg" / "layout.dbc").write_text("BO_ 1\n")
    h0 = code_hash(("pkg",), tmp_path)
    (tmp_path / "pkg" / "__pycache__" / "m.cpython-311.pyc").write_bytes(b"\0")
    assert code_hash(("pkg",), tmp_path) == h0
    (tmp_path / "pkg" / "layout.dbc").write_text("BO_ 2\n")
    assert code_hash(("pkg",), tmp_path) != h0


def test_code_hash_sees_added_and_removed_modules(tmp_path):
    from tracenet.demo import code_hash

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("A = 1\n")
    h0 = code_hash(("pkg",), tmp_path)
    (tmp_path / "pkg" / "b.py").write_text("")
    h1 = code_hash(("pkg",), tmp_path)
    (tmp_path / "pkg" / "b.py").unlink()
    assert h0 != h1 and code_hash(("pkg",), tmp_path) == h0
    assert code_hash(("pkg/a.py",), tmp_path) != code_hash(("pkg/gone.py",), tmp_path)


def test_every_planned_stage_names_code_that_exists():
    from tracenet.demo import PACKAGES_ROOT, plan

    for st in plan(PACKAGES_ROOT / "runs-never-written", small=False):
        assert st.code, st.name
        for rel in st.code:
            assert (PACKAGES_ROOT / rel).exists(), (st.name, rel)


def test_stages_import_the_hashed_packages_not_the_working_directory(tmp_path, monkeypatch):
    """A folder named like the CLI's package in the working directory must not be what a stage
    runs: the stage would run code the stamp's hash never saw."""
    a = make_drive(tmp_path / "a")
    (tmp_path / "cwd" / "tracenet").mkdir(parents=True)
    (tmp_path / "cwd" / "tracenet" / "__init__.py").write_text("raise SystemExit('imported the working directory')\n")
    monkeypatch.chdir(tmp_path / "cwd")
    stages = run_stages(tmp_path / "out", [Stage("check", ["check", "--quick", str(a)], [a / "images.txt"])])
    assert not stages[0].skipped and "frames" in stages[0].log.read_text()
