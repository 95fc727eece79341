"""The Path Sampler's guarantees, the per-kind supervision, mirroring and straight downsampling."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from train.model.config import CLASSES
from train.views import (MIRROR, PartialLabel, View, crop, downsample_straight, mirror_image, mirror_label,
                         negative_view, safe_zone, sample_views, stack_targets, standard_view)

S = 224
ZONE = (90, 160)


def inside(box, hw):
    x0, y0, x1, y1 = box
    return 0 <= x0 and 0 <= y0 and x1 <= hw[1] and y1 <= hw[0]


def contains(outer, inner):
    return outer[0] <= inner[0] and outer[1] <= inner[1] and outer[2] >= inner[2] and outer[3] >= inner[3]


def disjoint(a, b):
    return a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]


def any_negative_fits(hw, zone):
    """Brute force: does any in-image S x S crop avoid the zone?"""
    x0 = np.arange(hw[1] - S + 1)[:, None]
    y0 = np.arange(hw[0] - S + 1)[None, :]
    ok = (x0 + S <= zone[0]) | (x0 >= zone[2]) | (y0 + S <= zone[1]) | (y0 >= zone[3])
    return bool(ok.any())


frames = st.tuples(st.integers(224, 480), st.integers(224, 900)).flatmap(
    lambda hw: st.tuples(st.just(hw), st.builds(
        PartialLabel, st.integers(0, 2), st.floats(-30, hw[1] + 30), st.floats(-30, hw[0] + 30),
        st.floats(0, 15)), st.integers(0, 2**32 - 1)))


@settings(max_examples=300, deadline=None)
@given(frames)
def test_sampler_guarantees(frame):
    hw, label, seed = frame
    rng = np.random.default_rng(seed)
    zone = safe_zone(hw, label, ZONE)
    assert inside(zone, hw) and zone[2] - zone[0] == 160 and zone[3] - zone[1] == 90
    views = sample_views(hw, label, rng)
    kinds = [v.kind for v in views]
    assert kinds[:2] == ["S", "P"]
    assert ("N" in kinds) == any_negative_fits(hw, zone)
    for v in views:
        assert v.size == S and inside(v.box, hw), v
        if v.kind == "S":
            assert v.box[3] == hw[0]                          # reaches the image bottom
            centred = abs(v.x0 + (S - 1) / 2 - label.u) <= 0.5  # pixel centres at integers
            clamped = v.x0 in (0, hw[1] - S)
            assert centred or clamped
        elif v.kind == "P":
            assert contains(v.box, zone)
        else:
            assert disjoint(v.box, zone)
        if v.kind != "S" and 0 <= label.u < hw[1] and 0 <= label.v < hw[0]:
            # the centre itself: in every P view, in no N view (S: centred on it, checked above)
            inside_view = v.x0 <= label.u < v.x0 + S and v.y0 <= label.v < v.y0 + S
            assert inside_view == (v.kind == "P")


def test_supervision_per_view_kind():
    label = PartialLabel(CLASSES.index("left"), 300.0, 150.0, 0.0)
    views = sample_views((314, 628), label, np.random.default_rng(0), kinds=("S", "P", "N"))
    t = {v.kind: v.targets for v in views}
    assert set(t) == {"S", "P", "N"}
    np.testing.assert_array_equal(t["S"]["ml"], [0, 1, 0])
    np.testing.assert_array_equal(t["P"]["ml"], [0, 1, 0])
    np.testing.assert_array_equal(t["N"]["ml"], [0, -1, 0])      # partial negative only
    np.testing.assert_array_equal(t["S"]["dist_mask"], [0, 1, 0])  # turning class, target 0: supervised
    np.testing.assert_array_equal(t["S"]["dist"], [0, 0, 0])
    np.testing.assert_array_equal(t["P"]["dist_mask"], [0, 0, 0])
    np.testing.assert_array_equal(t["N"]["dist_mask"], [0, 0, 0])
    assert (t["S"]["top1"], t["P"]["top1"], t["N"]["top1"]) == (1, 1, -1)
    batch = stack_targets(views)
    assert batch["ml"].shape == (3, 3) and batch["top1"].dtype == np.int64
    straight = sample_views((314, 628), PartialLabel(0, 320.0, 100.0, 14.2), np.random.default_rng(0), ("S",))[0]
    np.testing.assert_allclose(straight.targets["dist"], [14.2, 0, 0], rtol=1e-6)


def test_equal_proportions_and_random_positions():
    rng = np.random.default_rng(1)
    label = PartialLabel(0, 320.0, 150.0, 10.0)
    views = [v for _ in range(400) for v in sample_views((314, 628), label, rng)]
    counts = {k: sum(v.kind == k for v in views) for k in "SPN"}
    assert counts == {"S": 400, "P": 400, "N": 400}
    pos = np.array([(v.x0, v.y0) for v in views if v.kind == "P"])
    zone = safe_zone((314, 628), label, ZONE)
    # positives cover the whole feasible range of corners, not one fixed crop
    assert pos[:, 0].min() == zone[2] - S and pos[:, 0].max() == zone[0]
    assert pos[:, 1].min() == 0 and pos[:, 1].max() == 90
    assert len({tuple(p) for p in pos}) > 200


def test_no_negative_when_nothing_avoids_the_zone():
    label = PartialLabel(1, 112.0, 112.0, 0.0)
    assert negative_view((224, 224), label, np.random.default_rng(0)) is None
    assert [v.kind for v in sample_views((224, 224), label, np.random.default_rng(0))] == ["S", "P"]


def test_safe_zone_is_clamped_into_the_image():
    assert safe_zone((314, 628), PartialLabel(0, 5.0, 300.0, 1.0), ZONE) == (0, 224, 160, 314)
    assert safe_zone((314, 628), PartialLabel(0, 620.0, -3.0, 1.0), ZONE) == (468, 0, 628, 90)


def test_small_image_and_bad_kind_are_refused():
    with pytest.raises(ValueError, match="smaller"):
        sample_views((200, 628), PartialLabel(0, 1.0, 1.0, 1.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="kind"):
        sample_views((314, 628), PartialLabel(0, 1.0, 1.0, 1.0), np.random.default_rng(0), kinds=("X",))
    with pytest.raises(ValueError, match="direction"):
        PartialLabel.from_direction("back", 1, 2, 3)


def test_crop_takes_the_views_pixels():
    img = np.arange(314 * 628 * 3, dtype=np.int64).reshape(314, 628, 3)
    v = View("P", 17, 33, 224)
    c = crop(img, v)
    assert c.shape == (224, 224, 3)
    assert (c[0, 0] == img[33, 17]).all() and (c[-1, -1] == img[33 + 223, 17 + 223]).all()


def test_mirror_swaps_left_right_and_mirrors_u():
    assert [CLASSES[m] for m in MIRROR] == ["straight", "right", "left"]
    w = 628
    for c, expect in [(0, 0), (1, 2), (2, 1)]:
        m = mirror_label(PartialLabel(c, 100.0, 150.0, 7.0), w)
        assert (m.cls, m.u, m.v, m.distance_m) == (expect, 527.0, 150.0, 7.0)
        assert mirror_label(m, w) == PartialLabel(c, 100.0, 150.0, 7.0)
    img = np.random.default_rng(0).integers(0, 255, (314, w, 3), dtype=np.uint8)
    mir = mirror_image(img)
    assert (mir[150, 527] == img[150, 100]).all() and mir.flags["C_CONTIGUOUS"]
    # the standard view and the safe zone of the mirrored frame are the mirrors of the frame's,
    # to the pixel, at whole, half and other centres, near the middle and clamped at the edges
    for u in [201.0, 201.5, 202.5, 313.5, 314.0, 300.5, 327.5, 20.0, 600.25]:
        lab = PartialLabel(2, u, 150.5, 3.0)
        x0, _ = standard_view((314, w), lab)
        mx0, _ = standard_view((314, w), mirror_label(lab, w))
        assert mx0 == w - S - x0, u
        zx0, zy0, zx1, zy1 = safe_zone((314, w), lab, ZONE)
        mz = safe_zone((314, w), mirror_label(lab, w), ZONE)
        assert mz == (w - zx1, zy0, w - zx0, zy1), u
        assert abs((x0 + (S - 1) / 2) - np.clip(u, (S - 1) / 2, w - 1 - (S - 1) / 2)) <= 0.5, u


def test_downsample_straight_keeps_turns_and_a_sixth_of_straight():
    rng = np.random.default_rng(0)
    classes = rng.choice(3, size=6000, p=[0.9, 0.05, 0.05])
    kept = downsample_straight(classes, keep=1 / 6, seed=7)
    n_straight = int((classes == 0).sum())
    assert set(np.flatnonzero(classes != 0)) <= set(kept)
    assert int((classes[kept] == 0).sum()) == round(n_straight / 6)
    assert np.all(np.diff(kept) > 0)
    np.testing.assert_array_equal(kept, downsample_straight(classes, keep=1 / 6, seed=7))
    assert not np.array_equal(kept, downsample_straight(classes, keep=1 / 6, seed=8))
    assert len(downsample_straight(classes, keep=1.0)) == len(classes)


# --- outside-the-safe-zone cells (TrainConfig.zone_negatives) ---------------------------

def test_outside_zone_cells_marks_exactly_the_cells_beyond_the_grown_zone():
    from train.views import outside_zone_cells

    # 64-px view, stride 16: cell centres at 8, 24, 40, 56; the zone covers x 20..44, y 0..30
    m = outside_zone_cells((20, 0, 44, 30), 64, 16, (8.0, 8.0), margin=0.0)
    expect = np.ones((4, 4), bool)
    expect[0:2, 1:3] = False  # rows centred 8, 24 and columns centred 24, 40 lie in the zone
    assert np.array_equal(m, expect)
    grown = outside_zone_cells((20, 0, 44, 30), 64, 16, (8.0, 8.0), margin=16.0)
    assert not grown[:3, :].any() and grown[3].all()  # columns 8..56 and rows up to 46 now inside


def test_sampler_zone_masks_never_cover_the_attention_centre():
    """Under strong augmentation (shift / scale / roll of P views) the cell holding the label's
    attention centre is never called negative, N views carry no mask, S / P views name their class."""
    from train.augment import Augmenter
    from train.dataset import Example, ViewSampler

    class Store:
        def image(self, d, f):
            return np.full((314, 628, 3), 90, np.uint8)

    rng = np.random.default_rng(0)
    labels = [PartialLabel(c, float(rng.uniform(40, 588)), float(rng.uniform(60, 250)), 5.0)
              for c in (0, 1, 2) for _ in range(10)]
    exs = [Example(0, i, lab) for i, lab in enumerate(labels)]
    sampler = ViewSampler(Store(), exs, 224, mirror=False, augmenter=Augmenter("strong"),
                          zone_negatives=(16, (7.5, 7.5), 16.0), centres=(0, 1, 2))
    seen, checked = set(), 0
    for _ in range(6):
        x, t, kinds = sampler.batch(rng, 16)
        assert t["out_mask"].shape == (16, 14, 14)
        for i, k in enumerate(kinds):
            seen.add(k)
            if k == "N":
                assert int(t["out_cls"][i]) == -1 and float(t["out_mask"][i].sum()) == 0
            elif int(t["top1"][i]) < 0:   # an S view below its class's zone (v < 135 here): no mask
                assert k == "S" and int(t["out_cls"][i]) == -1 and float(t["out_mask"][i].sum()) == 0
            else:
                assert int(t["out_cls"][i]) == int(t["top1"][i])
                assert 0 < float(t["out_mask"][i].sum()) < 14 * 14
                # the sampler's own mask, at the centre as the jitter moved it (centre_xy)
                if int(t["centre_cls"][i]) >= 0:
                    cx, cy = (float(c) for c in t["centre_xy"][i])
                    assert not t["out_mask"][i][int(cy // 16), int(cx // 16)], (k, cx, cy)
                    checked += 1
    assert seen == {"S", "P", "N"} and checked > 20
    # the masks cell by cell, moved with the jitter and the mirror: test_sampler_batches.py


def test_oracle_targets_fill_unknowns_from_truth_and_follow_the_mirror():
    from train.dataset import oracle_targets
    from train.views import View, targets_for

    row = {"affordances": [{"direction": "left", "u": 100.0, "v": 150.0, "visible": True},
                           {"direction": "straight", "u": 250.0, "v": 140.0, "visible": True}]}
    lab = PartialLabel(CLASSES.index("left"), 100.0, 150.0, 0.0)
    s = View("S", 0, 90, 224, targets_for("S", lab))  # x 0..224: holds left's zone, not straight's
    oracle_targets(s, row, lab.cls, (314, 640))
    assert list(s.targets["ml"]) == [0.0, 1.0, -1.0]   # straight's zone straddles the edge; right absent
    far = View("S", 400, 90, 224, targets_for("S", PartialLabel(0, 500.0, 150.0, 15.0)))
    oracle_targets(far, row, 0, (314, 640))
    assert list(far.targets["ml"]) == [1.0, -1.0, -1.0]  # left's zone is disjoint from x 400..624
    # mirrored frame (width 640): truth's left is now right, at u = 539
    m = View("P", 400, 90, 224, targets_for("P", PartialLabel(0, 500.0, 150.0, 15.0)))
    oracle_targets(m, row, 0, (314, 640), mirrored=True)
    assert list(m.targets["ml"]) == [1.0, -1.0, 1.0]
    hidden = {"affordances": [{"direction": "right", "visible": False}]}
    v = View("N", 0, 0, 224, targets_for("N", lab))
    oracle_targets(v, hidden, lab.cls, (314, 640))
    assert list(v.targets["ml"]) == [-1.0, -1.0, 0.0]  # invisible: unknown; the assigned class keeps -1


def test_extra_labels_are_located_positives_and_negatives_and_the_rest_stays_unknown():
    from train.dataset import extra_targets
    from train.views import View, targets_for

    straight = PartialLabel(CLASSES.index("straight"), 300.0, 140.0, 15.0)
    left = PartialLabel(CLASSES.index("left"), 120.0, 160.0, 9.0)       # another drive's branch here
    s = View("S", 188, 90, 224, targets_for("S", straight))            # x 188..412: left's zone cut by the edge
    extra_targets(s, [left], (314, 628))
    assert list(s.targets["ml"]) == [1.0, 0.0, 0.0]
    p = View("P", 20, 90, 224, targets_for("P", straight))             # x 20..244: holds left's zone
    extra_targets(p, [left], (314, 628))
    assert list(p.targets["ml"]) == [1.0, 1.0, 0.0]                   # right: no drive went there, unknown
    n = View("N", 404, 90, 224, targets_for("N", straight))            # x 404..628: avoids both zones
    extra_targets(n, [left], (314, 628))
    assert list(n.targets["ml"]) == [-1.0, -1.0, 0.0]
    # mirrored with the frame: the extra becomes a right branch at W - 1 - u
    m = mirror_label(left, 628)
    assert (CLASSES[m.cls], m.u) == ("right", 507.0)
    # near the border the zone is shifted into the image, as the assigned class's is: a branch
    # at u = 30 (zone x 0..160) is held by a view at x 0..224; unshifted (-50..110) none could
    edge = PartialLabel(CLASSES.index("left"), 30.0, 300.0, 4.0)         # and low: zone y 224..314
    low = View("P", 0, 90, 224, targets_for("P", straight))
    extra_targets(low, [edge], (314, 628))
    assert low.targets["ml"][CLASSES.index("left")] == 1.0
    from train.views import zone_box

    assert zone_box((314, 628), 30.0, 300.0) == (0, 224, 160, 314)


def test_absent_directions_are_negative_in_every_view_and_follow_the_mirror():
    from train.dataset import Example, ViewSampler

    class Store:
        def image(self, d, f):
            return np.full((314, 628, 3), 90, np.uint8)

    straight, left, right = (CLASSES.index(c) for c in ("straight", "left", "right"))
    ex = Example(0, 0, PartialLabel(straight, 300.0, 140.0, 15.0), absent=(right,))
    rng = np.random.default_rng(0)
    _, t, kinds = ViewSampler(Store(), [ex], 224, mirror=False).batch(rng, 24)
    assert set(kinds) == {"S", "P", "N"}
    assert (t["ml"][:, right] == -1).all() and (t["ml"][:, left] == 0).all()   # left stays unknown
    _, t, _ = ViewSampler(Store(), [ex], 224, mirror=True).batch(rng, 40)
    mirrored = t["ml"][:, left] == -1                                          # mirrored frames: right -> left
    assert 0 < int(mirrored.sum()) < 40 and ((t["ml"][:, right] == -1) == ~mirrored).all()


def test_zone_mask_names_the_assigned_class_even_with_other_positives():
    """An oracle view of a left frame may also carry straight = +1; the outside-zone negative is
    still for left (the class whose safe zone the mask was cut around)."""
    from train.views import View, stack_targets, targets_for

    v = View("S", 0, 90, 224, targets_for("S", PartialLabel(CLASSES.index("left"), 100.0, 150.0, 0.0)))
    v.targets["ml"][CLASSES.index("straight")] = 1.0  # what oracle_targets may add
    t = stack_targets([v], [np.ones((14, 14), bool)])
    assert int(t["out_cls"][0]) == CLASSES.index("left")


def test_whole_frames_carry_the_frame_level_directions_and_follow_the_mirror():
    """ViewSampler.full_batch: the full image, +1 for the assigned class and the extras, -1 for
    the absent directions, the rest unknown; a mirrored frame swaps left and right and its pixels."""
    from train.dataset import Example, ViewSampler

    img = np.zeros((314, 628, 3), np.uint8)
    img[:, :314] = 200  # bright left half: tells a mirrored frame apart

    class Store:
        def image(self, d, f):
            return img

    straight, left, right = (CLASSES.index(c) for c in ("straight", "left", "right"))
    ex = Example(0, 0, PartialLabel(straight, 300.0, 140.0, 15.0),
                 extras=(PartialLabel(left, 120.0, 160.0, 9.0),), absent=(right,))
    x, y = ViewSampler(Store(), [ex], 224, mirror=False).full_batch(np.random.default_rng(0), 3)
    assert tuple(x.shape) == (3, 3, 314, 628) and tuple(y.shape) == (3, 3)
    assert y.tolist() == [[1.0, 1.0, -1.0]] * 3
    x, y = ViewSampler(Store(), [ex], 224, mirror=True).full_batch(np.random.default_rng(1), 40)
    mirrored = (y[:, left] == -1).numpy()
    assert 0 < mirrored.sum() < 40
    assert (y[mirrored].numpy() == [1.0, -1.0, 1.0]).all() and (y[~mirrored].numpy() == [1.0, 1.0, -1.0]).all()
    bright_left = (x[:, 0, :, :314].mean(axis=(1, 2)) > x[:, 0, :, 314:].mean(axis=(1, 2))).numpy()
    assert (bright_left == ~mirrored).all()   # the pixels were mirrored with the labels
    # unknown stays unknown: a frame with neither extras nor absences supervises its own class only
    _, y = ViewSampler(Store(), [Example(0, 0, PartialLabel(left, 100.0, 150.0, 0.0))], 224,
                       mirror=False).full_batch(np.random.default_rng(0), 2)
    assert y.tolist() == [[0.0, 1.0, 0.0]] * 2


def test_whole_frames_of_the_oracle_carry_the_frame_truth_and_follow_the_mirror():
    """With the oracle, a whole frame's targets are its truth: +1 listed and visible, 0 listed
    but invisible, -1 not listed, whatever the label says; mirrored, left and right swap."""
    from types import SimpleNamespace

    from train.dataset import Example, ViewSampler, oracle_frame_targets

    row = {"affordances": [{"direction": "straight", "u": 300.0, "v": 140.0, "visible": True},
                           {"direction": "right", "visible": False}]}
    assert oracle_frame_targets(row).tolist() == [1.0, -1.0, 0.0]
    assert oracle_frame_targets(row, mirrored=True).tolist() == [1.0, 0.0, -1.0]
    assert oracle_frame_targets({"affordances": []}).tolist() == [-1.0, -1.0, -1.0]   # a dead end

    class Store:
        drives = [SimpleNamespace(truth=[row])]

        def image(self, d, f):
            return np.zeros((314, 628, 3), np.uint8)

    left = CLASSES.index("left")   # the label names left; the truth does not
    ex = Example(0, 0, PartialLabel(left, 100.0, 150.0, 0.0), absent=(CLASSES.index("straight"),))
    _, y = ViewSampler(Store(), [ex], 224, mirror=True, oracle=True).full_batch(np.random.default_rng(2), 40)
    rows = {tuple(r) for r in y.tolist()}
    assert rows == {(1.0, -1.0, 0.0), (1.0, 0.0, -1.0)}


def test_extra_anchor_cuts_views_around_another_drives_direction():
    """extra_anchor=1: a frame with an extra has every view cut around that extra, which is the
    view's class (top-1, +1 in S / P, -1 in N, its own distance on S); the frame's own direction
    becomes a located extra.  extra_anchor=0: the views follow the own direction."""
    from train.dataset import Example, ViewSampler

    class Store:
        def image(self, d, f):
            return np.full((314, 628, 3), 90, np.uint8)

    straight, left = CLASSES.index("straight"), CLASSES.index("left")
    own, extra = PartialLabel(straight, 400.0, 140.0, 15.0), PartialLabel(left, 120.0, 200.0, 6.5)
    ex = Example(0, 0, own, extras=(extra,))
    _, t, kinds = ViewSampler(Store(), [ex], 224, mirror=False, extra_anchor=1.0).batch(np.random.default_rng(0), 30)
    kinds = np.array(kinds)
    assert set(kinds) == {"S", "P", "N"}
    sp = kinds != "N"
    assert (t["top1"][sp] == left).all() and (t["ml"][sp, left] == 1).all() and (t["ml"][~sp, left] == -1).all()
    s = kinds == "S"
    assert (t["dist"][s, left] == 6.5).all() and (t["dist_mask"][s, left] == 1).all()
    assert (t["dist_mask"][:, straight] == 0).all()
    # the own direction, now a located extra: -1 in the S / P views around the left turn (each of
    # them avoids its zone, 280 px away), +1 in some N views (which may hold it)
    assert (t["ml"][sp, straight] == -1).all() and (t["ml"][~sp, straight] == 1).any()
    _, t0, _ = ViewSampler(Store(), [ex], 224, mirror=False).batch(np.random.default_rng(0), 30)
    assert set(t0["top1"].tolist()) <= {straight, -1}
    with pytest.raises(ValueError, match="extra_anchor"):
        ViewSampler(Store(), [ex], 224, extra_anchor=1.5)


def test_each_view_carries_its_lift_above_the_frame_bottom():
    """targets["lift"]: pixels from the view's bottom edge down to the frame's, moved by the
    geometric jitter's vertical shift (the content came from that much higher up)."""
    from train.augment import Augmenter
    from train.dataset import Example, ViewSampler

    class Store:
        def image(self, d, f):
            return np.full((314, 628, 3), 90, np.uint8)

    rng = np.random.default_rng(0)
    exs = [Example(0, i, PartialLabel(c, float(rng.uniform(100, 528)), 150.0, 5.0))
           for i, c in enumerate((0, 1, 2) * 4)]
    plain = ViewSampler(Store(), exs, 224, mirror=False)
    seen_above = False
    for seed in range(4):
        r = np.random.default_rng(seed)
        _, t, kinds = plain.batch(r, 12)
        for i, k in enumerate(kinds):
            lift = float(t["lift"][i])
            assert 0.0 <= lift <= 314 - 224
            if k == "S":
                assert lift == 0.0   # a standard view reaches the bottom
            seen_above |= lift > 0
    assert seen_above
    jittered = ViewSampler(Store(), exs, 224, mirror=False, augmenter=Augmenter("strong"))
    _, t, kinds = jittered.batch(np.random.default_rng(5), 48)
    s = np.array([k == "S" for k in kinds])
    assert (t["lift"][s] == 0).all()                            # no geometry on standard views
    off_grid = t["lift"][~s] % 1 != 0
    assert off_grid.any() and (t["lift"][~s] > -0.06 * 224).all()  # jitter shifts by up to 5 %


def test_sampler_centres_follow_the_label_through_mirror_and_jitter():
    """centres=(classes): an S / P view's centre_xy is the label's attention centre in view pixels
    (exactly, for unwarped views; moved with the pixels under geometric jitter: the centre of a
    marker drawn at the label stays on the marker), class = the view's top-1; N views: -1."""
    import cv2

    from train.augment import Augmenter
    from train.dataset import Example, ViewSampler

    rng = np.random.default_rng(1)
    labels = [PartialLabel(c, float(rng.uniform(60, 568)), float(rng.uniform(100, 250)), 5.0)
              for c in (0, 1, 2) for _ in range(6)]

    class Store:   # each frame: a bright disc on the label's centre
        def image(self, d, f):
            img = np.full((314, 628, 3), 40, np.uint8)
            cv2.circle(img, (int(round(labels[f].u)), int(round(labels[f].v))), 6, (255, 255, 255), -1)
            return img

    exs = [Example(0, i, lab) for i, lab in enumerate(labels)]
    plain = ViewSampler(Store(), exs, 224, mirror=True, centres=(0, 1, 2))
    x, tg, kinds = plain.batch(np.random.default_rng(2), 24)
    jit = ViewSampler(Store(), exs, 224, mirror=True, centres=(0, 1, 2), augmenter=Augmenter("strong"))
    xj, tj, kj = jit.batch(np.random.default_rng(3), 48)
    seen = 0
    for xs, t_, ks in ((x, tg, kinds), (xj, tj, kj)):
        for i, k in enumerate(ks):
            c = int(t_["centre_cls"][i])
            if k == "N":
                assert c == -1
                continue
            if c < 0:
                continue   # jitter moved the centre out of the view
            assert c == int(t_["top1"][i])
            cx, cy = (float(v) for v in t_["centre_xy"][i])
            if not (8 <= cx < 216 and 8 <= cy < 216):
                continue   # the disc clipped at the border
            img = cv2.blur(xs[i].numpy().mean(axis=0), (11, 11))  # (224, 224) grey, noise averaged out
            yy, xx = np.unravel_index(int(img.argmax()), img.shape)  # the disc's centre
            assert abs(xx - cx) <= 2.5 and abs(yy - cy) <= 2.5, (k, cx, cy, xx, yy)
            seen += 1
    assert seen > 20
    turns = ViewSampler(Store(), exs, 224, mirror=True, centres=(1, 2))   # --centre-loss turns
    _, tt, kt = turns.batch(np.random.default_rng(4), 36)
    cls, top1 = tt["centre_cls"].numpy(), tt["top1"].numpy()
    assert ((cls == -1) == ((top1 == 0) | np.array([k == "N" for k in kt]))).all()
