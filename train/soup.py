"""A uniform weight average of training runs ("model soup", Wortsman et al. 2022).

Runs fine-tuned from one pretrained backbone *and one random start of the new layers*, which
differ only in the views they drew (`tracenet train --seed S --init-seed 0`), tend to end in
one basin of the loss: the mean of their weights is then a net as good as an ensemble's
average, at one net's cost on the robot.  Runs from different random starts are not (their
units are permuted against each other), so the start is checked, not assumed.

BatchNorm's running statistics are averaged like the weights (each run's are estimates of the
same layer's input statistics once the weights agree).
"""
from __future__ import annotations

import os

import torch

from runtime.errors import TraceNetError
from runtime.files import atomic_path
from train.checkpoint import FORMAT, VERSION, read_payload

# train_config fields the runs may differ in: the views they drew (seed), where they read and wrote
MAY_DIFFER = ("seed", "out", "labels", "threads", "_stop_after_epochs")  # labels: the digest is compared


def head_start(train_config: dict) -> int:
    """The seed the new layers' random start came from (TrainConfig.init_seed, or seed)."""
    init = int(train_config.get("init_seed", -1))
    return int(train_config.get("seed", 0)) if init < 0 else init


def _check_same_run(paths, payloads):
    first, tc0 = payloads[0], payloads[0].get("extra", {}).get("train_config")
    if tc0 is None:
        raise TraceNetError(f"{paths[0]}: no train_config in the checkpoint (not from `tracenet train`)")
    for path, p in zip(paths, payloads):   # a killed run is a net from the middle of its schedule
        tc = p.get("extra", {}).get("train_config") or {}
        if "epochs" in tc and int(p.get("epoch", -1)) + 1 != int(tc["epochs"]):
            raise TraceNetError(f"{path}: stopped after epoch {int(p.get('epoch', -1)) + 1} of {tc['epochs']}; "
                                "finish the run (tracenet train ... --resume) first")
    for path, p in zip(paths[1:], payloads[1:]):
        if p["model_args"] != first["model_args"]:
            diff = sorted(k for k in set(p["model_args"]) | set(first["model_args"])
                          if p["model_args"].get(k) != first["model_args"].get(k))
            raise TraceNetError(f"{path}: another model than {paths[0]} ({', '.join(diff)})")
        tc = p.get("extra", {}).get("train_config")
        if tc is None:
            raise TraceNetError(f"{path}: no train_config in the checkpoint (not from `tracenet train`)")
        if head_start(tc) != head_start(tc0):
            raise TraceNetError(f"{path}: its new layers started from seed {head_start(tc)}, {paths[0]}'s from "
                                f"{head_start(tc0)}; train the runs with one --init-seed to average them")
        diff = sorted(k for k in set(tc) | set(tc0) if k not in MAY_DIFFER and k != "init_seed"
                      and tc.get(k) != tc0.get(k))
        if diff:
            raise TraceNetError(f"{path}: trained otherwise than {paths[0]} ({', '.join(diff)}); "
                                "a soup averages runs of one recipe that differ only in --seed")
        if p.get("extra", {}).get("labels_digest") != first.get("extra", {}).get("labels_digest"):
            raise TraceNetError(f"{path}: trained on other labels than {paths[0]} (labels digest differs)")


def average_state(states: list) -> dict:
    """Key-wise mean of float tensors; integer tensors (BatchNorm's step counters) from the first."""
    out = {}
    for key, t0 in states[0].items():
        if t0.is_floating_point():
            out[key] = torch.stack([s[key].to(torch.float64) for s in states]).mean(0).to(t0.dtype)
        else:
            out[key] = t0.clone()
    return out


def make_soup(paths, out) -> dict:
    """Average the checkpoints at `paths` into one checkpoint at `out` (written atomically).
    -> its payload.  Refuses runs that are not one recipe from one start (TraceNetError)."""
    paths = [os.fspath(p) for p in paths]
    if len(paths) < 2:
        raise TraceNetError("a soup needs two checkpoints or more")
    if len(set(map(os.path.realpath, paths))) < len(paths):
        raise TraceNetError("the same checkpoint is named twice")
    payloads = [read_payload(p) for p in paths]
    _check_same_run(paths, payloads)
    states = [p["model"] for p in payloads]
    keys = set(states[0])
    for path, s in zip(paths[1:], states[1:]):
        if set(s) != keys:
            raise TraceNetError(f"{path}: its weights do not match {paths[0]}'s")
    first = payloads[0]
    extra = {k: first["extra"][k] for k in ("train_config", "classes", "labels_digest") if k in first["extra"]}
    extra["soup"] = {"checkpoints": paths,
                     "seeds": [int(p["extra"]["train_config"].get("seed", 0)) for p in payloads],
                     "init_seed": head_start(first["extra"]["train_config"])}
    payload = {"format": FORMAT, "version": VERSION, "model_args": first["model_args"],
               "model": average_state(states), "optimizer": None, "epoch": first["epoch"], "extra": extra}
    with atomic_path(os.fspath(out)) as tmp:
        torch.save(payload, tmp)
    return payload
