"""Ground truth on hand-built worlds: computed from the road graph, checked against geometry."""
import math

import numpy as np
import pytest

from runtime.camera import yaw_to_quat
from train.sim.campus import default_camera
from train.sim.handbuilt import plan_run, run_truth, world_from_graph
from train.sim.truth import MAX_DIST

CAM = default_camera()


def directions(row):
    return [a["direction"] for a in row["affordances"]]


def dist_to(plan, i, xy):
    return float(np.linalg.norm(plan.frame_xy[i] - np.asarray(xy, float)))


def check_row_format(row):
    """The spec: visible entries carry u, v inside the image; invisible ones carry none."""
    seen = set()
    for a in row["affordances"]:
        assert a["direction"] in ("straight", "left", "right")
        assert a["direction"] not in seen, "one entry per direction"
        seen.add(a["direction"])
        assert 0.0 <= a["distance_m"] <= MAX_DIST + 1e-6
        if a["visible"]:
            assert 0 <= a["u"] < CAM.width and 0 <= a["v"] < CAM.height
        else:
            assert "u" not in a and "v" not in a
    order = ["straight", "left", "right"]
    assert directions(row) == [d for d in order if d in seen]
    assert row["action"] in order


def test_straight_road_gives_only_straight():
    world = world_from_graph({0: (0, 0), 1: (120, 0)}, [(0, 1, 6.0)])
    plan = plan_run(world, [0, 1], end_offset=20.0)
    rows = run_truth(world, plan)
    assert len(rows) > 100
    for i, row in enumerate(rows):
        check_row_format(row)
        assert directions(row) == ["straight"]
        assert row["action"] == "straight"
        st = row["affordances"][0]
        assert st["visible"] and st["distance_m"] == pytest.approx(MAX_DIST, abs=1e-3)
        # (u, v) is the projection of the centre-line point 15 m away
        p = plan.frame_xy[i]
        target = np.array([p[0] + math.sqrt(MAX_DIST ** 2 - p[1] ** 2), 0.0, 0.0])
        uv, ok = CAM.project_world(target[None], np.r_[p, 0.0],
                                   np.array([0, 0, math.sin(plan.frame_yaw[i] / 2), math.cos(plan.frame_yaw[i] / 2)]))
        assert ok[0] and np.allclose(uv[0], [st["u"], st["v"]], atol=0.02)


def test_top_bar_of_t_junction_gives_left_and_right_not_straight():
    nodes = {0: (0, -80), 1: (0, 0), 2: (-60, 0), 3: (60, 0)}
    world = world_from_graph(nodes, [(0, 1, 6.0), (1, 2, 7.0), (1, 3, 7.0)])
    plan = plan_run(world, [0, 1, 2], end_offset=20.0)
    rows = run_truth(world, plan)
    turn = plan.route.maneuvers[0]
    assert turn.m.kind == "left"
    near = far = on_arc = 0
    for i, row in enumerate(rows):
        check_row_format(row)
        s, d_node = plan.frame_s[i], dist_to(plan, i, nodes[1])
        if s < turn.s_start and d_node < 10.0:   # close to the top bar: no way straight on
            assert set(directions(row)) == {"left", "right"}
            assert row["action"] == "left"
            lt, rt = row["affordances"]
            if lt["visible"] and rt["visible"]:
                assert lt["u"] < rt["u"], "the left branch is drawn left of the right one"
            near += 1
        elif s < turn.s_start and d_node > MAX_DIST + 6.0:   # far back: the road just goes on
            assert directions(row) == ["straight"]
            assert row["action"] == "straight"
            far += 1
        elif turn.s_start <= s <= turn.s_end:
            assert directions(row)[0] == "left" and "straight" not in directions(row)
            assert row["affordances"][0]["distance_m"] == 0.0
            assert row["action"] == "left"
            on_arc += 1
    assert near > 10 and far > 10 and on_arc > 5


def test_driveway_adds_nothing():
    nodes = {0: (0, 0), 1: (120, 0)}
    driveway = np.array([[58, 2.7], [62, 2.7], [62, 12], [58, 12]], float)   # opening on the left
    plain = world_from_graph(nodes, [(0, 1, 6.0)])
    with_dw = world_from_graph(nodes, [(0, 1, 6.0)], driveways=[driveway])
    rows_a = run_truth(plain, plan_run(plain, [0, 1], end_offset=20.0))
    rows_b = run_truth(with_dw, plan_run(with_dw, [0, 1], end_offset=20.0))
    assert rows_a == rows_b
    assert all(directions(r) == ["straight"] for r in rows_b)


def test_bend_gives_the_turn():
    nodes = {0: (0, 0), 1: (60, 0), 2: (60, -60)}      # a right-hand bend, no junction
    world = world_from_graph(nodes, [(0, 1, 6.0), (1, 2, 6.0)])
    assert world.graph.node_kind(1) == "bend"
    plan = plan_run(world, [0, 1, 2], end_offset=20.0)
    rows = run_truth(world, plan)
    bend = plan.route.maneuvers[0]
    assert bend.m.kind == "right"
    seen_before = 0
    for i, row in enumerate(rows):
        check_row_format(row)
        arc_start_d = dist_to(plan, i, bend.m.start)
        s = plan.frame_s[i]
        if s < bend.s_start and arc_start_d < MAX_DIST - 0.5:
            assert directions(row) == ["right"], "a bend within reach: the turn, and no straight"
            seen_before += 1
        if bend.s_start <= s <= bend.s_end:
            assert directions(row)[0] == "right" and row["affordances"][0]["distance_m"] == 0.0
        if s < bend.s_start and arc_start_d > MAX_DIST + 0.5:
            assert directions(row) == ["straight"]
    assert seen_before > 10


def test_four_way_straight_past_lists_every_direction():
    nodes = {0: (0, 0), 1: (70, 0), 2: (140, 0), 3: (70, 60), 4: (70, -60)}
    world = world_from_graph(nodes, [(0, 1, 7.0), (1, 2, 7.0), (1, 3, 5.0), (1, 4, 5.0)])
    plan = plan_run(world, [0, 1, 2], end_offset=20.0)
    rows = run_truth(world, plan)
    complete = 0
    for i, row in enumerate(rows):
        check_row_format(row)
        assert row["action"] == "straight"       # the run itself never turns
        if 3.0 < 70.0 - plan.frame_xy[i][0] < 9.0:
            assert directions(row) == ["straight", "left", "right"]
            complete += 1
        if plan.frame_xy[i][0] > 72.0:           # past the crossing: only the road ahead
            assert "left" not in directions(row) and "right" not in directions(row)
    assert complete > 10


def test_turn_attention_centre_and_distance_follow_the_arc():
    nodes = {0: (0, -80), 1: (0, 0), 2: (-60, 0), 3: (60, 0)}
    world = world_from_graph(nodes, [(0, 1, 6.0), (1, 2, 7.0), (1, 3, 7.0)])
    plan = plan_run(world, [0, 1, 2], end_offset=20.0)
    rows = run_truth(world, plan)
    m = world.graph.maneuver(0, 1, 3)  # the right turn the run does not take
    checked = 0
    for i, row in enumerate(rows):
        right = [a for a in row["affordances"] if a["direction"] == "right" and a["visible"]]
        if not right:
            continue
        p = plan.frame_xy[i]
        q = np.array([0, 0, math.sin(plan.frame_yaw[i] / 2), math.cos(plan.frame_yaw[i] / 2)])
        near = m.arc[np.linalg.norm(m.arc - p, axis=1) <= MAX_DIST]
        uv, ok = CAM.project_world(np.column_stack([near, np.zeros(len(near))]), np.r_[p, 0.0], q)
        c = uv[ok].mean(axis=0)
        assert np.allclose(c, [right[0]["u"], right[0]["v"]], atol=0.02)
        j = np.argmin(np.linalg.norm(uv[ok] - c, axis=1))
        assert right[0]["distance_m"] == pytest.approx(np.linalg.norm(near[ok][j] - p), abs=2e-3)
        checked += 1
    assert checked > 10


def test_dead_end_leaves_no_direction():
    world = world_from_graph({0: (0, 0), 1: (60, 0)}, [(0, 1, 5.0)])
    plan = plan_run(world, [0, 1], end_offset=3.0)
    rows = run_truth(world, plan)
    for i, row in enumerate(rows):
        left_m = 60.0 - plan.frame_xy[i][0]
        if left_m < MAX_DIST - 1.0:
            assert row["affordances"] == []
        elif left_m > MAX_DIST + 1.0:
            assert directions(row) == ["straight"]


# One entry per direction must not hide a turn the camera shows behind an invisible one (review fix):
# at the end of the run's own left arc its last poses are below the image, while the next left
# branch is in view; the spec lists a direction invisible only when nothing of it is in the image.
def _left_projects(m, p, yaw):
    near = m.arc[np.linalg.norm(m.arc - p, axis=1) <= MAX_DIST]
    if not len(near):
        return False
    _, ok = CAM.project_world(np.column_stack([near, np.zeros(len(near))]), np.r_[p, 0.0], yaw_to_quat(yaw))
    return bool(ok.any())


def test_a_left_in_view_is_not_listed_invisible_behind_the_own_arc():
    nodes = {0: (0, -70), 1: (0, 0), 2: (-20, 0), 3: (-80, 0), 4: (-20, -50), 5: (50, 0)}
    world = world_from_graph(nodes, [(0, 1, 6.0), (1, 2, 6.0), (2, 3, 6.0), (2, 4, 6.0), (1, 5, 6.0)])
    g = world.graph
    plan = plan_run(world, [0, 1, 2, 3], end_offset=20.0, wander=0.0)
    rows = run_truth(world, plan)
    own = plan.route.maneuvers[0]
    nxt_left = g.maneuver(1, 2, 4)
    assert own.m.kind == "left" and nxt_left.kind == "left"
    checked = 0
    for i, row in enumerate(rows):
        lefts = [a for a in row["affordances"] if a["direction"] == "left"]
        if not lefts:
            continue
        p, yaw = plan.frame_xy[i], float(plan.frame_yaw[i])
        on_own_arc = own.s_start <= plan.frame_s[i] <= own.s_end
        listed_next = np.linalg.norm(nxt_left.start - p) <= MAX_DIST   # its arc starts in reach
        if on_own_arc and listed_next and _left_projects(nxt_left, p, yaw) and not _left_projects(own.m, p, yaw):
            checked += 1
            assert lefts[0]["visible"], f"frame {i}: a left branch is in view but left is listed invisible"
            assert lefts[0]["distance_m"] > 0.0   # the branch in view, not the own arc
    assert checked > 3
