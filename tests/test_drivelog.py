"""Drive-log round trip, pose interpolation and every validation error (with `tracenet check`)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from runtime.camera import Camera, quat_to_yaw, yaw_to_quat
from runtime.drivelog import Poses, read_camera, read_drive, read_truth, slerp, write_drive
from runtime.errors import DriveLogError
from tests.drive_factory import make_drive


def check(*args):
    return subprocess.run([sys.executable, "-m", "tracenet.cli", "check", *map(str, args)],
                          capture_output=True, text=True)


def test_round_trip(tmp_path):
    root = make_drive(tmp_path / "d", truth=True)
    d = read_drive(root, check_images=True)
    assert len(d) == 5 and len(d.poses) == 12
    assert d.camera.width == 64 and d.truth[0]["action"] == "straight"
    again = tmp_path / "again"
    from runtime.drivelog import write_drive
    write_drive(again, d.camera, d.poses, d.frame_times, d.frame_paths, d.truth, d.meta)
    for name in ("camera.yaml", "poses.txt", "images.txt", "truth.jsonl"):
        assert (again / name).read_text() == (root / name).read_text()


def test_interpolation_linear_and_slerp():
    poses = Poses(np.array([0.0, 1.0]), np.array([[0, 0, 0], [2.0, 4.0, 0]]), yaw_to_quat(np.array([0.0, np.pi / 2])))
    p, q, valid = poses.interpolate([0.25, 0.5, 1.5])
    assert valid.tolist() == [True, True, False]
    np.testing.assert_allclose(p[1], [1.0, 2.0, 0.0])
    np.testing.assert_allclose(quat_to_yaw(q[:2]), [np.pi / 8, np.pi / 4], atol=1e-9)
    assert np.isnan(p[2]).all()


def test_slerp_takes_short_way():
    q0 = yaw_to_quat(np.array([0.1]))
    q1 = -yaw_to_quat(np.array([0.3]))  # same rotation, opposite sign
    np.testing.assert_allclose(quat_to_yaw(slerp(q0, q1, np.array([0.5]))), [0.2], atol=1e-9)


def test_check_prints_summary(tmp_path):
    make_drive(tmp_path / "d")
    r = check(tmp_path / "d")
    assert r.returncode == 0, r.stderr
    header, row = r.stdout.splitlines()[:2]
    assert header.split()[:2] == ["drive", "frames"]
    cells = row.split()
    assert cells[0].endswith("/d") and cells[1] == "5" and cells[2] == "5" and cells[-1] == "no"  # (a long path is cut from the left) 5 frames, no truth


def test_free_form_meta_and_a_bare_distortion_list_are_read(tmp_path):
    """meta.yaml is the spec's "free-form description": a line of text is a description, not a
    crash later in `drive.name`; a bare list of 5 numbers is the distortion hand-written yaml has."""
    import yaml
    root = make_drive(tmp_path / "d", truth=True)
    (root / "meta.yaml").write_text("demo drive, sunny\n")
    d = read_drive(root)
    assert d.meta == {"description": "demo drive, sunny"} and d.name == "d"
    (root / "meta.yaml").write_text("- a\n- b\n")
    assert read_drive(root).name == "d"
    cam = yaml.safe_load((root / "camera.yaml").read_text())
    cam["distortion_coefficients"] = [0.1, 0.0, 0.0, 0.0, 0.0]
    (root / "camera.yaml").write_text(yaml.safe_dump(cam))
    assert read_drive(root).camera.dist.tolist() == [0.1, 0.0, 0.0, 0.0, 0.0]
    assert check(root).returncode == 0


def _corrupt_line(path, lineno, text):
    lines = path.read_text().splitlines()
    lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _repath_line(root, lineno, rel):
    t = (root / "images.txt").read_text().splitlines()[lineno - 1].split()[0]
    _corrupt_line(root / "images.txt", lineno, f"{t} {rel}")


CASES = {
    "missing poses": (lambda r: (r / "poses.txt").unlink(), "poses.txt: missing file"),
    "duplicate timestamp": (lambda r: _corrupt_line(r / "poses.txt", 3, (r / "poses.txt").read_text().splitlines()[1]),
                            "poses.txt:3: duplicate timestamp"),
    "non-increasing": (lambda r: _corrupt_line(r / "images.txt", 3, "0.0 images/000001.png"),
                       "images.txt:3: non-increasing timestamp"),
    "nan": (lambda r: _corrupt_line(r / "poses.txt", 4, "0.5 nan 0 0 0 0 0 1"), "poses.txt:4: NaN or infinite"),
    "inf": (lambda r: _corrupt_line(r / "poses.txt", 4, "0.5 inf 0 0 0 0 0 1"), "poses.txt:4: NaN or infinite"),
    "non-unit quaternion": (lambda r: _corrupt_line(r / "poses.txt", 2, "0.0 0 0 0 0 0 0.5 0.5"),
                            "poses.txt:2: quaternion is not unit"),
    "image missing": (lambda r: (r / "images" / "000002.png").unlink(), "images.txt:4: image 'images/000002.png' does not exist"),
    "image undecodable": (lambda r: (r / "images" / "000001.png").write_bytes(b"not a png"),
                          "images.txt:3: image 'images/000001.png' does not decode"),
    "image size": (lambda r: _resize_image(r / "images" / "000000.png"), "is 32x32, camera.yaml says 64x32"),
    "image grey": (lambda r: _rewrite_image(r / "images" / "000001.png", np.zeros((32, 64), np.uint8)),
                   "images.txt:3: image 'images/000001.png' has 1 channel(s) of uint8; the format is 8-bit, 3 channels"),
    "image 16-bit": (lambda r: _rewrite_image(r / "images" / "000002.png", np.zeros((32, 64, 3), np.uint16)),
                     "images.txt:4: image 'images/000002.png' has 3 channel(s) of uint16"),
    "distortion null": (lambda r: _edit_yaml(r, "distortion_coefficients", "null"),
                        "camera.yaml: distortion_coefficients must be {data: [k1, k2, p1, p2, k3]} or a list"),
    "yaml key missing": (lambda r: _edit_yaml(r, "image_width"), "camera.yaml: missing key 'image_width'"),
    "yaml malformed": (lambda r: (r / "camera.yaml").write_text("image_width: [1,\n"), "camera.yaml"),
    "yaml bad list": (lambda r: _edit_yaml(r, "extrinsics", {"translation": [1, 2], "rpy": [0, 0, 0]}),
                      "'extrinsics.translation' must be a list of 3 numbers"),
    "truth length": (lambda r: (r / "truth.jsonl").write_text('{"affordances": []}\n'), "truth.jsonl: 1 lines, but"),
    "truth json": (lambda r: _corrupt_line(r / "truth.jsonl", 2, "{oops"), "truth.jsonl:2: invalid JSON"),
    "truth not a list": (lambda r: _corrupt_line(r / "truth.jsonl", 2, '{"affordances": "straight"}'),
                         "truth.jsonl:2: each line needs an 'affordances' list"),
    "truth no direction": (lambda r: _corrupt_line(r / "truth.jsonl", 2, '{"affordances": [{"visible": true}]}'),
                           "truth.jsonl:2: affordances[0] needs a 'direction' name"),
    "truth visible without u": (lambda r: _corrupt_line(r / "truth.jsonl", 3, json.dumps(
        {"affordances": [{"direction": "left", "visible": False}, {"direction": "straight", "visible": True,
                                                                    "v": 1.0, "distance_m": 15.0}]})),
        "truth.jsonl:3: affordances[1] (straight): a visible entry needs a finite 'u', got None"),
    "truth nan": (lambda r: _corrupt_line(r / "truth.jsonl", 2, '{"affordances": [{"direction": "left", '
                                                                 '"visible": true, "u": NaN, "v": 1, "distance_m": 2}]}'),
                  "truth.jsonl:2: affordances[0] (left): a visible entry needs a finite 'u', got nan"),
    "truth twice": (lambda r: _corrupt_line(r / "truth.jsonl", 2, '{"affordances": [{"direction": "left", '
                                                                  '"visible": false}, {"direction": "left", '
                                                                  '"visible": true, "u": 1, "v": 1, "distance_m": 2}]}'),
                    "truth.jsonl:2: direction 'left' is listed 2 times"),
    "truth order": (lambda r: _corrupt_line(r / "truth.jsonl", 4, '{"image": "images/000001.png", "affordances": []}'),
                    "truth.jsonl:4: 'image' is 'images/000001.png', but frame 3 of images.txt is 'images/000003.png'"),
    "truth t of another frame": (lambda r: _corrupt_line(r / "truth.jsonl", 3, '{"t": 9.5, "affordances": []}'),
                                 "truth.jsonl:3: 't' is 9.5, but frame 2 of images.txt is at "),
    "truth t not a number": (lambda r: _corrupt_line(r / "truth.jsonl", 2, '{"t": "0.1", "affordances": []}'),
                             "truth.jsonl:2: 't' must be a number of seconds, got '0.1'"),
    "too few fields": (lambda r: _corrupt_line(r / "poses.txt", 5, "0.5 1 2 3"), "poses.txt:5: expected 8 fields"),
    "image path absolute": (lambda r: _repath_line(r, 3, str(r / "images" / "000001.png")),
                            "/images/000001.png' must be relative to the drive folder, inside it"),
    "image path outside": (lambda r: _repath_line(r, 3, "../d/images/000001.png"),
                           "images.txt:3: image path '../d/images/000001.png' must be relative"),
    "meta yaml malformed": (lambda r: (r / "meta.yaml").write_text("name: x\nnote: [1,\n"),
                            "meta.yaml:3: invalid YAML: expected the node content"),
    "yaml K a boolean": (lambda r: _edit_yaml(r, "camera_matrix", {"rows": 3, "cols": 3,
                                                                   "data": [64, 0, 32, 0, 64, 16, 0, 0, True]}),
                         "key 'camera_matrix.data' must be a list of 9 numbers"),
    "yaml width a boolean": (lambda r: _edit_yaml(r, "image_width", True),
                             "camera.yaml: key 'image_width' is malformed (expected int)"),
}


def _resize_image(path):
    import cv2
    cv2.imwrite(str(path), np.zeros((32, 32, 3), np.uint8))


def _rewrite_image(path, img):
    import cv2
    cv2.imwrite(str(path), img)


def _edit_yaml(root, key, value=None):
    import yaml
    d = yaml.safe_load((root / "camera.yaml").read_text())
    if value is None:
        del d[key]
    else:
        d[key] = None if value == "null" else value
    (root / "camera.yaml").write_text(yaml.safe_dump(d))


@pytest.mark.parametrize("case", sorted(CASES))
def test_validation_errors(tmp_path, case):
    root = make_drive(tmp_path / "d", truth=True)
    corrupt, expected = CASES[case]
    corrupt(root)
    with pytest.raises(DriveLogError) as e:
        read_drive(root, check_images=True)
    assert expected in str(e.value)
    r = check(root)
    assert r.returncode == 1
    assert r.stderr.startswith("error: ") and expected in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


# DriveLog.image returns the frame read_drive(check_images=True) checked, EXIF or not (review fix)
def test_exif_orientation_does_not_rotate_a_checked_frame(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    root = tmp_path / "drive"
    (root / "images").mkdir(parents=True)
    yy, xx = np.mgrid[0:20, 0:40]  # 40 wide, 20 high: a smooth gradient that JPEG keeps
    pixels = np.stack([xx * 6, yy * 12, 255 - xx * 6], axis=2).astype(np.uint8)
    exif = Image.Exif()
    exif[0x0112] = 6  # Orientation: "rotate 90 degrees clockwise to display"
    Image.fromarray(pixels).save(root / "images/000000.jpg", exif=exif.tobytes(), quality=95)
    cam = Camera(40, 20, [[20, 0, 20], [0, 20, 10], [0, 0, 1]])
    write_drive(root, cam, Poses(np.array([0.0, 1.0]), np.zeros((2, 3)), yaw_to_quat(np.zeros(2))),
                [0.5], ["images/000000.jpg"])
    drive = read_drive(root, check_images=True)
    img = drive.image(0)
    assert img.shape == (20, 40, 3)
    assert np.abs(img[:, :, ::-1].astype(int) - pixels).mean() < 8  # the stored pixels, not rotated


# camera.yaml's camera_matrix must have the spec's layout, row-major K (review fix)
CAMERA_YAML = """image_width: 628
image_height: 314
camera_matrix: {{rows: 3, cols: 3, data: {k}}}
distortion_model: plumb_bob
distortion_coefficients: {{rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}}
extrinsics: {{translation: [0.3, 0.0, 1.2], rpy: [0.0, 0.12, 0.0]}}
"""


@pytest.mark.parametrize("k", ["[320, 0, 0, 0, 320, 0, 313.5, 156.5, 1]",   # transposed (MATLAB)
                               "[640, 0, 627, 0, 640, 313, 0, 0, 2]",         # homogeneous scale
                               "[320, 0, 313.5, 5, 320, 156.5, 0, 0, 1]"])    # K[1][0] != 0
def test_a_camera_matrix_not_laid_out_as_k_is_refused(tmp_path, k):
    p = tmp_path / "camera.yaml"
    p.write_text(CAMERA_YAML.format(k=k))
    with pytest.raises(DriveLogError, match="row-major"):
        read_camera(p)


def test_a_row_major_k_with_skew_is_read(tmp_path):
    p = tmp_path / "camera.yaml"
    p.write_text(CAMERA_YAML.format(k="[320, 0.5, 313.5, 0, 320, 156.5, 0, 0, 1]"))
    cam = read_camera(p)
    assert cam.K[0, 2] == 313.5 and cam.K[1, 2] == 156.5 and cam.K[0, 1] == 0.5


# truth.jsonl's direction and action names are the spec's (review fix)
def _truth_row(action="left", direction="left"):
    return {"t": 0.0, "image": "images/0.png", "action": action,
            "affordances": [{"direction": direction, "visible": True, "u": 1.0, "v": 2.0, "distance_m": 3.0}]}


@pytest.mark.parametrize("row,what", [(_truth_row(direction="Left"), "direction 'Left'"),
                                      (_truth_row(direction="u-turn"), "direction 'u-turn'"),
                                      (_truth_row(action="Left"), "'action'")])
def test_unknown_direction_names_are_refused(tmp_path, row, what):
    p = tmp_path / "truth.jsonl"
    p.write_text(json.dumps(row) + "\n")
    with pytest.raises(DriveLogError, match=what):
        read_truth(p, 1)


def test_spec_names_and_a_missing_action_are_read(tmp_path):
    p = tmp_path / "truth.jsonl"
    rows = [_truth_row(), _truth_row("straight", "straight"), {"affordances": []}]
    p.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert len(read_truth(p, 3)) == 3
