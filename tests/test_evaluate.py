"""`tracenet evaluate` end to end: a real ONNX file (the tests' colour detector) on real drive logs
with truth.jsonl, through the CLI: tables in Markdown and JSON, the generalisation gap, the
pictures, and the one-line error for a drive without truth."""
import json
import subprocess
import sys

import cv2

from tests.model_factory import save_model, write_painted_drive

FRAMES = [{"straight": (314, 150)}, {"straight": (314, 150), "left": (100, 200)},
          {"right": (520, 200)}, {"left": (96, 208), "right": (512, 192)}]


def _drive(root, route):
    d = write_painted_drive(root, FRAMES * 2)
    with open(d / "meta.yaml", "a") as f:
        f.write(f"route: {route}\n")
    return d


def run(*args):
    return subprocess.run([sys.executable, "-m", "tracenet.cli", "evaluate", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_evaluate_writes_tables_gap_and_pictures(tmp_path):
    model = save_model(tmp_path / "m.onnx")
    fam, unf = _drive(tmp_path / "fam", "demo"), _drive(tmp_path / "unf", "test")
    # on the unfamiliar drive one frame loses its painted left patch, while its truth keeps the
    # left: one missed direction there, so the gap is not zero and its sign shows
    from tests.model_factory import paint_frame

    cv2.imwrite(str(unf / "images" / "000001.png"), paint_frame(314, 628, {"straight": (314, 150)}))
    r = run(model, fam, unf, "--out", tmp_path / "ev", "--quiet")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    f, u = res["familiar"]["complete"], res["unfamiliar"]["complete"]
    for t in (f, u):
        assert t["frames"] == 8
        assert t["u"] <= 0.5 and t["v"] <= 0.5     # painted patches start at the centre's cell
    assert f["direction_accuracy"] == 1.0 and f["image_accuracy"] == 1.0
    assert u["direction_accuracy"] < 1.0 and u["image_accuracy"] == 7 / 8
    gap = res["generalisation_gap"]["direction_accuracy"]
    assert gap > 0 and abs(gap - (f["direction_accuracy"] - u["direction_accuracy"])) < 1e-9
    assert "familiar" in (tmp_path / "ev" / "evaluation.md").read_text()
    pictures = sorted((tmp_path / "ev").glob("familiar-*.png"))
    assert pictures
    img = cv2.imread(str(pictures[0]))
    h, w = 314, 628
    assert img.shape == (2 * h, 2 * w, 3)
    canvas = img[:h, :w]
    # the truth and prediction headers sit on two lines (they once overwrote each other)
    white = (canvas.min(axis=2) > 200)
    assert white[4:20, 6:60].sum() > 20 and white[22:38, 6:60].sum() > 20


def test_evaluate_refuses_a_drive_without_truth(tmp_path):
    model = save_model(tmp_path / "m.onnx")
    d = _drive(tmp_path / "d", "demo")
    (d / "truth.jsonl").unlink()
    r = run(model, d, "--out", tmp_path / "ev")
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "no truth.jsonl" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "ev" / "evaluation.json").exists()


def test_evaluate_refuses_frames_of_another_size_than_the_onnx_input(tmp_path):
    """An ONNX file takes one size; its decoded u, v are in that size's pixels and truth's in the
    frame's, so scoring a 1256x628 drive with a 628x314 file would compare the two (it once
    did, after stretching the frames): one line naming the drive, both sizes and what to do."""
    model = save_model(tmp_path / "m.onnx")
    d = write_painted_drive(tmp_path / "big", [{"straight": (628, 300)}] * 2, width=1256, height=628)
    r = run(model, d, "--out", tmp_path / "ev")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith(f"error: {d}: 1256x628 frames, and ") and "takes 628x314" in r.stderr
    assert "--input-size 628x1256" in r.stderr


def test_pictures_are_spread_over_the_frames_scored(tmp_path):
    """With --every N the pictures are chosen among the scored frames (choosing among all frames
    and keeping the scored ones gave 2 of a possible 4 here)."""
    from train.evaluate import evaluate

    model = save_model(tmp_path / "m.onnx")
    root = write_painted_drive(tmp_path / "d", FRAMES * 2 + FRAMES[:2])   # 10 frames, scored: 0 3 6 9
    with open(root / "meta.yaml", "a") as f:
        f.write("route: demo\n")
    evaluate(model, [root], tmp_path / "ev", every=3, pictures=5, progress=False)
    assert len(list((tmp_path / "ev").glob("familiar-*.png"))) == 4


def test_temporal_scores_what_the_runtime_filter_passes(tmp_path):
    """--temporal feeds the daemon's own k-of-n filter every frame in order: an isolated miss is
    voted back, and the first k-1 frames after start are not yet trusted (the robot's own
    warm-up), so both show in the filtered table and not in the per-frame one."""
    from tests.model_factory import paint_frame

    model = save_model(tmp_path / "m.onnx")
    both = {"straight": (314, 150), "left": (100, 200)}
    d = write_painted_drive(tmp_path / "d", [both] * 12)
    with open(d / "meta.yaml", "a") as f:
        f.write("route: demo\n")
    cv2.imwrite(str(d / "images" / "000006.png"), paint_frame(314, 628, {"straight": (314, 150)}))
    conf = tmp_path / "runtime.toml"
    conf.write_text("[filter]\nk = 2\nn = 3\nreset_after_ms = 1000.0\n")
    r = run(model, d, "--out", tmp_path / "ev", "--quiet", "--temporal", "--runtime-config", conf)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "ev" / "evaluation.json").read_text())["familiar"]
    raw, filtered = res["complete"], res["complete_filtered"]
    assert filtered["filter"]["k"] == 2 and filtered["frames"] == raw["frames"] == 12
    # per frame: left missed on frame 6 only
    assert raw["classes"]["left"]["recall"] == 11 / 12 and raw["classes"]["straight"]["recall"] == 1.0
    # filtered: frame 6 voted back (2 of frames 4-6), frame 0 one vote short for both classes
    assert filtered["classes"]["left"]["recall"] == 11 / 12 and filtered["classes"]["straight"]["recall"] == 11 / 12
    assert "2-of-3 filter" in r.stdout
    # --every 2 still infers every frame for the filter, and scores frames 0, 2, ... 10
    r = run(model, d, "--out", tmp_path / "ev2", "--quiet", "--temporal", "--runtime-config", conf, "--every", "2")
    res = json.loads((tmp_path / "ev2" / "evaluation.json").read_text())["familiar"]
    assert res["complete_filtered"]["frames"] == res["complete"]["frames"] == 6
    assert res["complete_filtered"]["classes"]["left"]["recall"] == 5 / 6    # frame 0; frame 6 voted back
    assert res["complete"]["classes"]["left"]["recall"] == 5 / 6             # frame 6
    assert res["complete_filtered"]["classes"]["straight"]["recall"] == 5 / 6
    # a filter valid for a 30 fps camera clears its history at every gap of this 25 fps drive
    conf.write_text("[camera]\nfps = 30.0\n[filter]\nreset_after_ms = 35.0\n")
    r = run(model, d, "--out", tmp_path / "ev3", "--quiet", "--temporal", "--runtime-config", conf)
    assert r.returncode == 1 and "reset_after_ms = 35 clears its history at every gap" in r.stderr
