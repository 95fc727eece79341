"""`tracenet demo`: the main job end to end on the synthetic campus, resumable.

    campus ─► labels ─► train ─► export ─► evaluate ─► bench ─► report.md

Each stage runs the real CLI in a subprocess (what a user would type) and leaves a stamp
(`.stages/<name>.json`) holding its command.  A stage whose stamp matches its command, whose
outputs exist, and whose upstream stages were not redone in this run is skipped; `--fresh`
redoes everything.
"""
from __future__ import annotations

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
                              *[Path(a) / "truth.jsonl" for a in alts]]),
        # known negatives on the robot's own turn and just past the horizon, with the positives
        # weighed back to the 0.9 operating point (docs/benchmarks.md, "Where the truth switches")
        Stage("labels", ["label", *demos, *alts, "--out", str(labels), "--seed", str(seed),
                         "--absent-on-turn", "opposite", "--absent-beyond-horizon", "10",
                         "--absent-beyond-classes", "turns"],
              [labels / "labels-index.json"]),
        Stage("train", ["train", str(labels), "--out", str(traind), "--hold-out", held_out, "--epochs",
                        str(epochs), "--steps", str(steps), "--seed", str(seed), "--quiet", "--lr", "5e-4",
                        "--backbone", "efficientnet_lite0", "--pretrained", "imagenet", "--freeze-blocks", "3",
                        "--trunk-blocks", "10", "--augment", "strong", "--zone-negatives",
                        "--photometric-norm", "standardise", "--ml-pos-weight", "2"],
              [traind / "last.pt"],
              # the trainer continues the run there when it is this one (a killed stage: same
              # options and labels) and replaces it otherwise; --fresh always starts over
              continue_args=["--resume", "--overwrite"], replace_args=["--overwrite"]),
        Stage("export", ["export", str(traind / "last.pt"), "--out", str(model)], [model]),
        Stage("evaluate", ["evaluate", str(traind / "last.pt"), demos[-1], test, "--out", str(out / "eval"),
                           "--quiet", "--every", "3" if small else "2"],
              [out / "eval" / "evaluation.json"]),
        Stage("bench", ["bench", "--model", str(model), "--drive", test, "--out", str(out / "bench"),
                        *(["--seconds", "20"] if small else ["--seconds", "60"])],
              [out / "bench" / "bench.json"]),
    ]


def _stamp(out: Path, stage: Stage) -> Path:
    return out / ".stages" / f"{stage.name}.json"


def run_stages(out: Path, stages, fresh: bool = False, python=sys.executable) -> list:
    upstream_redone = False
    for st in stages:
        stamp = _stamp(out, st)
        current = (not fresh and not upstream_redone and stamp.exists()
                   and json.loads(stamp.read_text()).get("args") == st.args
                   and all(Path(p).exists() for p in st.outputs))
        if current:
            st.skipped = True
            print(f"[{st.name}] up to date, skipped", flush=True)
            continue
        args = [*st.args, *(st.replace_args if fresh else st.continue_args)]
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
        atomic_write_text(stamp, json.dumps({"args": st.args, "seconds": st.seconds, "finished": time.time()}))
        upstream_redone = True
        print(f"[{st.name}] done in {st.seconds:.0f} s", flush=True)
    return stages
