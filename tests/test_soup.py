"""`tracenet soup`: runs from one start averaged into one checkpoint; other runs refused."""
import subprocess
import sys

import pytest
import torch

from runtime.errors import TraceNetError
from tests.test_trainer import cfg
from train.checkpoint import load_checkpoint, read_payload
from train.soup import make_soup
from train.trainer import train


def run(tmp_path, out, **kw):
    return train(cfg(tmp_path, out, epochs=1, **kw), progress=False)


def params(path):
    model, _, _ = load_checkpoint(path)
    return {k: v for k, v in model.named_parameters()}


def test_init_seed_fixes_the_new_layers_start_and_seed_still_moves_the_views(tmp_path):
    # lr 0: the parameters stay where they started (AdamW's decay is scaled by lr too)
    a = params(run(tmp_path, "a", seed=1, init_seed=0, lr=0.0))
    b = params(run(tmp_path, "b", seed=2, init_seed=0, lr=0.0))
    c = params(run(tmp_path, "c", seed=1, lr=0.0))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)
    # trained, the two runs of one start part: they drew other views
    a = read_payload(run(tmp_path, "a2", seed=1, init_seed=0))["model"]
    b = read_payload(run(tmp_path, "b2", seed=2, init_seed=0))["model"]
    assert any(not torch.equal(a[k], b[k]) for k in a if a[k].is_floating_point())


def test_soup_is_the_key_wise_mean_and_records_its_runs(tmp_path):
    paths = [run(tmp_path, f"s{s}", seed=s, init_seed=0) for s in (1, 2, 3)]
    soup = make_soup(paths, tmp_path / "soup.pt")
    runs = [read_payload(p)["model"] for p in paths]
    for k, t in soup["model"].items():
        if t.is_floating_point():
            assert torch.allclose(t, (runs[0][k] + runs[1][k] + runs[2][k]) / 3, atol=1e-6), k
        else:
            assert torch.equal(t, runs[0][k]), k
    assert soup["extra"]["soup"]["seeds"] == [1, 2, 3] and soup["extra"]["soup"]["init_seed"] == 0
    model, _, _ = load_checkpoint(tmp_path / "soup.pt")   # it loads as any checkpoint
    assert not model.training
    assert not list(tmp_path.glob(".soup.pt.*"))


def test_runs_from_other_starts_recipes_or_epochs_are_refused(tmp_path):
    a = run(tmp_path, "a", seed=1, init_seed=0)
    b = run(tmp_path, "b", seed=2)                      # its start is seed 2's
    with pytest.raises(TraceNetError, match="started from seed 2.*--init-seed"):
        make_soup([a, b], tmp_path / "x.pt")
    c = run(tmp_path, "c", seed=3, init_seed=0, lr=1e-2)
    with pytest.raises(TraceNetError, match=r"trained otherwise .*\(lr\)"):
        make_soup([a, c], tmp_path / "x.pt")
    d = train(cfg(tmp_path, "d", epochs=2, seed=4, init_seed=0, _stop_after_epochs=1), progress=False)
    e = train(cfg(tmp_path, "e", epochs=2, seed=5, init_seed=0), progress=False)
    with pytest.raises(TraceNetError, match=r"d/last.pt: stopped after epoch 1 of 2; finish the run"):
        make_soup([d, e], tmp_path / "x.pt")
    with pytest.raises(TraceNetError, match="named twice"):
        make_soup([a, str(tmp_path / "a" / "." / "last.pt")], tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()


def test_cli_writes_the_soup_and_refuses_in_one_line(tmp_path):
    a, b = run(tmp_path, "a", seed=1, init_seed=0), run(tmp_path, "b", seed=2, init_seed=0)
    ok = subprocess.run([sys.executable, "-m", "tracenet.cli", "soup", str(a), str(b), "--out", str(tmp_path / "s.pt")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "seeds 1, 2" in ok.stdout and (tmp_path / "s.pt").is_file()
    bad = subprocess.run([sys.executable, "-m", "tracenet.cli", "soup", str(a), "--out", str(tmp_path / "t.pt")],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.startswith("error: ") and len(bad.stderr.splitlines()) == 1
    assert "two checkpoints" in bad.stderr and not (tmp_path / "t.pt").exists()
