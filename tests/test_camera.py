"""The pinhole + plumb-bob camera model (runtime/camera.py) that labels and overlays project through."""
import numpy as np

from runtime.camera import Camera

# KITTI's left colour camera (calib_cam_to_cam.txt, 2011_09_26: K_02, D_02)
K_02 = np.array([[959.791, 0.0, 696.0217], [0.0, 956.9251, 224.1806], [0.0, 0.0, 1.0]])
D_02 = [-0.3691481, 0.1968681, 0.001353473, 0.0005677587, -0.06770705]


def ground_points_at(bearings_deg, distance=10.0):
    """Points on the ground, `distance` metres from the base, at these bearings (right negative)."""
    a = np.radians(bearings_deg)
    return np.stack([distance * np.cos(a), distance * np.sin(a), np.zeros_like(a)], axis=1)


def test_points_beyond_the_distortion_model_do_not_fold_into_the_image():
    cam = Camera(1392, 512, K_02, D_02)
    # the distorted radius peaks about 50 degrees off-axis; the image's side edge is at ~43
    assert 49.0 < np.degrees(np.arctan(cam.max_undistorted_radius())) < 52.0
    bearings = np.array([-20.0, -40.0, -55.0, -58.0, 20.0, 40.0, 55.0, 58.0])
    uv, valid = cam.project_base(ground_points_at(bearings))
    assert valid.tolist() == [True, True, False, False, True, True, False, False]
    # what the polynomial alone gives for them: inside the image, on the wrong side of where they are
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    assert inside[[2, 3]].any() or inside[[6, 7]].any()


def test_an_undistorted_camera_has_no_bound():
    cam = Camera(628, 314, [[320, 0, 313.5], [0, 320, 156.5], [0, 0, 1]])
    assert cam.max_undistorted_radius() == float("inf")
    uv, valid = cam.project_base(ground_points_at(np.array([0.0, 30.0, -30.0, 60.0])))
    assert valid.tolist() == [True, True, True, False]  # 60 degrees is outside the 89-degree view


def test_the_image_spans_half_a_pixel_past_the_outer_pixel_centres():
    """Pixel centres at integers: (-0.5, W - 0.5) is the image, so a point and its mirror (the
    camera looks straight ahead, principal point at (W - 1) / 2) are both in or both out, and
    every point in rounds to a pixel of the image."""
    w, h = 628, 314
    cam = Camera(w, h, [[320, 0, (w - 1) / 2], [0, 320, (h - 1) / 2], [0, 0, 1]], rpy=[0.0, 0.12, 0.0])
    for u, inside in [(-0.3, True), (-0.6, False), (w - 0.7, True), (w - 0.4, False)]:
        ray = cam.pixel_rays_base(np.array([[u, 250.0]]))[0]
        pt = cam.translation + 8.0 * ray
        mirrored = pt * np.array([1.0, -1.0, 1.0])
        (pu, _), = cam.project_base(pt[None])[0]
        (mu, _), = cam.project_base(mirrored[None])[0]
        assert abs(pu - u) < 1e-6 and abs(mu - (w - 1 - u)) < 1e-6
        assert cam.project_base(pt[None])[1][0] == inside == cam.project_base(mirrored[None])[1][0], u
        if inside:
            assert 0 <= round(pu) <= w - 1
    for v, inside in [(-0.3, True), (-0.6, False), (h - 0.7, True), (h - 0.4, False)]:
        ray = cam.pixel_rays_base(np.array([[300.0, v]]))[0]
        assert cam.project_base((cam.translation + 30.0 * ray)[None])[1][0] == inside, v
