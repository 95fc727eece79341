"""`tracenet demo`: the main job end to end on the synthetic campus, resumable.

    campus ─► labels ─► train ─► export ─► evaluate ─► bench ─► report.md

Each stage runs the real CLI in a subprocess (what a user would type) and leaves a stamp
(`.stages/<name>.json`) holding its command and a hash of the Python source it runs.  A stage
whose stamp matches its command and its source, whose outputs exist, and whose upstream stages
were not redone in this run is skipped; a stage whose source changed starts over (a checked-out
change to the trainer must not be answered with the old model); `--fresh` redoes everything.
"""
from __future__ import annotations

import hashlib
import json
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
    # the source its result depends on: folders or .py files, relative to the installed packages'
    # root (over-inclusive on purpose: an extra rerun costs minutes, a stale result misleads)
    code: tuple = ()


# where the packages live: the repository in an editable install, site-packages otherwise
PACKAGES_ROOT = Path(__file__).resolve().parent.parent


def code_hash(paths, root: Path = PACKAGES_ROOT) -> str:
    """sha256 over the relative names and bytes of every .py file under paths (folders or files);
    a path that does not exist counts as its name only, so a removed module changes the hash."""
    h = hashlib.sha256()
    for rel in sorted(paths):
        base = root / rel
        files = sorted(base.rglob("*.py")) if base.is_dir() else [base] if base.is_file() else []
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
              code=("train/sim", "runtime", "tracenet/commands/sim.py")),
        # known negatives on the robot's own turn and just past the horizon, with the positives
        # weighed back to the 0.9 operating point (docs/benchmarks.md, "Where the truth switches")
        Stage("labels", ["label", *demos, *alts, "--out", str(labels), "--seed", str(seed),
                         "--absent-on-turn", "opposite", "--absent-beyond-horizon", "10",
                         "--absent-beyond-classes", "turns"],
              [labels / "labels-index.json"], code=("train/labels", "runtime", "tracenet/commands/label.py")),
        Stage("train", ["train", str(labels), "--out", str(traind), "--hold-out", held_out, "--epochs",
                        str(epochs), "--steps", str(steps), "--seed", str(seed), "--quiet", "--lr", "5e-4",
                        "--backbone", "efficientnet_lite0", "--pretrained", "imagenet", "--freeze-blocks", "3",
                        "--trunk-blocks", "10", "--augment", "strong", "--zone-negatives",
                        "--photometric-norm", "standardise", "--ml-pos-weight", "2"],
              [traind / "last.pt"],
              # the trainer continues the run there when it is this one (a killed stage: same
              # options and labels) and replaces it otherwise; --fresh always starts over
              continue_args=["--resume", "--overwrite"], replace_args=["--overwrite"],
              code=("train", "runtime", "tracenet/commands/train.py")),
        Stage("export", ["export", str(traind / "last.pt"), "--out", str(model)], [model],
              code=("export", "train", "runtime", "tracenet/commands/export.py")),
        Stage("evaluate", ["evaluate", str(traind / "last.pt"), demos[-1], test, "--out", str(out / "eval"),
                           "--quiet", "--every", "3" if small else "2"],
              [out / "eval" / "evaluation.json"], code=("train", "runtime", "tracenet/commands/evaluate.py")),
        Stage("bench", ["bench", "--model", str(model), "--drive", test, "--out", str(out / "bench"),
                        *(["--seconds", "20"] if small else ["--seconds", "60"])],
              [out / "bench" / "bench.json"],
              code=("runtime", "firmware_bridge", "tracenet/commands/bench.py")),
    ]


def _stamp(out: Path, stage: Stage) -> Path:
    return out / ".stages" / f"{stage.name}.json"


def run_stages(out: Path, stages, fresh: bool = False, python=sys.executable,
               root: Path = PACKAGES_ROOT) -> list:
    upstream_redone = False
    for st in stages:
        stamp = _stamp(out, st)
        code = code_hash(st.code, root)
        old = json.loads(stamp.read_text()) if stamp.exists() else None
        ran_as_now = (old is not None and old.get("args") == st.args
                      and all(Path(p).exists() for p in st.outputs))
        code_changed = ran_as_now and old.get("code") != code
        if not fresh and not upstream_redone and ran_as_now and not code_changed:
            st.skipped = True
            print(f"[{st.name}] up to date, skipped", flush=True)
            continue
        if code_changed and not fresh and not upstream_redone:
            print(f"[{st.name}] its code changed since it ran ({', '.join(st.code)}): starting over", flush=True)
        # a finished run of older code must not be continued: it starts over, as under --fresh
        args = [*st.args, *(st.replace_args if fresh or code_changed else st.continue_args)]
        print(f"[{st.name}] tracenet {' '.join(args)}", flush=True)
        # the old stamp goes first: a run that fails now must not leave it vouching for outputs
        # of an older upstream (the next run would skip this stage on it)
        stamp.unlink(missing_ok=True)
        st.log = out / "logs" / f"{st.name}.log"
        st.log.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        with open(st.log, "w") as log:
            proc = subprocess.Popen([python, "-m", "tracenet.cli", *args], stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1)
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
        stamp.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(stamp, json.dumps({"args": st.args, "code": code, "seconds": st.seconds,
                                             "finished": time.time()}))
        upstream_redone = True
        print(f"[{st.name}] done in {st.seconds:.0f} s", flush=True)
    return stages
