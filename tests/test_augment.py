"""Appearance augmentation (numpy/OpenCV); the per-frame normalisation is tests/test_photometric.py."""

import cv2
import numpy as np
import pytest

from train import augment as A


@pytest.fixture(scope="module")
def scene():
    return A.demo_scene(3, hw=(160, 320), junction=True)


def luma(img):
    return img.astype(np.float64) @ A.LUMA_BGR.astype(np.float64)


def means(img):
    return img.reshape(-1, 3).astype(np.float64).mean(0)  # B, G, R


def same_kind(a, b):
    return a.shape == b.shape and a.dtype == b.dtype


# ------------------------------------------------------------------------ each operation
def test_brightness_scales_the_mean(scene):
    out = A.brightness(scene, 0.4)
    assert same_kind(out, scene)
    assert luma(out).mean() / luma(scene).mean() == pytest.approx(0.4, abs=0.01)


def test_contrast_scales_the_spread_about_the_mean(scene):
    out = A.contrast(scene, 0.5)
    assert same_kind(out, scene)
    assert luma(out).std() / luma(scene).std() == pytest.approx(0.5, abs=0.02)
    assert luma(out).mean() == pytest.approx(luma(scene).mean(), abs=1.0)


def test_gamma_moves_mid_tones_and_keeps_the_ends():
    ramp = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 3, axis=2)
    out = A.gamma(ramp, 1.5)
    assert same_kind(out, ramp)
    assert out[0, 0, 0] == 0 and out[0, 255, 0] == 255
    assert out[0, 128, 0] == round(255 * (128 / 255) ** 1.5)


def test_white_balance_casts_colour_but_keeps_luma(scene):
    warm, cool = A.white_balance(scene, 0.6), A.white_balance(scene, -0.6)
    assert same_kind(warm, scene)
    rb = lambda im: means(im)[2] / means(im)[0]  # noqa: E731
    assert rb(warm) / rb(scene) == pytest.approx(np.exp(0.9 * 0.6), rel=0.05)
    assert rb(cool) < 0.7 * rb(scene)
    grey = np.full((4, 4, 3), 100, np.uint8)
    assert luma(A.white_balance(grey, 0.6)).mean() == pytest.approx(100, abs=1.0)


def test_saturation_zero_is_grey_and_more_spreads_channels(scene):
    grey = A.saturation(scene, 0.0).astype(int)
    assert same_kind(grey, scene.astype(int))
    assert np.abs(grey - grey[..., :1]).max() <= 1
    spread = lambda im: im.astype(float).std(axis=2).mean()  # noqa: E731
    assert spread(A.saturation(scene, 1.5)) > 1.3 * spread(scene)


def test_sensor_noise_follows_shot_plus_read_model():
    flat = np.full((200, 200, 3), 128, np.uint8)
    rng = np.random.default_rng(0)
    shot, read = 0.004, 0.01
    out = A.sensor_noise(flat, rng, shot, read)
    assert same_kind(out, flat)
    want = np.sqrt(shot * 128 / 255 + read**2) * 255
    assert (out.astype(float) - 128).std() == pytest.approx(want, rel=0.05)
    dark = A.sensor_noise(np.full((200, 200, 3), 10, np.uint8), np.random.default_rng(0), shot, 0.0)
    assert (dark.astype(float) - 10).std() < 0.4 * want  # shot noise grows with the signal


def test_blurs_remove_detail_in_the_right_direction(scene):
    sharp = cv2.Laplacian(luma(scene), cv2.CV_64F).var()
    g = A.gaussian_blur(scene, 1.5)
    assert same_kind(g, scene) and cv2.Laplacian(luma(g), cv2.CV_64F).var() < 0.3 * sharp
    k = A.motion_kernel(9, 0)
    assert k.sum() == pytest.approx(1.0) and k.shape == (9, 9)
    dot = np.zeros((41, 41, 3), np.uint8)
    dot[20, 20] = 255
    m = A.motion_blur(dot, 9, 0)[..., 0]  # horizontal motion: a horizontal streak ~9 px long
    ys, xs = np.nonzero(m > 5)
    assert xs.max() - xs.min() + 1 in (8, 9, 10) and ys.max() - ys.min() <= 1
    v = A.motion_blur(dot, 9, 90)[..., 0]
    ys, xs = np.nonzero(v > 5)
    assert ys.max() - ys.min() + 1 in (8, 9, 10) and xs.max() - xs.min() <= 1


def test_jpeg_artefacts_grow_as_quality_drops(scene):
    err = {q: np.abs(A.jpeg(scene, q).astype(int) - scene).mean() for q in (15, 50, 95)}
    assert same_kind(A.jpeg(scene, 50), scene)
    assert err[15] > err[50] > err[95] > 0


def test_cast_shadow_darkens_inside_only_and_cools(scene):
    poly = [[50, 60], [200, 70], [220, 150], [40, 140]]
    out = A.cast_shadow(scene, [poly], darkness=0.5, softness=0.0)
    assert same_kind(out, scene)
    mask = A.shadow_mask(scene.shape, [poly], 0.0) > 0.99
    inside, outside = out[mask].astype(float), out[~A.shadow_mask(scene.shape, [poly], 0.0).astype(bool)]
    ratio = inside.mean(0) / scene[mask].astype(float).mean(0)
    assert ratio.mean() == pytest.approx(0.5, abs=0.04)
    assert ratio[0] > ratio[2]  # blue kept more than red: sky-lit shade
    np.testing.assert_array_equal(outside, scene[~A.shadow_mask(scene.shape, [poly], 0.0).astype(bool)])


@pytest.mark.parametrize("scale, shift, roll", [(1.08, (7.0, -4.0), 3.0), (0.92, (-11.0, 5.5), -2.5), (1.0, (0, 0), 0)])
def test_geometric_jitter_moves_label_points_with_the_pixels(scale, shift, roll):
    h, w = 157, 314
    points = np.array([[40.0, 30.0], [250.0, 120.0], [160.0, 80.0]])
    img = np.zeros((h, w, 3), np.uint8)
    for u, v in points:  # a soft dot centred on each (u, v)
        cv2.circle(img, (round(u * 16), round(v * 16)), 3 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    out, moved, m = A.geometric_jitter(img, scale, shift, roll, points)
    assert same_kind(out, img) and m.shape == (2, 3)
    g = out[..., 0].astype(float)
    for (u, v), (u2, v2) in zip(points, moved):
        win = g[int(v2) - 8:int(v2) + 9, int(u2) - 8:int(u2) + 9]
        ys, xs = np.mgrid[int(v2) - 8:int(v2) + 9, int(u2) - 8:int(u2) + 9]
        found = ((win * xs).sum() / win.sum(), (win * ys).sum() / win.sum())
        assert found == pytest.approx((u2, v2), abs=0.3)
    centre = ((w - 1) / 2, (h - 1) / 2)
    np.testing.assert_allclose(A.transform_points(m, [centre])[0], np.add(centre, shift), atol=1e-9)


# ------------------------------------------------------------------------ the Augmenter
def test_augmenter_is_deterministic_per_seed_and_keeps_shape(scene):
    aug = A.Augmenter("strong")
    pts = np.array([[100.0, 90.0]])
    a, pa = aug(scene, np.random.default_rng(7), pts)
    b, pb = aug(scene, np.random.default_rng(7), pts)
    c, _ = aug(scene, np.random.default_rng(8), pts)
    assert same_kind(a, scene)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)
    assert not np.array_equal(a, c)
    assert aug.sample(np.random.default_rng(7), scene.shape) == aug.sample(np.random.default_rng(7), scene.shape)


def test_augmenter_moves_points_like_its_own_geometry(scene):
    aug = A.Augmenter("strong")
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = aug.sample(rng, scene.shape)
        if p.geometric is not None:
            break
    s, dx, dy, roll = p.geometric
    pts = np.array([[30.0, 40.0], [300.0, 150.0]])
    _, moved = aug.apply(scene, p, pts)
    np.testing.assert_allclose(moved, A.transform_points(A.jitter_matrix(scene.shape, s, (dx, dy), roll), pts))


def test_presets(scene):
    out, pts = A.Augmenter("none")(scene, np.random.default_rng(0), [[1.0, 2.0]])
    np.testing.assert_array_equal(out, scene)
    np.testing.assert_array_equal(pts, [[1.0, 2.0]])
    with pytest.raises(ValueError, match="unknown augmentation preset"):
        A.Augmenter("medium")
    rng = np.random.default_rng(1)
    change = {name: np.mean([np.abs(A.Augmenter(name)(scene, rng)[0].astype(int) - scene).mean() for _ in range(30)])
              for name in ("light", "strong")}
    assert change["strong"] > 1.5 * change["light"] > 0


def test_strong_covers_the_measured_dusk_frames(scene):
    """Dusk drives: 0.35-0.45x as bright, with a warm cast (issue 10) or neutral (the campus sim).
    Measured on rendered frames, not on the parameters."""
    aug, rng = A.Augmenter("strong"), np.random.default_rng(2)
    small = cv2.resize(scene, (160, 80), interpolation=cv2.INTER_AREA)
    base_l, base = luma(small).mean(), means(small)
    dim = warm = 0
    for _ in range(200):
        out, _ = aug(small, rng)
        m = means(out)
        is_dim = 0.35 <= luma(out).mean() / base_l <= 0.45
        dim += is_dim
        warm += is_dim and (m[2] / m[0]) / (base[2] / base[0]) >= 1.25
    assert dim >= 30 and warm >= 12, (dim, warm)  # measured 20 % and 10 % of draws


def test_render_grid_writes_a_png(scene, tmp_path):
    rows = [(scene, A.Augmenter("light"), "light"), (scene, A.Augmenter("strong"), "strong")]
    path = A.render_grid(rows, np.random.default_rng(0), tmp_path / "g" / "grid.png", cols=3, tile_w=100)
    img = cv2.imread(str(path))
    assert img.shape == (2 * (50 + 4), 3 * (100 + 4), 3)
