"""Label files (train/labels/labelset.py): the format the trainer reads."""
import json

import pytest

from train.labels.labelset import LabelFileError, read_index, read_labels, unique_names, write_labels


def label(frame, direction="straight", **kw):
    d = {"frame": frame, "t": 10.0 + frame / 10, "image": f"images/{frame:06d}.jpg", "direction": direction,
         "u": 310.0, "v": 120.5, "distance_m": 15.0, "state": 3}
    d.update(kw)
    return d


def write_two(tmp_path):
    drives = [
        {"name": "demo_00", "drive": str(tmp_path / "d0"), "frames": 10, "labels": [label(0), label(3, "left", distance_m=0.0)]},
        {"name": "demo 00", "drive": str(tmp_path / "d1"), "frames": 4, "labels": []},
    ]
    return write_labels(tmp_path / "out", "0.1.0", {"max_distance": 15.0}, 7, drives)


def test_round_trip_and_exact_format(tmp_path):
    index_path = write_two(tmp_path)
    index = json.loads(index_path.read_text())
    assert set(index) == {"version", "params", "seed", "drives"}
    assert index["seed"] == 7 and index["version"] == "0.1.0" and index["params"] == {"max_distance": 15.0}
    assert index["drives"][0] == {"name": "demo_00", "drive": str((tmp_path / "d0").resolve()),
                                  "labels": "demo_00/labels.jsonl", "frames": 10, "labelled": 2}
    assert index["drives"][1]["name"] == "demo_00_2"  # same folder name after sanitising: made unique
    lines = (tmp_path / "out" / "demo_00" / "labels.jsonl").read_text().splitlines()
    assert [list(json.loads(x)) for x in lines] == [["frame", "t", "image", "direction", "u", "v", "distance_m", "state"]] * 2
    got = read_labels(index_path)
    assert [g[0] for g in got] == [str((tmp_path / "d0").resolve()), str((tmp_path / "d1").resolve())]
    assert got[0][1][1]["direction"] == "left" and got[1][1] == []
    assert read_labels(tmp_path / "out") == got  # the folder works too
    assert not list((tmp_path / "out").rglob("*.tmp"))


def test_unique_names():
    assert unique_names(["a", "a", "b/c", "", "a"]) == ["a", "a_2", "b_c", "drive", "a_3"]
    # a suffix never takes another drive's own name, before or after it
    assert unique_names(["run", "run", "run_2"]) == ["run", "run_3", "run_2"]
    assert unique_names(["run_2", "run", "run"]) == ["run_2", "run", "run_3"]


def test_drives_named_like_suffixes_keep_their_own_labels(tmp_path):
    drives = [{"name": n, "drive": str(tmp_path / f"d{i}"), "frames": 10, "labels": [label(i)]}
              for i, n in enumerate(["run", "run", "run_2"])]
    index_path = write_labels(tmp_path / "out", "0.1.0", {}, 0, drives)
    got = read_labels(index_path)
    assert [labs[0]["frame"] for _, labs in got] == [0, 1, 2]  # each drive reads its own file


def test_an_index_naming_one_file_twice_is_refused(tmp_path):
    index_path = write_two(tmp_path)
    index = json.loads(index_path.read_text())
    index["drives"][1]["labels"] = index["drives"][0]["labels"]
    index_path.write_text(json.dumps(index))
    with pytest.raises(LabelFileError, match=r"drives\[1\] names the label file demo_00/labels.jsonl of drives\[0\]"):
        read_index(index_path)


def test_a_rerun_removes_the_old_index_before_replacing_label_files(tmp_path, monkeypatch):
    """An interrupted rerun must not leave the first run's index describing the second run's files."""
    index_path = write_two(tmp_path)
    import train.labels.labelset as labelset
    real, calls = labelset.atomic_write_text, []

    def dies_on_second_file(path, text):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(path, text)
    monkeypatch.setattr(labelset, "atomic_write_text", dies_on_second_file)
    drives = [{"name": "demo_00", "drive": str(tmp_path / "d0"), "frames": 10, "labels": [label(1)]},
              {"name": "demo 00", "drive": str(tmp_path / "d1"), "frames": 4, "labels": []}]
    with pytest.raises(KeyboardInterrupt):
        write_labels(tmp_path / "out", "0.1.0", {"max_distance": 8.0}, 7, drives)
    assert not index_path.exists()
    with pytest.raises(LabelFileError, match="missing label index"):
        read_labels(tmp_path / "out")


def test_bad_files_name_file_and_line(tmp_path):
    index_path = write_two(tmp_path)
    lab_file = tmp_path / "out" / "demo_00" / "labels.jsonl"
    good = lab_file.read_text()
    cases = [
        (good + '{"frame": 5, "t": 1.0}\n', r"labels.jsonl:3: missing key 'image'"),
        (good + json.dumps(label(5, "up")) + "\n", r"labels.jsonl:3: direction 'up'"),
        (good + json.dumps(label(2)) + "\n", r"labels.jsonl:3: frame 2 is not after frame 3"),
        (good + json.dumps(label(5, u=float("nan"))).replace("NaN", "NaN") + "\n", r"labels.jsonl:3: 'u' must be a finite"),
        (good + "{oops\n", r"labels.jsonl:3: invalid JSON"),
        (good + json.dumps(label(5, u=True)) + "\n", r"labels.jsonl:3: 'u' must be a finite"),   # JSON true
        (good + json.dumps(label(5)).replace('"frame": 5', '"frame": true') + "\n",
         r"labels.jsonl:3: 'frame' must be a non-negative integer"),
    ]
    for text, msg in cases:
        lab_file.write_text(text)
        with pytest.raises(LabelFileError, match=msg):
            read_labels(index_path)
    lab_file.unlink()
    with pytest.raises(LabelFileError, match="missing labels file"):
        read_labels(index_path)
    index_path.write_text(json.dumps({"version": "x", "params": {}, "seed": 0}))
    with pytest.raises(LabelFileError, match="missing key 'drives'"):
        read_index(index_path)
    with pytest.raises(LabelFileError, match="missing label index"):
        read_index(tmp_path / "nowhere")


def test_writer_refuses_incomplete_labels(tmp_path):
    bad = {"name": "x", "drive": str(tmp_path), "frames": 1, "labels": [{"frame": 0, "direction": "left"}]}
    with pytest.raises(ValueError, match="lacks"):
        write_labels(tmp_path / "out", "0", {}, 0, [bad])
    assert not (tmp_path / "out" / "labels-index.json").exists()
