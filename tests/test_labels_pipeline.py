"""`tracenet label` end to end on scripted drive logs (blank frames, truth from the centre line)."""
import json

import numpy as np
import pytest

from runtime.drivelog import Poses, read_drive, write_drive
from tracenet.cli import main
from train.labels import scripted as S
from train.labels.labelset import read_labels

SWEEPS = ["--sweeps", "60"]


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    rng = np.random.default_rng(0)
    route = S.build_route()
    paths = []
    for i in range(3):
        paths.append(S.write_scripted_drive(root / f"demo_{i}", S.drive(route, rng, stops=[50.0] if i == 0 else ())))
    paths.append(S.write_scripted_drive(root / "back_0", S.drive(route.reversed(), rng)))
    return root, [str(p) for p in paths]


def run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_label_end_to_end(drives, tmp_path, capsys):
    _, paths = drives
    out = tmp_path / "labels"
    rc, text, err = run(["label", *paths, "--out", str(out), *SWEEPS, "--seed", "3"], capsys)
    assert rc == 0, err
    assert "HDP-HMM" in text and "label quality vs truth" in text and "sweeps/s" in text
    index = json.loads((out / "labels-index.json").read_text())
    assert index["seed"] == 3 and index["params"]["max_distance"] == 15.0
    assert index["params"]["hmm"]["sweeps"] == 60 and index["params"]["features"]["feature"] == "angular_speed"
    from train.labels.labelset import input_hashes

    assert [e["inputs"] for e in index["drives"]] == [input_hashes(read_drive(p).root) for p in paths]
    got = read_labels(out / "labels-index.json")
    assert [g[0] for g in got] == [str(read_drive(p).root.resolve()) for p in paths]
    report = json.loads((out / "labels-report.json").read_text())
    q = report["quality"]["all"]
    assert q["agreement"] >= 0.97 and q["within_cell"] >= 0.9 and q["labelled_of_labelable"] >= 0.9
    for (drive, labels), entry in zip(got, index["drives"]):
        d = read_drive(drive)
        assert entry["frames"] == len(d) and entry["labelled"] == len(labels) > 0.8 * len(d)
        assert {lab["direction"] for lab in labels} == {"straight", "left", "right"}
        for lab in labels[::50]:
            assert lab["image"] == d.frame_paths[lab["frame"]] and lab["t"] == pytest.approx(d.frame_times[lab["frame"]])
            assert 0 <= lab["u"] < d.camera.width and 0 <= lab["v"] < d.camera.height
    assert (out / "route-classes.png").stat().st_size > 10000
    overlays = sorted((out / "overlays").glob("*.png"))
    assert 3 <= len(overlays) <= 6 and {p.stem.split("_")[-1] for p in overlays} == {"straight", "left", "right"}
    # the reversed drive: the first route's left turn is a right turn the other way
    states = {s["class"] for s in report["states"]}
    assert {"straight", "left", "right"} <= states


def test_same_seed_same_labels(drives, tmp_path, capsys):
    _, paths = drives
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert run(["label", *paths[:2], "--out", str(out), *SWEEPS, "--no-figures", "--quiet"], capsys)[0] == 0
    assert (a / "demo_0" / "labels.jsonl").read_bytes() == (b / "demo_0" / "labels.jsonl").read_bytes()
    assert not (a / "route-classes.png").exists()


def test_one_drive_only_works_and_says_so(drives, tmp_path, capsys):
    _, paths = drives
    rc, text, _ = run(["label", paths[1], "--out", str(tmp_path / "one"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and "only one drive" in text
    (drive, labels), = read_labels(tmp_path / "one")
    assert len(labels) > 0.8 * len(read_drive(drive))


def _tiny_drive(root, src, n):
    """The first n poses of a drive (and its frames in that span) as a drive log."""
    d = read_drive(src)
    poses = Poses(d.poses.t[:n], d.poses.p[:n], d.poses.q[:n])
    keep = d.frame_times <= poses.t[-1]
    if not keep.any():
        keep[0] = True
    (root / "images").mkdir(parents=True)
    for rel in np.array(d.frame_paths)[keep]:
        (root / rel).write_bytes((d.root / rel).read_bytes())
    write_drive(root, d.camera, poses, d.frame_times[keep], list(np.array(d.frame_paths)[keep]))
    return str(root)


def test_a_ten_pose_drive_is_skipped_with_a_warning(drives, tmp_path, capsys):
    _, paths = drives
    tiny = _tiny_drive(tmp_path / "tiny", paths[0], 10)
    rc, text, _ = run(["label", paths[1], tiny, "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and "tiny: no piece of at least 2.0 m" in text
    index = json.loads((tmp_path / "o" / "labels-index.json").read_text())
    assert index["drives"][1]["labelled"] == 0 and index["drives"][1]["frames"] >= 1


def test_only_too_short_drives_is_an_error(drives, tmp_path, capsys):
    _, paths = drives
    tiny = _tiny_drive(tmp_path / "tiny", paths[0], 10)
    rc, _, err = run(["label", tiny, "--out", str(tmp_path / "o")], capsys)
    assert rc == 1 and "error: no drive has a usable track" in err
    assert not (tmp_path / "o" / "labels-index.json").exists()


def test_a_gap_splits_the_drive_and_is_not_labelled_across(drives, tmp_path, capsys):
    _, paths = drives
    d = read_drive(paths[2])
    gap = (d.poses.t > d.poses.t[0] + 40) & (d.poses.t < d.poses.t[0] + 46)
    root = tmp_path / "gappy"
    (root / "images").mkdir(parents=True)
    for rel in d.frame_paths:
        (root / rel).write_bytes((d.root / rel).read_bytes())
    write_drive(root, d.camera, Poses(d.poses.t[~gap], d.poses.p[~gap], d.poses.q[~gap]), d.frame_times,
                d.frame_paths, truth=d.truth)
    rc, text, _ = run(["label", paths[0], paths[1], str(root), "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and "gappy: pose gap" in text
    (_, labels), = [g for g in read_labels(tmp_path / "o") if g[0].endswith("gappy")]
    t_gap0, t_gap1 = d.poses.t[gap][0], d.poses.t[gap][-1]
    assert not [lab for lab in labels if t_gap0 <= lab["t"] <= t_gap1]
    report = json.loads((tmp_path / "o" / "labels-report.json").read_text())
    gappy = [r for r in report["drives"] if r["name"] == "gappy"][0]
    assert gappy["reasons"]["in a break"] >= 25  # 6 s at 5 frames/s


def test_the_rest_of_a_cut_turn_is_not_called_straight(drives, tmp_path, capsys):
    """A recording that starts inside a turn, and one whose pose gap falls inside it, hold only the
    turn's last degrees: too few for the min-turn rule on their own, but the other drives' passes
    through the same reference nodes say it is a turn (were it measured on the piece alone, those
    frames would be labelled straight at 15 m, where truth and the whole drives say left)."""
    _, paths = drives
    rng = np.random.default_rng(5)
    route = S.build_route()  # first turn: left, R 8 m, 90 degrees, s = 30 .. 42.6 m
    late = S.write_scripted_drive(tmp_path / "starts_in_turn", S.drive(route, rng, s_from=40.0))
    whole = S.drive(route, rng)
    t = whole.poses.t
    cut = (t > t[0] + 25.0) & (t < t[0] + 30.0)  # inside the first left turn
    whole.poses = Poses(t[~cut], whole.poses.p[~cut], whole.poses.q[~cut])
    gappy = S.write_scripted_drive(tmp_path / "gap_in_turn", whole)
    rc, text, _ = run(["label", paths[0], paths[1], str(late), str(gappy), "--out", str(tmp_path / "o"), *SWEEPS,
                       "--no-figures"], capsys)
    assert rc == 0 and "gap_in_turn: pose gap" in text
    for path, labels in read_labels(tmp_path / "o"):
        if not path.endswith(("starts_in_turn", "gap_in_turn")):
            continue
        d = read_drive(path)
        t_turn = t[0] + 25.0 if path.endswith("gap_in_turn") else d.frame_times[0]
        after = [lab for lab in labels if t_turn <= lab["t"] <= t_turn + 10.0]
        on_turn = [lab for lab in after if d.truth[lab["frame"]]["action"] == "left"]
        called_straight = [lab["frame"] for lab in on_turn if lab["direction"] == "straight"]
        # the turn's last frame may fall either side, as on whole drives; cut on the piece, 11-12 frames did
        assert on_turn and len(called_straight) <= 2, (path, called_straight)


def test_bad_arguments(drives, tmp_path, capsys):
    _, paths = drives
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--max-distance", "0"], capsys)
    assert rc == 1 and "--max-distance must be positive" in err
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--cross-drive-radius", "-1"], capsys)
    assert rc == 1 and "--cross-drive-radius must be positive" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--absent-consensus", "1"], capsys)
    assert rc == 1 and "--absent-consensus must be 0 (off) or at least 2" in err
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--absent-on-turn", "opposite",
                      "--no-cross-drive"], capsys)
    assert rc == 1 and "need the cross-drive matching" in err
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--absent-beyond-horizon", "-2"], capsys)
    assert rc == 1 and "--absent-beyond-horizon must be 0 (off) or positive" in err
    rc, _, err = run(["label", paths[0], "--out", str(tmp_path / "o"), "--absent-on-turn", "opposite",
                      "--absent-straight-after-deg", "200"], capsys)   # the turned heading stops at 180
    assert rc == 1 and "--absent-straight-after-deg needs --absent-on-turn opposite and an angle in (0, 180)" in err
    rc, _, err = run(["label", str(tmp_path / "missing"), "--out", str(tmp_path / "o")], capsys)
    assert rc == 1 and "missing" in err


def test_label_absent_end_to_end(drives, tmp_path, capsys):
    """`--absent-on-turn all`: frames on their own turn list every other direction;
    `--absent-consensus 3` on three drives of one route adds consensus absences; the report
    measures both against truth."""
    _, paths = drives
    out = tmp_path / "labels"
    rc, text, err = run(["label", *paths[:3], "--out", str(out), *SWEEPS, "--absent-on-turn", "all",
                         "--absent-consensus", "3", "--no-figures"], capsys)
    assert rc == 0, err
    assert "absent directions on" in text and "absent vs truth" in text
    labels = [lab for _, labs in read_labels(out / "labels-index.json") for lab in labs]
    on_turn = [lab for lab in labels if lab["distance_m"] == 0.0]
    assert on_turn and all(set(lab["absent"]) == {"straight", "left", "right"} - {lab["direction"]} for lab in on_turn)
    assert any(lab.get("absent") for lab in labels if lab["distance_m"] > 0.0)
    q = json.loads((out / "labels-report.json").read_text())["quality"]["absent"]
    assert q["turn"]["absent"] > 0 and q["turn"]["wrong"] < 0.05
    assert q["consensus"]["absent"] > 0 and q["beyond"]["absent"] == 0
    # `--absent-beyond-horizon 10`: turns absent while the drive's next turn is 3-10 m past 15 m
    rc, text, err = run(["label", *paths[:3], "--out", str(tmp_path / "beyond"), *SWEEPS,
                         "--absent-beyond-horizon", "10", "--absent-beyond-classes", "turns", "--no-figures"], capsys)
    assert rc == 0, err
    assert "past the horizon (turns)" in text
    q = json.loads((tmp_path / "beyond" / "labels-report.json").read_text())["quality"]["absent"]
    assert q["beyond"]["absent"] > 0 and q["beyond"]["wrong"] < 0.05 and q["turn"]["absent"] == 0
    beyond = [lab for _, labs in read_labels(tmp_path / "beyond" / "labels-index.json") for lab in labs
              if lab.get("absent")]
    assert beyond and all(lab["direction"] == "straight" and lab["distance_m"] > 0 for lab in beyond)
    # without the flags nothing is absent
    rc, _, _ = run(["label", *paths[:3], "--out", str(tmp_path / "plain"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and not any("absent" in lab for _, labs in read_labels(tmp_path / "plain" / "labels-index.json")
                               for lab in labs)


def _copy_drive(root, src, shift_s=0.0, meta_name=None):
    """A copy of drive log src, its frame clock moved by shift_s (poses left alone)."""
    d = read_drive(src)
    (root / "images").mkdir(parents=True)
    for rel in d.frame_paths:
        (root / rel).write_bytes((d.root / rel).read_bytes())
    write_drive(root, d.camera, d.poses, d.frame_times + shift_s, d.frame_paths,
                meta={"name": meta_name} if meta_name else None)
    return str(root)


def test_labels_are_never_written_into_a_drive_log(drives, tmp_path, capsys):
    """--out inside a drive, or a drive at --out/<its name> (where its labels.jsonl would go),
    is refused before anything is written."""
    _, paths = drives
    for out in (paths[0], f"{paths[0]}/labels", str(read_drive(paths[0]).root.parent)):
        rc, _, err = run(["label", paths[0], paths[1], "--out", out, *SWEEPS, "--no-figures"], capsys)
        assert rc == 1 and "would be written into the drive log" in err, (out, err)
    assert not any(read_drive(paths[0]).root.glob("labels*")) and not (read_drive(paths[0]).root / "labels").exists()


def test_labels_are_never_written_into_another_drive_s_log(drives, tmp_path, capsys):
    """Drive a (named "b" in its meta.yaml) would write its labels to --out/b, where drive log b
    lies (named "c", its own labels going to --out/c): refused too."""
    _, paths = drives
    _copy_drive(tmp_path / "a", paths[0], meta_name="b")
    _copy_drive(tmp_path / "b", paths[1], meta_name="c")
    rc, _, err = run(["label", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path), *SWEEPS,
                      "--no-figures"], capsys)
    assert rc == 1 and "would be written into the drive log" in err, err
    assert not (tmp_path / "b" / "labels.jsonl").exists()


def test_a_second_labelling_into_one_folder_is_refused(drives, tmp_path, capsys):
    from runtime.files import folder_lock

    _, paths = drives
    with folder_lock(tmp_path / "o", "labelling"):
        rc, _, err = run(["label", paths[1], "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 1 and "in use by another labelling" in err
    assert not (tmp_path / "o" / "labels-index.json").exists()


def test_a_failed_run_leaves_no_earlier_report_beside_its_files(drives, tmp_path, capsys, monkeypatch):
    from train.labels import labelset

    _, paths = drives
    out = tmp_path / "o"
    assert run(["label", paths[1], "--out", str(out), *SWEEPS, "--no-figures", "--quiet"], capsys)[0] == 0
    assert (out / "labels-report.json").exists()

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(labelset, "write_labels", killed)
    assert main(["label", paths[2], "--out", str(out), *SWEEPS, "--no-figures", "--quiet"]) == 130  # Ctrl-C
    assert not (out / "labels-report.json").exists()   # the old one described the old labels


def test_frames_on_another_clock_than_the_poses(drives, tmp_path, capsys):
    """images.txt on one clock and poses.txt on another: a warning naming both spans for a drive
    whose frames mostly have no pose; an error when no frame at all gets a label."""
    _, paths = drives
    late = _copy_drive(tmp_path / "late", paths[2], shift_s=1e5)
    rc, text, _ = run(["label", paths[0], paths[1], late, "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and "late: only 0 of" in text and "one clock?" in text
    rc, _, err = run(["label", late, "--out", str(tmp_path / "p"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 1 and "error: no frame of the 1 drive(s) got a label" in err
    assert not (tmp_path / "p" / "labels-index.json").exists()


def test_resized_frames_are_refused(drives, tmp_path, capsys):
    """Labels are pixels of camera.yaml's image: frames stored at another size are refused,
    naming the image and images.txt's line."""
    import cv2

    _, paths = drives
    small = _copy_drive(tmp_path / "small", paths[1])
    d = read_drive(small)
    last = d.image_path(len(d) - 1)
    cv2.imwrite(str(last), cv2.resize(cv2.imread(str(last)), (d.camera.width // 2, d.camera.height // 2)))
    rc, _, err = run(["label", paths[0], small, "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 1 and "images.txt:" in err and f"camera.yaml says {d.camera.width}x{d.camera.height}" in err, err


def test_two_drives_of_one_name_are_told_apart_everywhere(drives, tmp_path, capsys):
    _, paths = drives
    a = _copy_drive(tmp_path / "a", paths[0], meta_name="run")
    b = _copy_drive(tmp_path / "b", paths[1], meta_name="run")
    rc, text, _ = run(["label", a, b, "--out", str(tmp_path / "o"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and "labels run:" in text and "labels run_2:" in text
    report = json.loads((tmp_path / "o" / "labels-report.json").read_text())
    assert [r["name"] for r in report["drives"]] == ["run", "run_2"]
    froms = {e["from"] for _, labels in read_labels(tmp_path / "o") for lab in labels for e in lab.get("extra", [])}
    assert froms == {"run", "run_2"}   # each drive lends under its own unique name


def test_label_unseen_turn_absences_end_to_end(drives, tmp_path, capsys):
    """`--absent-unseen-turn`: the frames left unlabelled as "turn not visible" on their own turn
    go to absences.jsonl (straight and the other turn absent), the labels stay as they were,
    and the report measures the absences against truth."""
    _, paths = drives
    out = tmp_path / "unseen"
    rc, text, err = run(["label", *paths[:3], "--out", str(out), *SWEEPS, "--absent-unseen-turn", "--no-figures"],
                        capsys)
    assert rc == 0, err
    assert "frames on their own turn with the turn out of view" in text
    from train.labels.labelset import read_absences

    index = json.loads((out / "labels-index.json").read_text())
    absences = read_absences(out / "labels-index.json")
    rows = [r for _, rs in absences for r in rs]
    assert rows and sum(d["absence_frames"] for d in index["drives"]) == len(rows)
    assert all(set(r["absent"]) == {"straight", "left", "right"} - {r["turn"]} for r in rows)
    report = json.loads((out / "labels-report.json").read_text())
    assert report["absence_frames"] == len(rows) <= report["unlabelled"]["turn not visible"]
    q = report["quality"]["absent"]["unseen"]
    assert q["absent"] == 2 * len(rows) and q["wrong"] < 0.05
    for (_, labs), (_, rs) in zip(read_labels(out / "labels-index.json"), absences):
        assert not {lab["frame"] for lab in labs} & {r["frame"] for r in rs}   # frames with no label only
    rc, _, _ = run(["label", *paths[:3], "--out", str(tmp_path / "plain"), *SWEEPS, "--no-figures"], capsys)
    assert rc == 0 and read_labels(tmp_path / "plain" / "labels-index.json") == read_labels(out / "labels-index.json")
    assert not list((tmp_path / "plain").rglob("absences.jsonl"))
