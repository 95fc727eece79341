"""The synthetic campus end to end: drive logs that pass validation, truth per the spec,
determinism, routes with what the demonstration needs, and the sim / show commands."""
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from runtime.drivelog import read_drive
from train.sim.campus import generate, plan_campus, truth_rows, frame_paths, default_camera
from train.sim.routes import route_features

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("campus") / "small"
    summary = generate(out, seed=3, small=True, demo_drives=1, workers=2, progress=None)
    return out, summary


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "tracenet.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_small_campus_writes_valid_drive_logs(small):
    out, summary = small
    assert summary["drives"] == ["demo_00", "test_00"]
    world = json.loads((out / "world.json").read_text())
    assert world["nodes"] and world["edges"] and world["routes"]["demo"] and world["routes"]["test"]
    seeds = {plan.name: plan.seed for plan, _, _ in plan_campus(3, small=True, demo_drives=1)[1]}
    for name in summary["drives"]:
        d = read_drive(out / name, check_images=True)   # sizes, decoding, timestamps, quaternions
        assert d.meta["name"] == name and d.meta["route"] in ("demo", "test") and "lighting" in d.meta
        assert d.meta["seed"] == seeds[name] and d.meta["world_seed"] == 3  # the run's own stream, and the world's
        assert len(d.truth) == len(d) > 100
        ft = d.frame_times
        assert np.allclose(np.diff(ft), 0.1, atol=0.005)                   # frames at 10 Hz
        pose_rate = (len(d.poses) - 1) / (d.poses.t[-1] - d.poses.t[0])
        assert pose_rate >= 19.9                                              # poses at 20 Hz
        assert not np.isin(np.round(ft, 6), np.round(d.poses.t, 6)).any()     # not synchronised
        _, _, valid = d.frame_poses()
        assert valid.all()
        for row, t, rel in zip(d.truth, ft, d.frame_paths):
            assert row["t"] == pytest.approx(t, abs=1e-6) and row["image"] == rel
            assert row["action"] in ("straight", "left", "right")
            assert set(row) == {"t", "image", "action", "affordances"}
            for a in row["affordances"]:
                assert set(a) == ({"direction", "visible", "u", "v", "distance_m"} if a["visible"]
                                  else {"direction", "visible", "distance_m"})
    demo = read_drive(out / "demo_00")
    test = read_drive(out / "test_00")
    assert demo.meta["lighting"] != test.meta["lighting"]
    actions = Counter(r["action"] for r in demo.truth)
    assert actions["left"] > 10 and actions["right"] > 10 and actions["straight"] > 10


def test_truth_is_the_graphs_not_the_trajectorys(small):
    """Recomputing truth from the planned runs gives the file; localisation noise in poses.txt
    does not leak into it."""
    out, _ = small
    world, jobs, _ = plan_campus(3, small=True, demo_drives=1)
    cam = default_camera()
    for plan, _, _ in jobs:
        rows = [json.loads(line) for line in (out / plan.name / "truth.jsonl").read_text().splitlines()]
        assert rows == json.loads(json.dumps(truth_rows(plan, cam, frame_paths(len(plan)))))
        d = read_drive(out / plan.name)
        p, _, _ = d.frame_poses()
        err = np.linalg.norm(p[:, :2] - plan.frame_xy, axis=1)
        assert 0.005 < np.median(err) < 0.5, "poses.txt is the localiser's, with noise"


def test_same_seed_gives_identical_drive_logs(small, tmp_path):
    out, _ = small
    again = tmp_path / "again"
    generate(again, seed=3, small=True, demo_drives=1, workers=1, progress=None, only=["test_00"])
    files = sorted(p.relative_to(out / "test_00") for p in (out / "test_00").rglob("*") if p.is_file())
    assert len(files) > 100
    for rel in files:
        assert (again / "test_00" / rel).read_bytes() == (out / "test_00" / rel).read_bytes(), rel
    assert (again / "world.json").read_bytes() == (out / "world.json").read_bytes()
    assert not (again / "demo_00").exists()


def test_other_seeds_give_other_campuses():
    a, _, ra = plan_campus(1, small=True)
    b, _, rb = plan_campus(2, small=True)
    assert a.to_dict()["nodes"] != b.to_dict()["nodes"]


def test_default_campus_routes_have_what_the_demonstration_needs():
    world, jobs, routes = plan_campus(0)
    g = world.graph
    kinds = Counter(g.node_kind(n) for n in g.nodes)
    assert kinds["junction"] >= 2 and kinds["t_junction"] >= 2 and kinds["bend"] >= 1 and kinds["dead_end"] >= 1
    assert world.driveways and world.cars and world.buildings and world.trees
    widths = [e.width for e in g.edges]
    assert min(widths) >= 4.0 and max(widths) <= 8.0
    f = route_features(g, routes["demo"])
    assert f["left_junction"] + f["left_t"] >= 1 and f["right_junction"] + f["right_t"] >= 1
    assert f["left_bend"] + f["right_bend"] >= 1
    assert f["straight_past_branch"] >= 2
    demo_edges = {frozenset(p) for p in zip(routes["demo"], routes["demo"][1:])}
    test_pairs = list(zip(routes["test"], routes["test"][1:]))
    assert any(frozenset(p) not in demo_edges for p in test_pairs), "the test route has unseen roads"
    demo_fwd = set(zip(routes["demo"], routes["demo"][1:]))
    assert any((b, a) in demo_fwd for a, b in test_pairs), "and parts of the demo route in reverse"
    assert not any(p in demo_fwd for p in test_pairs), "but never the demo route the same way"
    assert len([j for j in jobs if j[0].kind == "demo"]) >= 5
    frames = sum(len(j[0]) for j in jobs)
    assert 4500 <= frames <= 9000
    # complete truth shows more than the demonstration: frames with a direction not driven
    plan = jobs[0][0]
    rows = truth_rows(plan, default_camera(), frame_paths(len(plan)))
    extra = sum(1 for r in rows if any(a["direction"] != r["action"] for a in r["affordances"]))
    assert extra > 0.1 * len(rows)
    runs = [j[0] for j in jobs if j[0].kind == "demo"]
    assert len({len(r) for r in runs}) > 1, "every run is different (speed, stops)"


def test_alternative_routes_branch_where_the_demo_did_not_and_change_nothing_else():
    """--alt-routes: other demonstration routes through the demo route's junctions, approached
    the same way, leaving by other branches; never on the test route's own roads; the world and
    the demo / test drives are the ones without them."""
    world, jobs, routes = plan_campus(0)
    world2, jobs2, routes2 = plan_campus(0, alt_routes=2)
    assert len(world2.cars) == len(world.cars) and routes2["demo"] == routes["demo"]
    assert [j[0].name for j in jobs2] == [j[0].name for j in jobs] + ["alt_00", "alt_01"]
    for a, b in zip(jobs, jobs2):
        assert np.array_equal(a[0].frame_xy, b[0].frame_xy), a[0].name
    demo, test, g = routes["demo"], routes["test"], world2.graph
    demo_exit = {(a, b): c for a, b, c in zip(demo, demo[1:], demo[2:])}
    test_only = {frozenset(p) for p in zip(test, test[1:])} - {frozenset(p) for p in zip(demo, demo[1:])}
    branched = set()
    for name in ("alt_00", "alt_01"):
        nodes = routes2[name]
        plan = next(j[0] for j in jobs2 if j[0].name == name)
        assert plan.kind == "alt" and len(plan) > 300
        here = {b for a, b, c in zip(nodes, nodes[1:], nodes[2:]) if demo_exit.get((a, b), c) != c}
        assert here, f"{name} takes another branch at one of the demo route's junctions at least"
        assert all(g.degree(b) >= 3 for b in here)
        assert not any(frozenset(p) in test_only for p in zip(nodes, nodes[1:])), f"{name} drives the test roads"
        branched |= here
    assert len(branched) >= 3


def test_sim_cli_rejects_bad_arguments(tmp_path):
    r = run_cli("sim", "--out", str(tmp_path / "x"), "--small", "--demo-drives", "0")
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "--demo-drives" in r.stderr
    r = run_cli("sim", "--out", str(tmp_path / "x"), "--small", "--test-lighting", "noon")
    assert r.returncode == 1 and "noon" in r.stderr
    r = run_cli("sim", "--out", str(tmp_path / "x"), "--small", "--alt-routes", "-1")
    assert r.returncode == 1 and "--alt-routes" in r.stderr
    r = run_cli("sim", "--out", str(tmp_path / "x"), "--small", "--only", "demo_09")
    assert r.returncode == 1 and "demo_09" in r.stderr


def test_show_draws_frames_and_an_mp4(small, tmp_path):
    out, _ = small
    drive = out / "demo_00"
    r = run_cli("show", str(drive), "--out", str(tmp_path / "show"), "--every", "40", "--mp4")
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "show").glob("*.png"))
    n = len(read_drive(drive))
    assert len(pngs) == (n + 39) // 40
    mp4 = tmp_path / "show" / "demo_00.mp4"
    assert mp4.stat().st_size > 10000
    import cv2

    cap = cv2.VideoCapture(str(mp4))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(pngs)
    # the truth is drawn: some pixels carry the overlay colours exactly where truth says
    d = read_drive(drive)
    for png in pngs:
        i = int(png.stem)
        vis = [a for a in d.truth[i]["affordances"] if a["visible"]]
        if vis:
            img = cv2.imread(str(png))
            a = vis[0]
            colour = {"straight": (0, 200, 0), "left": (255, 0, 0), "right": (0, 0, 255)}[a["direction"]]
            assert tuple(int(x) for x in img[int(round(a["v"])), int(round(a["u"]))]) == colour
            break
    # labels with the wrong number of lines: a one-line error
    bad = tmp_path / "labels.jsonl"
    bad.write_text('{"affordances": []}\n')
    r = run_cli("show", str(drive), "--out", str(tmp_path / "show2"), "--labels", str(bad))
    assert r.returncode == 1 and "1 lines" in r.stderr


def test_show_draws_tracenet_label_output(small, tmp_path):
    """`tracenet show --labels` reads the labels.jsonl that `tracenet label` writes."""
    import json

    out, _ = small
    r = run_cli("label", str(out / "demo_00"), "--out", str(tmp_path / "labels"))
    assert r.returncode == 0, r.stderr
    labels = tmp_path / "labels" / "demo_00" / "labels.jsonl"
    first = json.loads(labels.read_text().splitlines()[0])
    r = run_cli("show", str(out / "demo_00"), "--out", str(tmp_path / "show"), "--every", "1000",
                "--labels", str(labels))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "show" / "000000.png").exists()
    if first["frame"] == 0:  # the label's square is drawn at its centre, in its class's colour
        import cv2

        img = cv2.imread(str(tmp_path / "show" / "000000.png"))
        u, v = int(round(first["u"])), int(round(first["v"]))
        patch = img[max(0, v - 8):v + 9, max(0, u - 8):u + 9].reshape(-1, 3)
        colour = {"straight": (0, 200, 0), "left": (255, 0, 0), "right": (0, 0, 255)}[first["direction"]]
        assert (patch == colour).all(axis=1).any()
