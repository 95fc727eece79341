"""Labels on the synthetic campus (train/sim) against its truth: the issue's targets.

Poses, frames and truth are the sim's; the frames are blank (labelling never reads pixels),
so this runs in seconds instead of rendering for minutes.
"""
import pytest

campus = pytest.importorskip("train.sim.campus", reason="the synthetic campus (train/sim) is not in this tree")

from train.labels.campus_logs import write_campus_logs  # noqa: E402
from train.labels.pipeline import LabelParams, label_drives  # noqa: E402


@pytest.fixture(scope="module")
def default_campus(tmp_path_factory):
    root = tmp_path_factory.mktemp("campus")
    return root, write_campus_logs(root, seed=0, small=False)


def test_default_campus_meets_the_targets(default_campus, tmp_path):
    _, logs = default_campus
    demos = [str(p) for name, p in sorted(logs.items()) if name.startswith("demo_")]
    report = label_drives(demos, tmp_path / "labels", LabelParams(), log=None, figures=False)
    q = report["quality"]["all"]
    assert q["agreement"] >= 0.97
    assert q["within_cell"] >= 0.90
    assert q["labelled_of_labelable"] >= 0.95
    # every class is there, and the route's turns are all found
    assert set(report["quality"]["per_class"]) == {"straight", "left", "right"}
    assert report["quality"]["per_class"]["left"]["agreement"] >= 0.95
    assert report["quality"]["per_class"]["right"]["agreement"] >= 0.95


def test_demo_and_test_drives_together(default_campus, tmp_path):
    # the test route runs parts of the demonstration route the other way round, and unseen roads
    _, logs = default_campus
    report = label_drives([str(p) for _, p in sorted(logs.items())], tmp_path / "labels", LabelParams(),
                          log=None, figures=False)
    assert report["quality"]["all"]["agreement"] >= 0.95
