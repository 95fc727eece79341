"""Every loss on hand-computed cases, the known / unknown masks, and the loss balancer."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from train.losses import (LossBalancer, TraceNetLoss, distance_loss, multilabel_loss, pu_risk,
                          targets_to_torch, top1_loss)
from train.model import TraceNetConfig, build_model
from train.views import PartialLabel, sample_views, stack_targets

torch.set_num_threads(1)


def t(x, grad=False):
    return torch.tensor(x, dtype=torch.float32, requires_grad=grad)


def test_multilabel_hand_computed():
    f = t([[2.0, -1.0, 0.5]], grad=True)
    y = t([[1, 0, -1]])
    loss = multilabel_loss(f, y)
    expect = math.log(1 + math.exp(-2.0)) + math.log(1 + math.exp(0.5))  # 0.126928 + 0.974077
    assert loss.item() == pytest.approx(expect, abs=1e-6)
    loss.backward()
    # d/df log(1+e^{-yf}) = -y sigmoid(-yf); the unknown class gets no gradient
    assert f.grad[0, 0] == pytest.approx(-1 / (1 + math.exp(2.0)), abs=1e-6)
    assert f.grad[0, 1] == 0.0
    assert f.grad[0, 2] == pytest.approx(1 / (1 + math.exp(-0.5)), abs=1e-6)


def test_multilabel_pos_weight_scales_the_positive_terms_only():
    f = t([[2.0, -1.0, 0.5]])
    y = t([[1, 0, -1]])
    expect = 3.0 * math.log(1 + math.exp(-2.0)) + math.log(1 + math.exp(0.5))
    assert float(multilabel_loss(f, y, pos_weight=3.0)) == pytest.approx(expect, abs=1e-6)
    # the optimum of w sp(-f) + sp(f) (one entry seen as positive w/(w+1) of the time) is f = log w
    g = t([[0.0, 0.0, 0.0]], grad=True)
    for _ in range(500):
        loss = multilabel_loss(g, t([[1, 0, 0]]), 3.0) + multilabel_loss(g, t([[-1, 0, 0]]))
        loss.backward()
        with torch.no_grad():
            g -= 0.5 * g.grad
            g.grad.zero_()
    assert float(g[0, 0].detach()) == pytest.approx(math.log(3.0), abs=1e-3)
    with pytest.raises(ValueError, match="pos_weight"):
        TraceNetLoss(pos_weight=0.0)


def test_multilabel_averages_over_supervised_views_only():
    f = t([[2.0, -1.0, 0.5], [9.0, 9.0, 9.0], [0.0, 3.0, 0.0]])
    y = t([[1, 0, -1], [0, 0, 0], [0, -1, 0]])
    per_view = [math.log(1 + math.exp(-2.0)) + math.log(1 + math.exp(0.5)), math.log(1 + math.exp(3.0))]
    assert float(multilabel_loss(f, y)) == pytest.approx(sum(per_view) / 2, abs=1e-6)
    assert multilabel_loss(f, torch.zeros(3, 3)) is None
    # stable for large logits
    assert float(multilabel_loss(t([[-100.0, 0, 0]]), t([[1, 0, 0]]))) == pytest.approx(100.0)


def test_pu_risk_hand_computed():
    """Class 0: P = view 0, U = views 1, 2 -> max(0, mean_U sp(f) - prior sp(f_P)); class 1 has
    no labelled positive and class 2 no unknown entry, so neither adds anything."""
    sp = lambda x: math.log(1 + math.exp(x))  # noqa: E731
    f = t([[2.0, 0.3, -1.0], [-1.0, 0.7, 0.5], [0.5, -2.0, 1.5]], grad=True)
    y = t([[1, 0, -1], [0, -1, 1], [0, 0, 1]])
    prior = 0.2  # 0.644 - 0.2 x 2.127 > 0: the term is active
    expect = max(0.0, (sp(-1.0) + sp(0.5)) / 2 - prior * sp(2.0))
    loss = pu_risk(f, y, prior)
    assert expect > 0 and loss.item() == pytest.approx(expect, abs=1e-6)
    loss.backward()
    assert f.grad[:, 1].abs().sum() == 0 and f.grad[:, 2].abs().sum() == 0
    assert f.grad[1, 0] > 0 and f.grad[0, 0] < 0  # unknowns pushed down, the positive's share up
    # non-negative: with confident positives the U risk may not go below zero
    assert pu_risk(t([[5.0], [-5.0]]), t([[1], [0]]), 0.99).item() >= 0.0
    assert pu_risk(f, t([[0, 0, 0]] * 3), prior) is None  # no labelled positive at all


def test_pu_prior_zero_is_the_papers_loss_and_positive_adds_the_pu_term():
    out = {"ml": t([[2.0, 0.3, -1.0], [-1.0, 0.7, 0.5]]), "distance": t([[1.0, 0, 0], [0, 0, 0]]),
           "top1": t([[1.0, 0, 0], [0, 0, 1.0]])}
    tg = {"ml": t([[1, 0, 0], [0, 0, 1]]), "dist": t([[1.0, 0, 0], [0, 0, 0]]),
          "dist_mask": t([[1, 0, 0], [0, 0, 0]]), "top1": torch.tensor([0, 2])}
    _, plain, _ = TraceNetLoss(pu_prior=0.0)(out, tg)
    _, pu, _ = TraceNetLoss(pu_prior=0.3)(out, tg)
    assert plain["ml"] == pytest.approx(float(multilabel_loss(out["ml"], tg["ml"])))
    assert pu["ml"] == pytest.approx(plain["ml"] + float(pu_risk(out["ml"], tg["ml"], 0.3)))
    assert pu["ml"] > plain["ml"]
    with pytest.raises(ValueError, match="pu_prior"):
        TraceNetLoss(pu_prior=1.0)


def test_distance_hand_computed():
    pred = t([[3.0, 0.5, 7.0], [1.0, 2.0, 4.0]], grad=True)
    target = t([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    mask = t([[1, 0, 0], [0, 0, 1]])
    loss = distance_loss(pred, target, mask)
    assert loss.item() == pytest.approx((2.0 + 4.0) / 2)
    loss.backward()
    np.testing.assert_allclose(pred.grad.numpy(), [[-0.5, 0, 0], [0, 0, 0.5]])
    assert distance_loss(pred, target, torch.zeros(2, 3)) is None
    # a view's (N, K, 1, 1) output is accepted
    assert float(distance_loss(pred.detach().reshape(2, 3, 1, 1), target, mask)) == pytest.approx(3.0)


def test_turning_class_with_target_zero_is_supervised():
    """The paper's sign(y) |f - y| drops a target of 0 (sign(0) = 0); the explicit mask does not."""
    pred = t([[1.0, 0.5, 9.0]], grad=True)
    target = t([[0.0, 0.0, 0.0]])          # a 'left' standard view: distance 0 by definition
    mask = t([[0, 1, 0]])
    loss = distance_loss(pred, target, mask)
    assert loss.item() == pytest.approx(0.5)
    loss.backward()
    assert pred.grad[0, 1] == pytest.approx(1.0)
    paper = (torch.sign(target) * (pred - target).abs()).sum()
    assert paper.item() == 0.0  # what the literal formula would have learned from it: nothing


def test_top1_hand_computed():
    f = t([[1.0, 2.0, 3.0], [5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    target = torch.tensor([2, -1, 0])
    expect = [-math.log(math.exp(3) / (math.exp(1) + math.exp(2) + math.exp(3))), math.log(3.0)]
    assert float(top1_loss(f, target)) == pytest.approx(sum(expect) / 2, abs=1e-6)  # -1 ignored
    assert top1_loss(f, torch.tensor([-1, -1, -1])) is None
    # the paper's form: -sum_k sign(y_k)(y_k+1) log p_k with y = (-1, -1, 1) is twice this
    y = t([[-1, -1, 1]])
    paper = -(torch.sign(y) * (y + 1) * torch.log_softmax(f[:1], dim=1)).sum()
    assert float(paper) == pytest.approx(2 * expect[0], abs=1e-6)


def test_balancer_weights_are_inverse_to_running_magnitude():
    b = LossBalancer(("ml", "distance", "top1"), momentum=0.5)
    assert b.weights() == {"ml": 1.0, "distance": 1.0, "top1": 1.0}
    losses = {"ml": t(2.0), "distance": t(8.0), "top1": t(0.5)}
    total, w = b.combine(losses)
    assert w == pytest.approx({"ml": 3.5 / 2, "distance": 3.5 / 8, "top1": 3.5 / 0.5})
    assert float(total) == pytest.approx(10.5)  # each term 3.5; the sum keeps the raw magnitude
    _, w = b.combine({"ml": t(4.0), "distance": None, "top1": t(0.5)})
    assert b.ema == pytest.approx({"ml": 3.0, "distance": 8.0, "top1": 0.5})  # distance untouched
    mean = (3.0 + 8.0 + 0.5) / 3
    assert w == pytest.approx({"ml": mean / 3.0, "distance": mean / 8.0, "top1": mean / 0.5})
    b2 = LossBalancer()
    b2.load_state_dict(b.state_dict())
    assert b2.weights() == pytest.approx(b.weights())


def test_tracenet_loss_on_sampled_views_trains_every_head():
    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.5)).train()
    rng = np.random.default_rng(0)
    views = sample_views((314, 628), PartialLabel(2, 450.0, 160.0, 0.0), rng) + \
        sample_views((314, 628), PartialLabel(0, 300.0, 120.0, 12.0), rng)
    targets = targets_to_torch(stack_targets(views))
    out = net(torch.randn(len(views), 3, 224, 224))
    loss_fn = TraceNetLoss()
    total, parts, w = loss_fn(out, targets)
    assert set(parts) == {"ml", "distance", "top1"} and all(v is not None and v > 0 for v in parts.values())
    # distance: the two standard views, one a 'right' class with target 0
    d = out["distance"].detach().reshape(-1, 3)
    s_rows = [i for i, v in enumerate(views) if v.kind == "S"]
    expect = (abs(float(d[s_rows[0], 2]) - 0.0) + abs(float(d[s_rows[1], 0]) - 12.0)) / 2
    assert parts["distance"] == pytest.approx(expect, rel=1e-5)
    total.backward()
    for head in (net.attention, net.distance, net.top1):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def test_ablation_leaves_branches_with_zero_not_missing_gradients():
    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.5)).train()
    views = sample_views((314, 628), PartialLabel(1, 200.0, 160.0, 0.0), np.random.default_rng(0), ("P", "N"))
    out = net(torch.randn(len(views), 3, 224, 224))
    total, parts, _ = TraceNetLoss(branches=("top1",))(out, targets_to_torch(stack_targets(views)))
    assert set(parts) == {"top1"}
    total.backward()
    assert all(p.grad is not None for p in net.parameters())   # what DDP needs
    assert all(float(p.grad.abs().sum()) == 0 for p in net.distance.parameters())
    assert any(float(p.grad.abs().sum()) > 0 for p in net.top1.parameters())


def test_outside_zone_loss_hand_computed():
    from train.losses import outside_zone_loss

    att = torch.zeros(2, 3, 2, 2)
    att[0, 1] = t([[4.0, -1.0], [0.5, 9.0]])   # view 0, class 1: cell (1, 1) is in the zone
    att[1, 0] = t([[3.0, 3.0], [3.0, 3.0]])    # view 1 has no class: ignored
    mask = t([[[1, 1], [1, 0]], [[1, 1], [1, 1]]])
    loss = outside_zone_loss(att.requires_grad_(), mask, torch.tensor([1, -1]))
    assert loss.item() == pytest.approx(math.log(1 + math.exp(4.0)), abs=1e-6)  # max over masked = 4
    loss.backward()
    g = att.grad
    assert g[0, 1, 0, 0] > 0 and g[0, 1].abs().sum() == g[0, 1, 0, 0]  # only the masked argmax moves
    assert g[1].abs().sum() == 0
    assert outside_zone_loss(att, mask, torch.tensor([-1, -1])) is None


def test_whole_frames_join_the_multilabel_mean_as_more_views():
    """TraceNetLoss(full=...): the whole frames' logits are averaged with the views' in the
    multi-label loss, one row each."""
    from train.losses import TraceNetLoss

    views = {"ml": torch.tensor([[2.0, -1.0, 0.0]]), "distance": torch.zeros(1, 3, 1, 1),
             "top1": torch.zeros(1, 3)}
    targets = {"ml": torch.tensor([[1.0, 0.0, 0.0]]), "dist": torch.zeros(1, 3),
               "dist_mask": torch.zeros(1, 3), "top1": torch.tensor([0])}
    full = (torch.tensor([[0.5, 3.0, -2.0]]), torch.tensor([[1.0, -1.0, 0.0]]))
    _, parts, _ = TraceNetLoss(("ml",))(views, targets, full)
    sp = lambda z: math.log1p(math.exp(z))
    expected = (sp(-2.0) + (sp(-0.5) + sp(3.0))) / 2           # two supervised rows, one each
    assert parts["ml"] == pytest.approx(expected, rel=1e-6)
    _, alone, _ = TraceNetLoss(("ml",))(views, targets)
    assert alone["ml"] == pytest.approx(sp(-2.0), rel=1e-6)


def test_centre_loss_hand_computed():
    """KL(Gaussian at the centre || spatial softmax of the class's map): log(cells) for a flat
    map and a point target, ~0 when the map peaks on the centre's cell, None with no class; the
    gradient raises the centre's cell and lowers the others, on the assigned class only."""
    from train.losses import centre_loss

    cells = (16, 8.0, 8.0)                      # 2 x 2 cells at pixel centres 8 and 24
    att = torch.zeros(2, 3, 2, 2)
    centre = t([[24.0, 8.0], [8.0, 8.0]])        # view 0: cell (row 0, col 1)
    cls = torch.tensor([2, -1])
    flat = centre_loss(att.clone().requires_grad_(), centre, cls, cells, sigma_px=1.0)
    assert flat.item() == pytest.approx(math.log(4), abs=1e-5)
    a = att.clone().requires_grad_()
    centre_loss(a, centre, cls, cells, sigma_px=1.0).backward()
    g = a.grad
    assert g[0, 2, 0, 1] < 0 and (g[0, 2].flatten()[[0, 2, 3]] > 0).all()   # descent raises (0, 1)
    assert g[0, :2].abs().sum() == 0 and g[1].abs().sum() == 0
    peaked = att.clone()
    peaked[0, 2, 0, 1] = 12.0
    assert centre_loss(peaked, centre, cls, cells, sigma_px=1.0).item() < 1e-4
    # a wide target spreads over the cells: a flat map comes close to it, a peaked one does not
    assert centre_loss(att, centre, cls, cells, sigma_px=16.0).item() < 0.25
    assert centre_loss(peaked, centre, cls, cells, sigma_px=16.0).item() > 1.0
    assert centre_loss(att, centre, torch.tensor([-1, -1]), cells, 8.0) is None


def test_tracenet_loss_adds_the_centre_as_its_own_balanced_loss():
    from train.losses import TraceNetLoss

    out = {"ml": torch.zeros(2, 3), "distance": torch.zeros(2, 3, 1, 1), "top1": torch.zeros(2, 3),
           "attention": torch.zeros(2, 3, 2, 2)}
    tg = {"ml": t([[1, 0, 0], [0, 0, 1]]), "dist": torch.zeros(2, 3), "dist_mask": torch.zeros(2, 3),
          "top1": torch.tensor([0, 2]), "centre_xy": t([[8.0, 8.0], [24.0, 24.0]]),
          "centre_cls": torch.tensor([0, 2])}
    loss = TraceNetLoss(centre_cells=(16, 8.0, 8.0), centre_sigma_px=1.0)
    assert loss.branches == ("ml", "distance", "top1", "centre")
    _, parts, w = loss(out, tg)
    assert parts["centre"] == pytest.approx(math.log(4), abs=1e-5) and "centre" in w
    _, plain, _ = TraceNetLoss()(out, tg)
    assert "centre" not in plain


def test_balancer_scale_applies_after_the_balancing():
    """A factor on a loss's balanced weight changes its share; scaling the loss itself would not
    (its running magnitude scales with it)."""
    from train.losses import LossBalancer, TraceNetLoss

    plain, scaled = LossBalancer(("a", "b"), momentum=0.0), LossBalancer(("a", "b"), momentum=0.0, scale={"b": 0.25})
    for b in (plain, scaled):
        b.update({"a": t(2.0), "b": t(8.0)})
    wp, ws = plain.weights(), scaled.weights()
    assert wp == pytest.approx({"a": 2.5, "b": 0.625})      # mean 5 / magnitude
    assert ws == pytest.approx({"a": 2.5, "b": 0.625 * 0.25})
    times4 = LossBalancer(("a", "b"), momentum=0.0)
    times4.update({"a": t(2.0), "b": t(32.0)})              # the loss itself x 4
    w4 = times4.weights()
    assert w4["b"] * 32.0 / (w4["a"] * 2.0) == pytest.approx(wp["b"] * 8.0 / (wp["a"] * 2.0))  # same share
    assert LossBalancer(("a",), scale={"a": 3.0}).weights() == {"a": 3.0}   # before any loss is seen
    with pytest.raises(ValueError, match="centre_weight"):
        TraceNetLoss(centre_cells=(16, 8.0, 8.0), centre_weight=0.0)


def test_a_centre_head_loss_stays_out_of_the_balancing():
    """centre_apart (the model's own centre head): the other losses get the weights they would
    without the centre loss; balanced in with them, its magnitude would move all of theirs."""
    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.5, centre_head=True)).train()
    rng = np.random.default_rng(0)
    views = sample_views((314, 628), PartialLabel(2, 450.0, 160.0, 0.0), rng) + \
        sample_views((314, 628), PartialLabel(0, 300.0, 120.0, 12.0), rng)
    targets = targets_to_torch(stack_targets(views))
    n = len(views)
    targets["centre_xy"], targets["centre_cls"] = torch.full((n, 2), 112.0), torch.tensor([2] * (n // 2) + [0] * (n - n // 2))
    out = net(torch.randn(n, 3, 224, 224))
    cells = (16, 7.5, 7.5)
    _, _, plain_w = TraceNetLoss()(out, targets)
    total, parts, apart_w = TraceNetLoss(centre_cells=cells, centre_weight=0.5, centre_apart=True)(out, targets)
    _, _, balanced_w = TraceNetLoss(centre_cells=cells)(out, targets)
    assert parts["centre"] > 0 and apart_w["centre"] == 0.5
    assert {k: apart_w[k] for k in plain_w} == pytest.approx(plain_w)
    assert {k: balanced_w[k] for k in plain_w} != pytest.approx(plain_w)   # what centre_apart avoids
    total.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.centre.parameters())
