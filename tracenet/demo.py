"""`tracenet demo`: the main job end to end on the synthetic campus, resumable.

    campus ─► labels ─► train ─► export ─► evaluate ─► bench ─► report.md

Each stage runs the real CLI in a subprocess (what a user would type) and leaves a stamp
(`.stages/<name>.json`) holding its command and a hash of the source it runs, written as
*pending* before the stage starts and *finished* after it succeeded.  A stage whose finished
stamp matches its command and its source, whose outputs exist, and whose upstream stages were
not redone in this run is skipped; a stage whose source changed since its stamp (finished, or
pending after a kill) starts over (a checked-out change to the trainer must not be answered
with the old model, nor with a killed run of it continued); `--fresh` redoes everything.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from runtime.errors import TraceNetError
from runtime.files import atomic_write_text


class StageFailed(TraceNetError, RuntimeError):
    """A stage's own command failed (its last line says why: bad input, a full disk, ...); the
    CLI prints it as an error, not as a bug in the demo."""


@dataclass
class Stage:
    name: str
    args: list                  # tracenet CLI arguments
    outputs: list               # paths that must exist afterwards
    seconds: float = 0.0
    skipped: bool = False
    log: Path = field(default=None)
    # appended when the stage runs / when it runs under --fresh; not part of the stamp's command
    continue_args: list = field(default_factory=list)
    replace_args: list = field(default_factory=list)
    # the source its result depends on: folders or files, relative to the installed packages'
    # root (over-inclusive on purpose: an extra rerun costs minutes, a stale result misleads)
    code: tuple = ()


# every stage runs through the CLI's parser and its shared argument types
CLI = ("tracenet/cli.py", "tracenet/commands/__init__.py")

# where the packages live: the repository in an editable install, site-packages otherwise
PACKAGES_ROOT = Path(__file__).resolve().parent.parent


def _source_files(base: Path) -> list:
    """The files a package folder runs from: its modules and its data (the DBC, the C sources),
    not the bytecode Python caches beside them."""
    return sorted(f for f in base.rglob("*") if f.is_file() and "__pycache__" not in f.parts
                  and f.suffix != ".pyc")


def code_hash(paths, root: Path = PACKAGES_ROOT) -> str:
    """sha256 over the relative names and bytes of every source file under paths (folders or
    files); a path that does not exist counts as its name only, so a removed module changes it."""
    h = hashlib.sha256()
    for rel in sorted(paths):
        base = root / rel
        files = _source_files(base) if base.is_dir() else [base] if base.is_file() else []
        h.update(f"{rel}:{len(files)}\0".encode())
        for f in files:
            h.update(f"{f.relative_to(root).as_posix()}\0".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


ALT_ROUTES = 6  # measured: docs/benchmarks.md, "Labels completed across drives"


def plan(out: Path, small: bool, seed: int = 0) -> list:
    campus, labels, traind = out / "campus", out / "labels", out / "train"
    n_demo = 3 if small else 5
    demos = [str(campus / f"demo_{i:02d}") for i in range(n_demo)]
    held_out = Path(demos[-1]).name
    test = str(campus / "test_00")
    # the full run also records drives that leave the demo route's junctions by their other
    # branches (labels completed across drives: docs/labels.md); the small smoke run does not
    n_alt = 0 if small else ALT_ROUTES
    alts = [str(campus / f"alt_{i:02d}") for i in range(n_alt)]
    sim = ["sim", "--out", str(campus), "--seed", str(seed), "--demo-drives", str(n_demo)]
    if small:
        sim.append("--small")
    if n_alt:
        sim += ["--alt-routes", str(n_alt)]
    epochs, steps = (4, 25) if small else (10, 50)
    model = out / "model.onnx"
    return [
        Stage("campus", sim, [campus / "world.json", Path(test) / "truth.jsonl",
                              *[Path(a) / "truth.jsonl" for a in alts]],
              code=("train/sim", "runtime", *CLI, "tracenet/commands/sim.py")),
        # known negatives on the robot's own turn and just past the horizon, with the positives
        # weighed back to the 0.9 operating point (docs/benchmarks.md, "Where the truth switches")
        Stage("labels", ["label", *demos, *alts, "--out", str(labels), "--seed", str(seed),
                         "--absent-on-turn", "opposite", "--absent-beyond-horizon", "10",
                         "--absent-beyond-classes", "turns"],
              [labels / "labels-index.json"], code=("train/labels", "runtime", *CLI, "tracenet/commands/label.py")),
        Stage("train", ["train", str(labels), "--out", str(traind), "--hold-out", held_out, "--epochs",
                        str(epochs), "--steps", str(steps), "--seed", str(seed), "--quiet", "--lr", "5e-4",
                        "--backbone", "efficientnet_lite0", "--pretrained", "imagenet", "--freeze-blocks", "3",
                        "--trunk-blocks", "10", "--augment", "strong", "--zone-negatives",
                        "--photometric-norm", "standardise", "--ml-pos-weight", "2"],
              [traind / "last.pt"],
              # the trainer continues the run there when it is this one (a killed stage: same
              # options and labels) and replaces it otherwise; --fresh always starts over
              continue_args=["--resume", "--overwrite"], replace_args=["--overwrite"],
              code=("train", "runtime", *CLI, "tracenet/commands/train.py")),
        Stage("export", ["export", str(traind / "last.pt"), "--out", str(model)], [model],
              code=("export", "train", "runtime", *CLI, "tracenet/commands/export.py")),
        Stage("evaluate", ["evaluate", str(traind / "last.pt"), demos[-1], test, "--out", str(out / "eval"),
                           "--quiet", "--every", "3" if small else "2"],
              [out / "eval" / "evaluation.json"], code=("train", "runtime", *CLI, "tracenet/commands/evaluate.py")),
        Stage("bench", ["bench", "--model", str(model), "--drive", test, "--out", str(out / "bench"),
                        *(["--seconds", "20"] if small else ["--seconds", "60"])],
              [out / "bench" / "bench.json"],
              code=("runtime", "firmware_bridge", *CLI, "tracenet/commands/bench.py")),
    ]


def _stamp(out: Path, stage: Stage) -> Path:
    return out / ".stages" / f"{stage.name}.json"


def _child_env() -> dict:
    """The stages import the packages this process hashed: not a checkout that happens to be the
    working directory (PYTHONSAFEPATH), and this source tree first when it is one (run from a
    checkout without installing it)."""
    env = {**os.environ, "PYTHONSAFEPATH": "1"}
    if (PACKAGES_ROOT / "pyproject.toml").is_file():
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PACKAGES_ROOT), env.get("PYTHONPATH")) if p)
    return env


def _read_stamp(path: Path):
    """The stamp's dict, or None when there is none or it is damaged (then the stage just runs)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return old if isinstance(old, dict) else None


def run_stages(out: Path, stages, fresh: bool = False, python=sys.executable,
               root: Path = PACKAGES_ROOT) -> list:
    upstream_redone = False
    for st in stages:
        stamp = _stamp(out, st)
        code = code_hash(st.code, root)
        old = None if fresh else _read_stamp(stamp)
        code_changed = old is not None and old.get("code") != code
        current = (old is not None and not old.get("pending") and old.get("args") == st.args
                   and not code_changed and all(Path(p).exists() for p in st.outputs))
        if not upstream_redone and current:
            st.skipped = True
            print(f"[{st.name}] up to date, skipped", flush=True)
            continue
        if code_changed and not upstream_redone:
            why = ("its stamp predates code hashing" if old.get("code") is None
                   else f"its code changed since it ran ({', '.join(st.code)})")
            print(f"[{st.name}] {why}: starting over", flush=True)
        # a run of older code, finished or killed, must not be continued: it starts over, as
        # under --fresh
        args = [*st.args, *(st.replace_args if fresh or code_changed else st.continue_args)]
        print(f"[{st.name}] tracenet {' '.join(args)}", flush=True)
        # the pending stamp replaces the old one first: a run that fails now must not leave it
        # vouching for outputs of an older upstream (the next run would skip this stage on it),
        # and a run killed now is known to be of this code
        stamp.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(stamp, json.dumps({"args": st.args, "code": code, "pending": True}))
        st.log = out / "logs" / f"{st.name}.log"
        st.log.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        with open(st.log, "w") as log:
            proc = subprocess.Popen([python, "-m", "tracenet.cli", *args], stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1, env=_child_env())
            for line in proc.stdout:  # progress goes to the terminal and to the log
                log.write(line)
                if "\r" not in line:
                    sys.stdout.write(f"  {line}")
            rc = proc.wait()
        st.seconds = time.time() - t0
        if rc != 0:
            tail = st.log.read_text().strip().splitlines()[-1:] or ["(no output)"]
            raise StageFailed(f"stage '{st.name}' failed (exit {rc}): {tail[0]} — full log: {st.log}")
        missing = [str(p) for p in st.outputs if not Path(p).exists()]
        if missing:
            raise StageFailed(f"stage '{st.name}' did not write {', '.join(missing)}")
        atomic_write_text(stamp, json.dumps({"args": st.args, "code": code, "seconds": st.seconds,
                                             "finished": time.time()}))
        upstream_redone = True
        print(f"[{st.name}] done in {st.seconds:.0f} s", flush=True)
    return stages
