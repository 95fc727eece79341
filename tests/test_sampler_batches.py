"""ViewSampler batches end to end: extras, zone masks, the oracle and the lift follow the mirror
and the jitter; class balance, mirror rate and view kinds as specified; a view with two known
positives trains no top-1 class; the loss balancer's momentum; seeded sensor noise.  (Each
test fails on a mutation the per-function tests let through: a review, seventeenth stop.)"""
from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import torch

from train.augment import PRESETS, Augmenter, AugmentParams
from train.dataset import Example, ViewSampler
from train.losses import LossBalancer
from train.model.config import CLASSES
from train.views import MIRROR, PartialLabel, outside_zone_cells

STRAIGHT, LEFT, RIGHT = (CLASSES.index(c) for c in ("straight", "left", "right"))


class Store:
    def __init__(self, truth=None):
        self.drives = [SimpleNamespace(truth=truth)]

    def image(self, d, f):
        return np.full((314, 628, 3), 90, np.uint8)


class Shift(Augmenter):
    """A fixed geometric shift (no photometric change) wherever the config allows geometry:
    P / N views get it, S views (the sampler's geometric_prob=0 copy) do not."""
    DX, DY = 40.0, 20.0

    def sample(self, rng, shape):
        rng.random()
        return AugmentParams(geometric=(1.0, self.DX, self.DY, 0.0) if self.config.geometric_prob > 0 else None)


def test_extras_follow_the_mirror_in_views():
    """A left frame with a right branch far to its left: in every S / P view the assigned class
    (left, or right when mirrored) is +1 and the other turn, located far away, is -1."""
    ex = Example(0, 0, PartialLabel(LEFT, 400.0, 200.0, 6.0), extras=(PartialLabel(RIGHT, 100.0, 200.0, 6.0),))
    _, t, kinds = ViewSampler(Store(), [ex], 224, kinds=("S", "P"), mirror=True).batch(np.random.default_rng(0), 60)
    top1, ml = t["top1"].numpy(), t["ml"].numpy()
    assert 0 < (top1 == RIGHT).sum() < 60            # both mirrored and plain frames were drawn
    for i in range(len(kinds)):
        assert ml[i, top1[i]] == 1 and ml[i, MIRROR[top1[i]]] == -1, (kinds[i], top1[i], ml[i])


def test_oracle_targets_follow_the_mirror_in_views():
    """Truth: a left turn at u = 400 only.  Mirrored frames are right frames whose truth has no
    left; plain frames are left frames whose truth has no right: the other turn is -1 either way."""
    truth = [{"affordances": [{"direction": "left", "u": 400.0, "v": 200.0, "visible": True}]}]
    ex = Example(0, 0, PartialLabel(LEFT, 400.0, 200.0, 6.0))
    sampler = ViewSampler(Store(truth), [ex], 224, kinds=("S", "P"), mirror=True, oracle=True)
    _, t, kinds = sampler.batch(np.random.default_rng(0), 60)
    top1, ml = t["top1"].numpy(), t["ml"].numpy()
    assert 0 < (top1 == RIGHT).sum() < 60
    assert all(ml[i, MIRROR[top1[i]]] == -1 and ml[i, STRAIGHT] == -1 for i in range(len(kinds)))


def test_zone_masks_move_with_the_jitter_and_the_mirror():
    """The outside-zone mask of an S / P view is the one of the 160 x 90 zone around the view's
    own (moved, mirrored) attention centre: centres half-way between pixels (whose mirrors are
    too) away from the borders, so the zone's pixels are exactly centre - 79.5 ... centre + 79.5
    (and 44.5 down and up), whose outer edges are centre -/+ (80, 45)."""
    rng = np.random.default_rng(0)
    exs = [Example(0, i, PartialLabel(c, rng.integers(100, 250) + 0.5, rng.integers(150, 260) + 0.5, 5.0))
           for i, c in enumerate((0, 1, 2) * 4)]
    shift = Shift(replace(PRESETS["none"], geometric_prob=1.0))
    sampler = ViewSampler(Store(), exs, 224, kinds=("S", "P"), mirror=True, augmenter=shift,
                          zone_negatives=(16, (7.5, 7.5), 16.0), centres=(0, 1, 2))
    checked = 0
    for seed in range(3):
        _, t, kinds = sampler.batch(np.random.default_rng(seed), 24)
        for i in range(len(kinds)):
            if int(t["centre_cls"][i]) < 0:
                continue
            cx, cy = (float(v) for v in t["centre_xy"][i])
            expect = outside_zone_cells((cx - 80, cy - 45, cx + 80, cy + 45), 224, 16, (7.5, 7.5), 16.0)
            np.testing.assert_array_equal(t["out_mask"][i].numpy().astype(bool), expect, err_msg=kinds[i])
            checked += 1
    assert checked > 40


def test_lift_adds_the_jitters_downward_shift():
    ex = Example(0, 0, PartialLabel(LEFT, 300.0, 200.0, 6.0))
    aug = Shift(replace(PRESETS["none"], geometric_prob=1.0))
    _, t, kinds = ViewSampler(Store(), [ex], 224, kinds=("P",), mirror=False, augmenter=aug,
                              centres=(LEFT,)).batch(np.random.default_rng(0), 20)
    for i in range(len(kinds)):
        y0 = 200.0 + Shift.DY - float(t["centre_xy"][i][1])       # the centre moved down by DY
        assert float(t["lift"][i]) == 314 - (y0 + 224) + Shift.DY


def test_balancer_ema_weighs_the_old_magnitude_by_the_momentum():
    b = LossBalancer(("a",), momentum=0.9)
    b.update({"a": torch.tensor(2.0)})
    b.update({"a": torch.tensor(4.0)})
    assert abs(b.ema["a"] - (0.9 * 2.0 + 0.1 * 4.0)) < 1e-9


def test_sensor_noise_is_reproducible_from_the_params():
    aug = Augmenter(replace(PRESETS["strong"], noise_prob=1.0))
    img = np.full((64, 64, 3), 120, np.uint8)
    p = aug.sample(np.random.default_rng(3), img.shape)
    assert p.noise is not None
    np.testing.assert_array_equal(aug.apply(img, p)[0], aug.apply(img, p)[0])


def test_sampler_balances_classes_mirrors_half_and_draws_kinds_equally():
    exs = [Example(0, i, PartialLabel(c, 314.0, 200.0, 5.0)) for i, c in enumerate([0] * 10 + [1] * 2 + [2] * 2)]
    _, t, _ = ViewSampler(Store(), exs, 224, kinds=("S",), mirror=False).batch(np.random.default_rng(0), 600)
    counts = np.bincount(t["top1"].numpy(), minlength=3)
    assert (abs(counts - 200) < 50).all(), counts
    left = [Example(0, 0, PartialLabel(LEFT, 300.0, 200.0, 6.0))]
    _, t, _ = ViewSampler(Store(), left, 224, kinds=("S",), mirror=True).batch(np.random.default_rng(0), 400)
    assert abs(float((t["top1"] == RIGHT).float().mean()) - 0.5) < 0.1
    _, _, kinds = ViewSampler(Store(), left, 224, mirror=True).batch(np.random.default_rng(0), 600)
    assert all(abs(kinds.count(k) - 200) < 50 for k in "SPN"), {k: kinds.count(k) for k in "SPN"}


def test_top1_is_dropped_on_views_with_two_known_positives():
    """A straight frame whose left branch (another drive's) lies in the same view: ml knows both
    are present, so a softmax target of 'straight' alone would train 'left' down where it is
    known to be; the zone mask and the centre still belong to the assigned class."""
    ex = Example(0, 0, PartialLabel(STRAIGHT, 320.0, 144.0, 15.0), extras=(PartialLabel(LEFT, 290.0, 180.0, 8.0),))
    sampler = ViewSampler(Store(), [ex], 224, kinds=("S", "P"), mirror=False,
                          zone_negatives=(16, (7.5, 7.5), 16.0), centres=(STRAIGHT,))
    _, t, kinds = sampler.batch(np.random.default_rng(0), 30)
    both = (t["ml"] == 1).sum(dim=1) > 1
    assert both.any() and not both.all()
    assert (t["top1"][both] == -1).all(), t["top1"][both]
    assert (t["top1"][~both] == STRAIGHT).all()
    # the zone mask and the centre target still belong to the assigned class
    masked = t["out_mask"].flatten(1).any(dim=1)
    assert (t["out_cls"][both & masked] == STRAIGHT).all() and (both & masked).any()
    inside = t["centre_cls"] >= 0
    assert (t["centre_cls"][both & inside] == STRAIGHT).all() and (both & inside).any()


class TallStore(Store):
    def image(self, d, f):
        return np.full((480, 640, 3), 90, np.uint8)


def test_a_standard_view_below_its_safe_zone_says_nothing_of_the_class():
    """A 640x480 frame with a straight centre at v = 100: the zone (55..145) lies above the
    standard view (256..480), which would otherwise be +1 for straight and, with zone negatives,
    negative for it in every cell. Its distance still trains."""
    zn = dict(zone_negatives=(16, (7.5, 7.5), 16.0), centres=(STRAIGHT,))
    high = [Example(0, 0, PartialLabel(STRAIGHT, 320.0, 100.0, 15.0))]
    sampler = ViewSampler(TallStore(), high, 224, kinds=("S",), mirror=False, **zn)
    _, t, kinds = sampler.batch(np.random.default_rng(0), 4)
    assert (t["ml"][:, STRAIGHT] == 0).all() and (t["top1"] == -1).all()
    assert (t["out_cls"] == -1).all() and not t["out_mask"].any() and (t["centre_cls"] == -1).all()
    assert (t["dist_mask"][:, STRAIGHT] == 1).all() and (t["dist"][:, STRAIGHT] == 15.0).all()
    low = [Example(0, 0, PartialLabel(STRAIGHT, 320.0, 400.0, 4.0))]
    _, t, _ = ViewSampler(TallStore(), low, 224, kinds=("S",), mirror=False, **zn).batch(np.random.default_rng(0), 4)
    assert (t["ml"][:, STRAIGHT] == 1).all() and (t["top1"] == STRAIGHT).all() and (t["out_cls"] == STRAIGHT).all()
