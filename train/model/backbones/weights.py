"""Loading reference-layout state dicts into project backbones by an explicit key table.

Nothing is downloaded: a file is read from disk (``read_state_dict``) and copied tensor by
tensor through a {our_key: their_key} table (``copy_mapped``), which names every missing key
or shape mismatch instead of silently skipping it.
"""
from __future__ import annotations

import os

import torch

from runtime.errors import TraceNetError


def read_state_dict(path) -> dict:
    """A state dict (str -> Tensor) from a .pth file; accepts {'state_dict': ...} / {'model': ...} wrappers."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TraceNetError(f"{path}: pretrained weights file not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a bad file
        raise TraceNetError(f"{path}: cannot read as a PyTorch state dict ({type(e).__name__}: {e})") from None
    for wrapper in ("state_dict", "model"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise TraceNetError(f"{path}: not a state dict of tensors")
    return {k.removeprefix("module."): v for k, v in obj.items()}


def copy_mapped(module: torch.nn.Module, source: dict, mapping: dict, where: str = "weights") -> int:
    """Copy source[their_key] into module's our_key for every (our_key, their_key) in mapping.

    Every key of ``module.state_dict()`` must be in ``mapping`` (nothing stays random by
    accident). Returns the number of tensors copied."""
    own = module.state_dict()
    unmapped = sorted(set(own) - set(mapping))
    if unmapped:
        raise TraceNetError(f"{where}: no source key mapped for {', '.join(unmapped[:5])}"
                            + (" ..." if len(unmapped) > 5 else ""))
    missing = [theirs for theirs in mapping.values() if theirs not in source]
    if missing:
        raise TraceNetError(f"{where}: lacks {len(missing)} expected key(s), e.g. {missing[0]!r} "
                            "(not the expected reference layout?)")
    new = {}
    for ours, theirs in mapping.items():
        src = source[theirs]
        if tuple(src.shape) != tuple(own[ours].shape):
            raise TraceNetError(f"{where}: {theirs!r} has shape {tuple(src.shape)}, "
                                f"the model's {ours!r} needs {tuple(own[ours].shape)}")
        new[ours] = src.to(own[ours].dtype)
    module.load_state_dict(new, strict=True)
    return len(new)
