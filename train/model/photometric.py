"""Per-frame photometric normalisation: the first step of TraceNet's preprocessing (and its ONNX graph).

Why per *frame*: the robot sees the whole frame at test time, so the statistics are the whole
frame's.  Training sees 224x224 views of frames, and a view's own statistics (mostly road, or
mostly sky) are not the frame's; so the sampler computes each view's statistics on its (augmented)
frame (``frame_statistics``) and passes them to the model, and a crop of a frame normalised this
way equals the same crop of the normalised full frame — the sliding-window equivalence the
paper's test time relies on still holds.  Without given statistics the module computes them on
its input (full-image inference, the exported graph).

Statistics are per channel, in the model's normalised units (x = (pixel / 255 - mean) / std).
Modes:
  * "standardise": each channel to zero mean and unit std, i.e. each channel's pixel statistics
    set to the training set's ``mean`` / ``std``.  Undoes any per-channel affine change: exposure,
    white balance / colour cast, contrast.
  * "grey_world": each channel scaled so its frame mean equals ``mean`` (grey-world white balance
    and exposure); undoes per-channel gains, keeps the black level and the contrast.
  * "none": identity.
Floors (``min_std``, ``min_mean``, in 0..1 pixel units) keep a nearly flat or black frame from
being blown up into pure noise.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn

from .config import IMAGENET_MEAN, IMAGENET_STD, PHOTOMETRIC_MODES

MODES = PHOTOMETRIC_MODES
MIN_STD = 0.02
MIN_MEAN = 0.02
# statistics from every other row and column: a subsample (not an average, which would lower the
# std), 1/4 of the work on the robot (docs/benchmarks.md), the same numbers to ~1e-3
SUBSAMPLE = 2


def frame_statistics(image_bgr: np.ndarray, mean=IMAGENET_MEAN, std=IMAGENET_STD, step: int = SUBSAMPLE) -> np.ndarray:
    """(2, 3) float32: per-channel mean and std of a uint8 BGR frame's every other row and column
    (step; 1 for an image that is already that subsample), RGB order, normalised units: what
    PhotometricNorm.statistics computes on the normalised tensor of the same frame."""
    sub = image_bgr[::step, ::step]
    rgb = sub.reshape(-1, 3)[:, ::-1].astype(np.float64) / 255.0               # (H*W/4, 3)
    m, s = rgb.mean(axis=0), rgb.std(axis=0)
    std = np.asarray(std, np.float64)
    return np.stack([(m - np.asarray(mean, np.float64)) / std, s / std]).astype(np.float32)


class PhotometricNorm(nn.Module):
    MODES = MODES

    def __init__(self, mode: str = "standardise", mean=IMAGENET_MEAN, std=IMAGENET_STD,
                 min_std: float = MIN_STD, min_mean: float = MIN_MEAN):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"photometric normalisation mode must be one of {', '.join(MODES)}, not {mode!r}")
        self.mode = mode
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.min_std, self.min_mean = float(min_std), float(min_mean)

    @staticmethod
    def statistics(x):
        """(N, 3, H, W) -> (mu, sd), each (N, 3, 1, 1): the input's own per-channel statistics
        (every other row and column).
        Summed in float64, as the exported graph does: float32 sums over 200k pixels differ
        between torch and ONNX Runtime by ~1e-6, which a trained net amplifies past 1e-4."""
        x64 = x[:, :, ::SUBSAMPLE, ::SUBSAMPLE].double()
        mu = x64.mean(dim=(2, 3), keepdim=True)
        sd = (x64 - mu).pow(2).mean(dim=(2, 3), keepdim=True).sqrt()
        return mu.to(x.dtype), sd.to(x.dtype)

    def forward(self, x, stats=None):
        """x (N, 3, H, W) normalised; stats None (use x's own) or (N, 2, 3) from frame_statistics."""
        if self.mode == "none":
            return x
        if stats is None:
            mu, sd = self.statistics(x)
        else:
            mu, sd = stats[:, 0, :, None, None], stats[:, 1, :, None, None]  # (N, 3, 1, 1) each
        if self.mode == "standardise":
            return (x - mu) / torch.maximum(sd, self.min_std / self.std)
        pixel_mean = torch.clamp(mu * self.std + self.mean, min=self.min_mean)  # grey world, in 0..1 units
        return ((x * self.std + self.mean) * (self.mean / pixel_mean) - self.mean) / self.std
