"""What an exported file says about itself: the runtime contract plus where it came from.

The contract keys (runtime/layout.py) come from ``TraceNet.layout(input_hw)`` with the input
spec of the graph actually built (layout, colour order).  Provenance adds what a reader of the
file on the robot needs to trace it back: the checkpoint's SHA-256 and epoch, the training data
and settings recorded in the checkpoint, the git revision of the exporting code, the time, and
the versions of the tools.  One extra key, ``tracenet.grid``, states the bottom-anchored grid
rule, because the offsets in the contract hold for the declared input height only.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import subprocess
from pathlib import Path

from runtime.files import sha256_file  # noqa: E402,F401  (re-exported)

REPO = Path(__file__).resolve().parents[1]


def git_revision(repo=REPO) -> str | None:
    """HEAD of the exporting code, with "-dirty" when tracked files differ; None without git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("-dirty" if dirty else "") if rev else None


def training_data(payload: dict) -> dict:
    """The training data and settings a checkpoint recorded (train/trainer.py 'extra')."""
    extra = payload.get("extra") or {}
    tc = extra.get("train_config") or {}
    data = {k: tc[k] for k in ("labels", "hold_out", "views", "branches", "augment", "straight_keep",
                               "val_fraction") if k in tc}
    train = {k: tc[k] for k in ("epochs", "steps_per_epoch", "batch_size", "lr", "seed") if k in tc}
    out = {"data": data or None, "train": train or None, "epoch": payload.get("epoch")}
    if isinstance(extra.get("val"), dict):
        out["val"] = extra["val"]
    return out


def _strict_json(value):
    """value with every non-finite float (NaN, inf: not JSON) replaced by None, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict_json(v) for v in value]
    return value


def provenance(checkpoint, payload: dict, opset: int) -> dict:
    import onnx
    import torch

    from tracenet import __version__

    return {
        "checkpoint": os.path.basename(os.fspath(checkpoint)),
        "checkpoint_sha256": sha256_file(checkpoint),
        **_strict_json(training_data(payload)),  # a run without validation records NaN
        "git": git_revision(),
        "exported_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "tracenet_version": __version__,
        "exporter": f"torch {torch.__version__} torch.onnx TorchScript, onnx {onnx.__version__}, opset {opset}",
        "precision": "fp32",
    }


def model_layout(model, input_hw, nhwc_uint8: bool, color: str, prov: dict):
    """TraceNet.layout for the graph built: its input layout and colour order."""
    lay = model.layout(tuple(input_hw), prov)
    spec = dataclasses.replace(lay.input, layout="NHWC-uint8" if nhwc_uint8 else "NCHW-float", color=color)
    return dataclasses.replace(lay, input=spec)


def grid_note(model, input_hw) -> str:
    cfg = model.cfg
    return json.dumps({
        "anchor": "bottom", "view": cfg.view_size, "stride": model.stride,
        "pad_top_rows": model.pad_top(input_hw[0]),
        "rule": f"the graph puts ({cfg.view_size} - H) mod {model.stride} zero rows above an input of height H; "
                "the offset_y values are for the declared input height: at another height "
                "offset_y = offset - that pad"})


def metadata_props(layout, grid: str) -> dict:
    meta = layout.to_metadata()
    meta["tracenet.grid"] = grid
    return meta


def set_metadata(onnx_model, meta: dict, doc: str = ""):
    """Replace the file's metadata_props with meta (str -> str)."""
    del onnx_model.metadata_props[:]
    for k, v in meta.items():
        entry = onnx_model.metadata_props.add()
        entry.key, entry.value = k, v
    if doc:
        onnx_model.doc_string = doc
    return onnx_model


def read_metadata(onnx_model) -> dict:
    return {p.key: p.value for p in onnx_model.metadata_props}
