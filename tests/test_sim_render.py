"""The renderer obeys camera.yaml's pinhole model: known world points land where it says."""
import math

import cv2
import numpy as np
import pytest

from runtime.camera import Camera, quat_to_matrix, yaw_to_quat
from train.sim.appearance import lighting_for_drive
from train.sim.campus import default_camera
from train.sim.ground import build_ground
from train.sim.handbuilt import world_from_graph
from train.sim.render import Renderer
from train.sim.world import Box

MAGENTA = np.array([1.0, 0.0, 1.0], np.float32)   # BGR: no such colour anywhere else in the world


def clean_light():
    light = lighting_for_drive("overcast", np.random.default_rng(0))
    light.update(noise=0.0, exposure=1.0, tint=(1.0, 1.0, 1.0))
    return light


def blobs(img):
    b, g, r = (img[..., k].astype(int) for k in range(3))
    mask = ((b - g > 80) & (r - g > 80)).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask)
    return [(cents[k], stats[k, cv2.CC_STAT_AREA]) for k in range(1, n)]


def magenta_centroid(img, p, half):
    """Centroid of magenta-ness in a window around p (None if there is none)."""
    u0, v0 = int(round(p[0])) - half, int(round(p[1])) - half
    win = img[max(v0, 0):v0 + 2 * half + 1, max(u0, 0):u0 + 2 * half + 1].astype(float)
    w = np.clip((win[..., 0] + win[..., 2]) / 2 - win[..., 1] - 12, 0, None)
    if w.sum() < 10:
        return None
    vv, uu = np.mgrid[0:win.shape[0], 0:win.shape[1]]
    return np.array([(uu * w).sum() / w.sum() + max(u0, 0), (vv * w).sum() / w.sum() + max(v0, 0)])


def radius(m):
    return 0.05 + 0.02 * m[0]


def paint_disc(ground, xy, radius):
    """Paint a magenta disc into the ground raster; returns the world point at its centroid (the
    raster's pixels quantise a small disc, so this, not xy, is the known world point)."""
    c = ground.px(xy)
    cv2.circle(ground.albedo, (int(round(c[0] * 16)), int(round(c[1] * 16))), int(radius / ground.res * 16),
               MAGENTA.tolist(), -1, lineType=cv2.LINE_AA, shift=4)
    h = int(radius / ground.res) + 3
    j0, i0 = int(c[0]) - h, int(c[1]) - h
    sub = ground.albedo[i0:i0 + 2 * h + 1, j0:j0 + 2 * h + 1]
    w = np.clip(sub[..., 0] + sub[..., 2] - 2 * sub[..., 1] - 0.3, 0, None)
    ii, jj = np.mgrid[0:2 * h + 1, 0:2 * h + 1]
    return (ground.x0 + ground.res * ((jj * w).sum() / w.sum() + j0),
            ground.y0 + ground.res * ((ii * w).sum() / w.sum() + i0))


@pytest.mark.parametrize("camera", [
    default_camera(),
    Camera(400, 300, np.array([[260.0, 0, 203.0], [0, 250.0, 140.0], [0, 0, 1]]), np.zeros(5),
           [0.5, 0.1, 1.0], [0.02, 0.2, -0.05]),
], ids=["default", "odd-intrinsics-and-mounting"])
def test_ground_points_land_within_2px(camera):
    world = world_from_graph({0: (0, 0), 1: (100, 0)}, [(0, 1, 8.0)])
    ground = build_ground(world)
    nominal = [(4.0, -2.5), (5.0, 3.5), (7.0, -0.5), (9.0, -3.5), (10.0, -2.5), (11.0, 3.5), (15.0, 1.0)]
    # small enough that perspective does not move the centroid, big enough to see
    markers = [paint_disc(ground, m, radius(m)) for m in nominal]
    pose_xy, yaw = np.array([-1.5, 0.3]), 0.05
    r = Renderer(world, ground, camera, clean_light(), seed=0)
    img = r.render(pose_xy, yaw, 0)
    uv, ok = camera.project_world(np.column_stack([markers, np.zeros(len(markers))]),
                                  np.r_[pose_xy, 0.0], yaw_to_quat(yaw))
    assert ok.all()
    # a window around each marker, as big as the disc looks from here
    depth = camera.base_to_optical((np.column_stack([markers, np.zeros(len(markers))])
                                    - np.r_[pose_xy, 0.0]) @ quat_to_matrix(yaw_to_quat(yaw)))[:, 2]
    half = [int(4 + 1.5 * camera.K[0, 0] * radius(m) / z) for m, z in zip(markers, depth)]
    for i in range(len(uv)):
        for j in range(i + 1, len(uv)):
            assert np.abs(uv[i] - uv[j]).max() > half[i] + half[j], "the test's markers must be apart"
    far = np.ones(img.shape[:2], bool)
    for p, h in zip(uv, half):
        far[max(int(p[1]) - h, 0):int(p[1]) + h + 1, max(int(p[0]) - h, 0):int(p[0]) + h + 1] = False
    b, g, r = (img[..., k].astype(int) for k in range(3))
    assert not np.any(far & (b - g > 60) & (r - g > 60)), "nothing but the markers is magenta"
    for p, inside, h in zip(uv, ok, half):
        if not inside:
            continue
        c = magenta_centroid(img, p, h)
        assert c is not None, f"marker projected at {p} not found in the image"
        assert np.linalg.norm(c - p) < 2.0, f"marker projected at {p} seen at {c}"


def test_box_corners_land_within_2px():
    """A vertical magenta panel: its image blob's centroid matches its projected outline's."""
    camera = default_camera()
    panel = Box("wall", 14.0, 3.0, 0.0, 0.1, 2.0, 0.0, 2.5, (255, 0, 255))
    world = world_from_graph({0: (0, 0), 1: (100, 0)}, [(0, 1, 8.0)], boxes=[panel])
    ground = build_ground(world)
    light = clean_light()
    light.update(ambient=(1.0, 1.0, 1.0), sun=0.0)
    r = Renderer(world, ground, camera, light, seed=0)
    pose_xy, yaw = np.array([0.0, 0.0]), 0.0
    img = r.render(pose_xy, yaw, 0)
    # the panel face that looks at the camera: x = 13.95, y from 2 to 4, z from 0 to 2.5
    face = np.array([[13.95, 2.0, 0.0], [13.95, 4.0, 0.0], [13.95, 4.0, 2.5], [13.95, 2.0, 2.5]])
    uv, ok = camera.project_world(face, np.zeros(3), yaw_to_quat(0.0))
    assert ok.all()
    m = cv2.moments(uv.astype(np.float32))
    centroid = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    found = blobs(img)
    assert len(found) == 1
    assert np.linalg.norm(found[0][0] - centroid) < 2.0
    # and the outline: the blob's bounding box matches the projected corners
    b, g, rr = (img[..., k].astype(int) for k in range(3))
    ys, xs = np.nonzero((b - g > 80) & (rr - g > 80))
    assert abs(xs.min() - uv[:, 0].min()) < 2.0 and abs(xs.max() - uv[:, 0].max()) < 2.0
    assert abs(ys.min() - uv[:, 1].min()) < 2.0 and abs(ys.max() - uv[:, 1].max()) < 2.0


def test_frames_have_the_camera_size_and_vary_with_pose():
    camera = default_camera()
    world = world_from_graph({0: (0, 0), 1: (100, 0)}, [(0, 1, 6.0)])
    r = Renderer(world, build_ground(world), camera, lighting_for_drive("day", np.random.default_rng(1)), seed=3)
    a = r.render(np.array([10.0, 0.0]), 0.0, 0)
    b = r.render(np.array([10.0, 0.0]), 0.0, 0)
    c = r.render(np.array([10.0, 0.0]), math.radians(20), 0)
    assert a.shape == (camera.height, camera.width, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b), "same pose and frame index: the same image"
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 5


def test_every_lighting_preset_renders_and_dusk_is_darker():
    from train.sim.appearance import PRESETS

    camera = default_camera()
    car = Box("car", 12.0, -2.0, 0.0, 4.2, 1.8, 0.0, 1.5, (40, 40, 160))
    house = Box("building", 25.0, 14.0, 0.0, 16.0, 10.0, 0.0, 9.0, (90, 110, 170))
    world = world_from_graph({0: (0, 0), 1: (100, 0)}, [(0, 1, 7.0)], boxes=[car, house])
    ground = build_ground(world)
    means = {}
    for name in PRESETS:
        r = Renderer(world, ground, camera, lighting_for_drive(name, np.random.default_rng(4)), seed=1)
        img = r.render(np.array([2.0, 0.0]), 0.1, 5)
        assert img.shape == (camera.height, camera.width, 3)
        means[name] = float(img.mean())
    assert means["dusk"] < 0.7 * means["day"]
    assert min(means.values()) > 20 and max(means.values()) < 235
