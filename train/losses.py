"""TraceNet's weakly-supervised losses, each with an explicit known / unknown mask (paper 3.2.1).

multilabel_loss  sum_k |y_k| log(1 + exp(-y_k f_k))       y in {1, 0, -1}; 0 = unknown, no loss
distance_loss    sum mask_k |f_k - y_k| / sum mask_k      the mask says which targets exist.  NOT
                 the paper's sign(y_k) |f_k - y_k|: the paper sets turning classes' distance to
                 0 and calls it "a valid supervision", but sign(0) = 0 silently drops it.
top1_loss        softmax cross-entropy on views with a definite class; -1 (negative views) is
                 ignored.  The paper's form -sum_k sign(y_k)(y_k + 1) log p_k is 2 x this
                 (y_i = 1 weighs 2, y_k = -1 weighs 0), a constant the loss balancer absorbs.
centre_loss      optional (--centre-loss): a spatial softmax over the assigned class's map of an
                 S / P view, cross-entropy against a Gaussian at the labelled attention centre
                 (minus the target's entropy, so 0 at a perfect fit).  The paper's losses only
                 say "somewhere in this view" (and, with zone negatives, "inside the safe
                 zone"); the decoder reads the argmax as the attention centre.
pu_risk          optional (--pu-prior pi > 0): the non-negative PU risk estimator (Kiryo et al.
                 2017) on the unknown entries, the positive-unlabelled learning the paper cites
                 (Elkan 2008, du Plessis 2014).  Unknown entries are NOT called negative: for
                 class k they are taken as a mixture, a fraction pi_k positive, and only the
                 negative risk that mixture implies, max(0, R_U^-(k) - pi R_P^-(k)), is added.
LossBalancer     w_i proportional to 1 / (running magnitude of loss i) (paper: weights "set
                 reversely to the observed magnitude of three loss values").

Reductions: multi-label and top-1 average over the views of the batch that carry any such
supervision, distance over the supervised (view, class) entries, so each is "per supervised
thing" whatever the batch mix.  A loss with nothing to supervise in a batch is None (not 0),
so the balancer can leave its running magnitude alone.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


def multilabel_loss(logits, y, pos_weight: float = 1.0):
    """logits (N, K) (global-max-pooled attention), y (N, K) in {1, 0, -1} -> scalar or None.

    pos_weight scales the positive entries' terms (BCE's pos_weight): known negatives beside the
    paper's partial ones lower every logit, and a weight w moves the calibrated operating point
    the way a threshold p' = p / (p + w (1 - p)) would, while the decoder keeps its 0.9."""
    y = y.to(logits.dtype)
    known = y.abs()                                      # (N, K) 1 where supervised
    if pos_weight != 1.0:
        known = known * torch.where(y > 0, pos_weight, 1.0)
    views = known.amax(dim=1) > 0                        # (N,) views with any ml supervision
    if not bool(views.any()):
        return None
    per_view = (known * F.softplus(-y * logits)).sum(dim=1)  # log(1 + e^{-y f}), stable
    return per_view[views].mean()


def outside_zone_loss(attention, out_mask, out_cls):
    """The partial negative of the cells outside a view's safe zone (views.outside_zone_cells).

    attention (N, K, n, n) logits, out_mask (N, n, n) in {0, 1}, out_cls (N,) class or -1.
    Per view with a class: log(1 + exp(max over the masked cells of that class's map)), i.e.
    the multi-label loss with y = -1 on that region; mean over such views -> scalar or None."""
    views = out_cls >= 0
    if not bool(views.any()):
        return None
    idx = torch.nonzero(views).squeeze(1)                            # (V,)
    maps = attention[idx, out_cls[idx]]                              # (V, n, n) the assigned class
    mask = out_mask[idx].to(maps.dtype)
    masked = maps.masked_fill(mask <= 0, float("-inf")).flatten(1)   # (V, n*n)
    return F.softplus(masked.amax(dim=1)).mean()


def centre_loss(attention, centre_xy, centre_cls, cells, sigma_px: float):
    """Where in the view the assigned class's attention should peak.

    attention (N, K, n, m) logits; centre_xy (N, 2) the labelled attention centre in view pixels
    (x, y); centre_cls (N,) the class it belongs to, -1 for views without one; cells = (stride,
    x offset, y offset), the pixel centre of cell (0, 0) and the spacing.  Per view with a class:
    KL(target || softmax over that class's n*m cells), the target a Gaussian of sigma_px around
    the centre, normalised over the cells; mean over such views -> scalar or None."""
    views = centre_cls >= 0
    if not bool(views.any()):
        return None
    stride, ox, oy = cells
    idx = torch.nonzero(views).squeeze(1)                                   # (V,)
    maps = attention[idx, centre_cls[idx]]                                  # (V, n, m)
    n, m = maps.shape[-2:]
    cy = oy + stride * torch.arange(n, dtype=maps.dtype, device=maps.device)   # (n,) row centres
    cx = ox + stride * torch.arange(m, dtype=maps.dtype, device=maps.device)   # (m,) column centres
    c = centre_xy[idx].to(maps.dtype)                                       # (V, 2)
    d2 = (cy[None, :, None] - c[:, 1, None, None]) ** 2 + (cx[None, None, :] - c[:, 0, None, None]) ** 2
    target = torch.softmax((-d2 / (2 * sigma_px ** 2)).flatten(1), dim=1)   # (V, n*m), sums to 1
    logp = torch.log_softmax(maps.flatten(1), dim=1)                        # (V, n*m)
    kl = (target * (torch.log(target.clamp_min(1e-12)) - logp)).sum(dim=1)  # (V,)
    return kl.mean()


def pu_risk(logits, y, prior: float):
    """Non-negative PU estimate of the negative-class risk from the unknown entries (y == 0).

    logits, y (N, K).  Per class k with both labelled positives P (y = 1) and unknowns U
    (y = 0) in the batch:  max(0, mean_U softplus(f) - prior * mean_P softplus(f)), i.e.
    (1 - prior) x the risk of calling U's negatives negative, under "U holds positives like P
    in proportion prior".  Summed over classes -> scalar, or None when no class qualifies."""
    y = y.to(logits.dtype)
    pos, unl = (y > 0).to(logits.dtype), (y == 0).to(logits.dtype)
    n_pos, n_unl = pos.sum(0), unl.sum(0)                            # (K,)
    ok = (n_pos > 0) & (n_unl > 0)
    if not bool(ok.any()):
        return None
    neg_loss = F.softplus(logits)                                    # log(1 + e^f): loss if negative
    r_u = (unl * neg_loss).sum(0) / n_unl.clamp(min=1)               # (K,)
    r_p = (pos * neg_loss).sum(0) / n_pos.clamp(min=1)
    return (torch.clamp(r_u - prior * r_p, min=0.0) * ok).sum()


def distance_loss(pred, target, mask):
    """pred (N, K) or (N, K, 1, 1) metres, target (N, K), mask (N, K) in {0, 1} -> scalar or None."""
    pred = pred.reshape(target.shape)                    # (N, K, 1, 1) -> (N, K) for views
    mask = mask.to(pred.dtype)
    n = mask.sum()
    if float(n) == 0:
        return None
    return (mask * (pred - target.to(pred.dtype)).abs()).sum() / n


def top1_loss(logits, target):
    """logits (N, K), target (N,) class index or -1 (no definite class) -> scalar or None."""
    target = target.long()
    if not bool((target >= 0).any()):
        return None
    return F.cross_entropy(logits, target, ignore_index=-1)


def _mean_over_processes(names, values: dict) -> dict:
    """Under DistributedDataParallel: each loss's mean over the processes that had it this step,
    so that every process keeps the same running magnitudes (the checkpoint holds process 0's,
    and a resumed run gives them to all); one process: `values` as they are."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return values
    # (value, present) per name, summed over the processes
    device = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else "cpu"
    t = torch.tensor([[values.get(n, 0.0), float(n in values)] for n in names], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return {n: float(t[i, 0] / t[i, 1]) for i, n in enumerate(names) if t[i, 1] > 0}


class LossBalancer:
    """Weights inversely proportional to each loss's running (EMA) magnitude.

    w_i = mean_j(m_j) / m_i, with m the EMAs of the detached losses: every loss contributes
    about equally, and the weighted total keeps the magnitude of the plain sum (weights that
    were simply 1 / m_i would rescale the gradients up as the losses fall).  A loss that is
    None in a step keeps its EMA and adds nothing.  Before a loss has been seen its weight is 1.
    """

    def __init__(self, names=("ml", "distance", "top1"), momentum: float = 0.99, eps: float = 1e-8,
                 scale=None):
        """scale: {name: factor} applied after the balancing (scaling a loss itself would not
        change its share: its running magnitude scales with it)."""
        self.names = tuple(names)
        self.momentum = momentum
        self.eps = eps
        self.scale = dict(scale or {})
        self.ema = {n: None for n in self.names}

    def update(self, losses: dict):
        values = {n: float(losses[n].detach()) for n in self.names if losses.get(n) is not None}
        values = _mean_over_processes(self.names, values)
        for n, v in values.items():
            self.ema[n] = v if self.ema[n] is None else self.momentum * self.ema[n] + (1 - self.momentum) * v

    def weights(self) -> dict:
        seen = {n: m for n, m in self.ema.items() if m is not None}
        mean = sum(seen.values()) / len(seen) if seen else 1.0
        return {n: (mean / max(seen[n], self.eps) if n in seen else 1.0) * self.scale.get(n, 1.0)
                for n in self.names}

    def combine(self, losses: dict, update: bool = True):
        """Weighted sum of the non-None losses -> (total tensor or None, weights used)."""
        if update:
            self.update(losses)
        w = self.weights()
        terms = [w[n] * losses[n] for n in self.names if losses.get(n) is not None]
        return (sum(terms) if terms else None), w

    def state_dict(self) -> dict:
        return {"names": list(self.names), "momentum": self.momentum, "ema": dict(self.ema)}

    def load_state_dict(self, d: dict):
        self.names, self.momentum = tuple(d["names"]), float(d["momentum"])
        self.ema = {n: d["ema"].get(n) for n in self.names}


class TraceNetLoss:
    """The multi-task loss of one batch of views: TraceNet outputs + stacked view targets.

    branches: which of "ml", "distance", "top1" train (the paper's ablations T / T+M / T+M+D
    are ("top1",), ("top1", "ml"), ("top1", "ml", "distance"))."""

    def __init__(self, branches=("ml", "distance", "top1"), momentum: float = 0.99, pu_prior: float = 0.0,
                 pos_weight: float = 1.0, centre_cells=None, centre_sigma_px: float = 8.0,
                 centre_weight: float = 1.0, centre_apart: bool = False):
        """centre_cells: None, or (stride, x offset, y offset) of a view's attention cells to add
        `centre_loss` as its own balanced loss "centre" (the targets then carry centre_xy and
        centre_cls), its balanced weight times centre_weight.  centre_apart (the model's
        centre head): the centre loss trains parameters no other loss does, so it stays out of
        the balancing, weight centre_weight: in the balancer's mean it would scale every other
        loss's weight (w_i = mean_j m_j / m_i), a different learning rate for the rest."""
        if not 0.0 <= pu_prior < 1.0:
            raise ValueError(f"pu_prior {pu_prior}: must lie in [0, 1)")
        if not pos_weight > 0:
            raise ValueError(f"pos_weight {pos_weight}: must be positive")
        self.pos_weight = float(pos_weight)
        self.branches = tuple(branches)
        self.pu_prior = float(pu_prior)
        self.centre_cells, self.centre_sigma_px = centre_cells, float(centre_sigma_px)
        if centre_cells is not None and "ml" in self.branches:
            self.branches = self.branches + ("centre",)
        if not centre_weight > 0:
            raise ValueError(f"centre_weight {centre_weight}: must be positive")
        self.centre_apart, self.centre_weight = bool(centre_apart) and "centre" in self.branches, float(centre_weight)
        balanced = tuple(b for b in self.branches if not (self.centre_apart and b == "centre"))
        self.balancer = LossBalancer(balanced, momentum, scale={"centre": float(centre_weight)})

    def __call__(self, outputs: dict, targets: dict, full=None):
        """outputs: TraceNet.forward on views; targets: tensors ml / dist / dist_mask (N, K),
        top1 (N,); full: None, or (ml logits (F, K), ml targets (F, K)) of whole frames
        (ViewSampler.full_batch), averaged into the multi-label loss as F more views.
        -> (total or None, {name: float or None} raw parts, weights)."""
        parts = {}
        if "ml" in self.branches:
            logits, y = outputs["ml"], targets["ml"]
            if full is not None:
                logits, y = torch.cat([logits, full[0]]), torch.cat([y.to(full[1].dtype), full[1]])  # (N + F, K)
            parts["ml"] = multilabel_loss(logits, y, self.pos_weight)
            if "out_cls" in targets and "attention" in outputs:
                out = outside_zone_loss(outputs["attention"], targets["out_mask"], targets["out_cls"])
                if out is not None:
                    parts["ml"] = out if parts["ml"] is None else parts["ml"] + out
            if self.pu_prior > 0 and parts["ml"] is not None:
                pu = pu_risk(outputs["ml"], targets["ml"], self.pu_prior)
                if pu is not None:
                    parts["ml"] = parts["ml"] + pu
        if "centre" in self.branches and "centre_cls" in targets:
            # the centre head's own maps; head-only: the attention head's, no gradient to the backbone
            maps = outputs.get("centre", outputs.get("attention_head", outputs["attention"]))
            parts["centre"] = centre_loss(maps, targets["centre_xy"], targets["centre_cls"],
                                          self.centre_cells, self.centre_sigma_px)
        if "distance" in self.branches:
            parts["distance"] = distance_loss(outputs["distance"], targets["dist"], targets["dist_mask"])
        if "top1" in self.branches:
            parts["top1"] = top1_loss(outputs["top1"], targets["top1"])
        total, w = self.balancer.combine(parts)
        if self.centre_apart and parts.get("centre") is not None:
            w = {**w, "centre": self.centre_weight}
            total = w["centre"] * parts["centre"] if total is None else total + w["centre"] * parts["centre"]
        # Touch every head output with weight 0 so each parameter gets a (zero) gradient in
        # every step: DistributedDataParallel needs that when a batch lacks a supervision
        # kind or an ablation leaves a branch out (no find_unused_parameters needed).
        idle = [outputs[o] for n, o in (("ml", "ml"), ("distance", "distance"), ("top1", "top1"), ("centre", "centre"))
                if parts.get(n) is None and o in outputs]
        if idle:
            zero = sum(t.sum() for t in idle) * 0.0
            total = zero if total is None else total + zero
        return total, {n: (None if v is None else float(v.detach())) for n, v in parts.items()}, w


def targets_to_torch(targets: dict, device=None) -> dict:
    """views.stack_targets output (numpy) -> tensors."""
    return {k: torch.as_tensor(v, device=device) for k, v in targets.items()}
