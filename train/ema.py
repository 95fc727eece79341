"""An exponential moving average of the weights (Polyak averaging), the model a run ships.

On 2 CPU cores a run is 400 steps, and where it ends on the loss surface varies a lot from seed
to seed (docs/benchmarks.md: 5-10 points direction-level between seeds).  The average of the
last ~1/(1 - decay) steps' weights is a cheaper place to stop.  Floating-point tensors of the
state dict (parameters and BatchNorm running statistics) are averaged; integer ones (BatchNorm's
step counters) are copied.  The decay warms up as min(decay, (1 + t) / (10 + t)), so the first
steps are not frozen into the average.
"""
from __future__ import annotations

import copy

import torch


class WeightAverage:
    def __init__(self, model: torch.nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"weight-average decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model).eval()   # holds the average; never trained
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        live = model.state_dict()
        for k, avg in self.model.state_dict().items():
            v = live[k].detach()
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(v.to(avg.dtype), alpha=1.0 - d)
            else:
                avg.copy_(v)
        self.updates += 1

    def state_dict(self) -> dict:
        return {"decay": self.decay, "updates": self.updates}

    def load_state_dict(self, state: dict, weights: dict) -> None:
        """Resume: the saved average's weights and its update count."""
        self.model.load_state_dict(weights)
        self.updates = int(state["updates"])
