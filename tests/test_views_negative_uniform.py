"""Negative views: every top-left corner whose crop avoids the safe zone is equally likely."""
import numpy as np

from train.views import PartialLabel, negative_view, safe_zone

S = 224


def test_negative_corners_are_uniform_over_the_union_not_per_rectangle():
    hw, label = (700, 900), PartialLabel(0, 450.0, 350.0, 0.0)
    zx0, zy0, zx1, zy1 = safe_zone(hw, label)
    x = np.arange(hw[1] - S + 1)[:, None]
    y = np.arange(hw[0] - S + 1)[None, :]
    sides = ((x + S <= zx0).astype(int) + (x >= zx1)) + ((y + S <= zy0).astype(int) + (y >= zy1))
    valid = sides > 0                                    # brute force: the crops that avoid the zone
    both = (sides > 1).sum() / valid.sum()               # share of them beside AND above / below it
    rng = np.random.default_rng(0)
    draws = [negative_view(hw, label, rng) for _ in range(20000)]
    assert all(valid[x0, y0] for x0, y0 in draws)
    drawn_both = np.mean([sides[x0, y0] > 1 for x0, y0 in draws])
    assert abs(drawn_both - both) < 0.015, (drawn_both, both)   # uniform: ~0.237; per rectangle: ~0.38
    # and every corner region is reached (left / right / above / below the zone)
    xs, ys = np.array(draws).T
    assert (xs + S <= zx0).any() and (xs >= zx1).any() and (ys + S <= zy0).any() and (ys >= zy1).any()
