"""Checkpoints: the weights plus what rebuilds the net ('model_args' = TraceNetConfig.to_dict()).

Written atomically (temp file in the same folder, fsync, os.replace), so a kill mid-write
leaves the previous checkpoint intact.  Read back with torch.load(weights_only=True): a
checkpoint holds only tensors and plain Python values (extra must be plain too), and loading
never runs pickled code.
"""
from __future__ import annotations

import os
import pickle

import torch

from runtime.errors import TraceNetError
from runtime.files import atomic_path
from train.model.config import TraceNetConfig
from train.model.tracenet import build_model

FORMAT = "tracenet-checkpoint"
VERSION = 1


def unwrap(model):
    """The TraceNet inside DistributedDataParallel / torch.compile wrappers."""
    while True:
        if hasattr(model, "module"):
            model = model.module
        elif hasattr(model, "_orig_mod"):
            model = model._orig_mod
        else:
            return model


def save_checkpoint(path, model, cfg: TraceNetConfig, optimizer=None, epoch: int = 0, extra: dict | None = None):
    path = os.fspath(path)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model_args": cfg.to_dict(),
        "model": unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "epoch": int(epoch),
        "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def read_payload(path, map_location="cpu") -> dict:
    """The checkpoint dict, checked to be a TraceNet checkpoint; TraceNetError otherwise."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise TraceNetError(f"{path}: is a folder, not a checkpoint file (a training run writes FOLDER/last.pt)")
    if not os.path.isfile(path):
        raise TraceNetError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # zip / unpickling errors of many types
        # torch's own text for a file that is no pickle at all ends in "Re-running torch.load with
        # weights_only=False will likely succeed": wrong advice for an ONNX or JSON file, left out
        lines = str(e).splitlines()
        if isinstance(e, pickle.UnpicklingError):  # keep what it refused ("Unsupported global: ...")
            lines = [ln.strip() for ln in lines if "Unsupported global" in ln]
        why = f": {lines[0]}" if lines else ""
        raise TraceNetError(f"{path}: cannot read checkpoint, truncated or not a PyTorch file "
                            f"({type(e).__name__}{why})") from None
    if not isinstance(payload, dict) or "model_args" not in payload or "model" not in payload:
        raise TraceNetError(f"{path}: not a TraceNet checkpoint (no 'model_args' / 'model')")
    if payload.get("format", FORMAT) != FORMAT or int(payload.get("version", VERSION)) > VERSION:
        raise TraceNetError(f"{path}: checkpoint format {payload.get('format')!r} v{payload.get('version')}; "
                            f"this code reads {FORMAT!r} up to v{VERSION}")
    return payload


def load_checkpoint(path, map_location="cpu"):
    """-> (model in eval mode, cfg, payload).  The backbone's pretrained weights are NOT
    reloaded (the checkpoint's weights replace them; the file may not exist here)."""
    payload = read_payload(path, map_location)
    try:
        cfg = TraceNetConfig.from_dict(dict(payload["model_args"]))
    except TypeError as e:
        raise TraceNetError(f"{path}: model_args do not describe a TraceNet ({e})") from None
    except TraceNetError as e:
        raise TraceNetError(f"{path}: {e}") from None
    model = build_model(cfg, load_pretrained=False)
    own, theirs = set(model.state_dict()), set(payload["model"])
    if own != theirs:
        missing, unexpected = sorted(own - theirs), sorted(theirs - own)
        raise TraceNetError(f"{path}: weights do not fit a {cfg.backbone} TraceNet (another architecture?): "
                            f"{len(missing)} missing e.g. {missing[:2]}, {len(unexpected)} unexpected e.g. {unexpected[:2]}")
    try:
        model.load_state_dict(payload["model"], strict=True)
    except RuntimeError as e:
        first = [ln.strip() for ln in str(e).splitlines() if "size mismatch" in ln][:1]
        raise TraceNetError(f"{path}: weights do not fit a {cfg.backbone} TraceNet (another architecture?): "
                            f"{first[0] if first else e}") from None
    model.eval()
    return model, cfg, payload
