"""Training: epochs, atomic checkpoints, exact resume after a kill, metrics and curves, DDP."""
import csv
import json
import os
import subprocess
import sys

import pytest
import torch

from tests.train_factory import make_labelled_drives
from train.checkpoint import read_payload
from train.trainer import TrainConfig, train

TINY = {"backbone": "mobilenetv2", "width_mult": 0.25, "att_hidden": 16, "dist_hidden": 8}


def cfg(tmp_path, out, **kw):
    index = tmp_path / "labels" / "labels-index.json"
    if not index.exists():
        make_labelled_drives(tmp_path)
    base = dict(labels=str(index), out=str(tmp_path / out), epochs=2, steps_per_epoch=2, batch_size=4,
                warmup_steps=1, straight_keep=1.0, augment="none", val_fraction=0.3, threads=1, model=dict(TINY))
    base.update(kw)
    return TrainConfig(**base)


def weights(path):
    return read_payload(path)["model"]


def test_train_writes_checkpoint_metrics_and_curves(tmp_path):
    last = train(cfg(tmp_path, "a"), progress=False)
    p = read_payload(last)
    assert p["epoch"] == 1 and p["model_args"]["backbone"] == "mobilenetv2"
    rows = list(csv.DictReader(open(tmp_path / "a" / "metrics.csv")))
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert float(rows[0]["loss_top1"]) > 0
    assert (tmp_path / "a" / "learning-curves.png").stat().st_size > 1000
    assert not list((tmp_path / "a").glob("*.tmp"))


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    train(cfg(tmp_path, "full", epochs=3), progress=False)
    # A run killed after its first epoch left last.pt for epoch 1: emulate it by training one
    # epoch of the same schedule's length, then resume with the full schedule.
    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=1), progress=False)
    # ... and killed in epoch 2 between appending its metrics row and writing its checkpoint,
    # or halfway through the append: the resumed run must not repeat that row
    metrics = tmp_path / "cut" / "metrics.csv"
    row1 = metrics.read_text().splitlines()[1]
    metrics.write_text(metrics.read_text() + "2" + row1[1:] + "\n" + "3,100,1.")
    # ... or inside torch.save, which leaves atomic_path's temporary file behind
    half = tmp_path / "cut" / ".last.pt.x8h2k1q0.tmp"
    half.write_bytes(b"PK\x03\x04 half a zip")
    resumed = train(cfg(tmp_path, "cut", epochs=3), resume=True, progress=False)
    assert not half.exists()
    a, b = weights(tmp_path / "full" / "last.pt"), weights(resumed)
    assert read_payload(resumed)["epoch"] == 2
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows = list(csv.DictReader(open(tmp_path / "cut" / "metrics.csv")))
    assert [r["epoch"] for r in rows] == ["1", "2", "3"]


def test_same_seed_same_weights_other_seed_differs(tmp_path):
    a = weights(train(cfg(tmp_path, "s1", epochs=1), progress=False))
    b = weights(train(cfg(tmp_path, "s2", epochs=1), progress=False))
    c = weights(train(cfg(tmp_path, "s3", epochs=1, seed=5), progress=False))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a if a[k].is_floating_point())


def test_weight_average_is_the_hand_computed_one():
    from train.ema import WeightAverage

    net = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2))
    avg = WeightAverage(net, decay=0.9)
    w0 = net[0].weight.detach().clone()
    want = w0.clone()
    for t in range(3):
        with torch.no_grad():
            net[0].weight.add_(1.0)
        net(torch.randn(4, 2))                      # BatchNorm counts a step
        d = min(0.9, (1 + t) / (10 + t))
        want = d * want + (1 - d) * net[0].weight.detach()
        avg.update(net)
    assert torch.allclose(avg.model[0].weight, want)
    assert not torch.allclose(avg.model[0].weight, net[0].weight)       # it is an average, not a copy
    assert int(avg.model[1].num_batches_tracked) == 3                    # integer state is copied
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(net, 1.0)


def test_resume_with_other_options_is_refused_naming_them(tmp_path):
    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=1), progress=False)
    with pytest.raises(ValueError, match=r"options differ.*lr: 0\.001 -> 0\.002.*centre_loss: 'none' -> 'turns'"):
        train(cfg(tmp_path, "cut", epochs=3, lr=2e-3, centre_loss="turns"), resume=True, progress=False)
    # where it writes and how many threads may change
    train(cfg(tmp_path, "cut", epochs=3, threads=2), resume=True, progress=False)


def test_resume_checks_options_the_checkpoint_predates_or_does_not_know(tmp_path):
    """A checkpoint written before an option existed ran at its default (a new value was accepted);
    an option this code does not know is named; a file with no saved options is refused in one
    line (it was a KeyError, 'a bug')."""
    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=1), progress=False)
    last = tmp_path / "cut" / "last.pt"
    p = torch.load(last, weights_only=True)
    del p["extra"]["train_config"]["ml_pos_weight"]
    p["extra"]["train_config"]["future_option"] = 7
    torch.save(p, last)
    with pytest.raises(ValueError, match=r"ml_pos_weight: 1\.0 -> 3\.0.*future_option: 7 -> \(unknown"):
        train(cfg(tmp_path, "cut", epochs=3, ml_pos_weight=3.0), resume=True, progress=False)
    p["extra"] = {}
    torch.save(p, last)
    with pytest.raises(ValueError, match=r"not a checkpoint of tracenet train"):
        train(cfg(tmp_path, "cut", epochs=3), resume=True, progress=False)


def test_resume_with_other_labels_is_refused(tmp_path):
    """The labels' path may change on --resume (a moved folder), what they say may not: here
    tracenet label "re-ran" and one frame lost its label."""
    import shutil

    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=1), progress=False)
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path / "labels", moved)
    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=2, labels=str(moved / "labels-index.json")), resume=True,
          progress=False)
    rows = next(moved.glob("*/labels.jsonl"))
    rows.write_text("".join(rows.read_text().splitlines(keepends=True)[1:]))
    with pytest.raises(ValueError, match=r"labels in \S+ are not those the run was trained on"):
        train(cfg(tmp_path, "cut", epochs=3, labels=str(moved / "labels-index.json")), resume=True, progress=False)


def test_whole_frames_from_drives_of_two_sizes_are_refused_before_training(tmp_path):
    # full_batch stacks whole frames into one tensor: before, a numpy error at some later step
    a = json.loads(make_labelled_drives(tmp_path / "a").read_text())
    b = json.loads(make_labelled_drives(tmp_path / "b", width=336).read_text())
    b["drives"][0]["name"] = "drive_1"
    for idx, root in ((a, tmp_path / "a"), (b, tmp_path / "b")):
        for e in idx["drives"]:
            e["labels"] = str(root / "labels" / e["labels"])
    index = tmp_path / "labels-index.json"
    index.write_text(json.dumps({**a, "drives": a["drives"] + b["drives"]}))
    with pytest.raises(ValueError, match=r"one frame size: \S+/a/drive_0 is 320x240, \S+/b/drive_0 is 336x240"):
        train(cfg(tmp_path, "mixed", labels=str(index), full_frames=2, val_fraction=0.0), progress=False)


def test_checkpoint_ships_the_weight_average_and_resume_is_exact(tmp_path):
    full = train(cfg(tmp_path, "full", epochs=3, ema_decay=0.9), progress=False)
    p = read_payload(full)
    trained, shipped = p["extra"]["trained_weights"], p["model"]
    assert p["extra"]["weight_average"]["updates"] == 6
    assert any(not torch.equal(trained[k], shipped[k]) for k in shipped if shipped[k].is_floating_point())
    train(cfg(tmp_path, "cut", epochs=3, ema_decay=0.9, _stop_after_epochs=1), progress=False)
    resumed = train(cfg(tmp_path, "cut", epochs=3, ema_decay=0.9), resume=True, progress=False)
    r = read_payload(resumed)
    for k in shipped:
        assert torch.equal(shipped[k], r["model"][k]), k
        assert torch.equal(trained[k], r["extra"]["trained_weights"][k]), k


def test_bad_branches_rejected(tmp_path):
    with pytest.raises(ValueError, match="branches"):
        cfg(tmp_path, "x", branches="T+Q").branch_names()


@pytest.mark.slow
def test_ddp_two_cpu_processes_agree(tmp_path):
    """torchrun with 2 gloo processes: rank 0's checkpoint equals rank 1's in-memory replica."""
    import json

    c = cfg(tmp_path, "ddp", epochs=1)
    script = tmp_path / "ddp_train.py"
    # Each rank saves its own replica after training, so the test can compare them.
    script.write_text(r"""
import json, os, sys, torch
import train.trainer as T
cfg = T.TrainConfig(**json.loads(sys.argv[1]))
import torch.distributed as dist
real_destroy = dist.destroy_process_group
def keep(*a, **k):
    pass
dist.destroy_process_group = keep
captured = {}
real_ddp = torch.nn.parallel.DistributedDataParallel
def wrap(m, *a, **k):
    captured["m"] = m
    return real_ddp(m, *a, **k)
torch.nn.parallel.DistributedDataParallel = wrap
real_loss = T.TraceNetLoss
def loss(*a, **k):
    captured["loss"] = real_loss(*a, **k)
    return captured["loss"]
T.TraceNetLoss = loss
T.train(cfg, progress=False)
torch.save(captured["m"].state_dict(), os.path.join(cfg.out, f"rank{os.environ['RANK']}.pt"))
with open(os.path.join(cfg.out, f"balancer{os.environ['RANK']}.json"), "w") as f:
    json.dump(captured["loss"].balancer.ema, f)
real_destroy()
""")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.getcwd())
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port",
                        "29533", str(script), json.dumps(c.__dict__)], capture_output=True, text=True, env=env,
                       timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    r0 = torch.load(tmp_path / "ddp" / "rank0.pt")
    r1 = torch.load(tmp_path / "ddp" / "rank1.pt")
    # Parameters agree (DDP averages the gradients); BatchNorm running statistics are each
    # replica's own between forwards (DDP broadcasts rank 0's at the start of every forward).
    params = [k for k in r0 if "running_" not in k and "num_batches" not in k]
    assert len(params) > 10
    for k in params:
        assert torch.allclose(r0[k], r1[k], atol=1e-6), k
    saved = read_payload(tmp_path / "ddp" / "last.pt")["model"]
    assert all(torch.equal(saved[k], r0[k]) for k in saved)
    # the loss balance is the processes' common one (each kept its own before), so the
    # checkpoint's balancer is every process's and a resume gives each what it had
    b0, b1 = (json.loads((tmp_path / "ddp" / f"balancer{r}.json").read_text()) for r in (0, 1))
    assert set(b0) == {"ml", "distance", "top1"} and all(b0[k] is not None for k in b0)
    assert b0 == b1


def test_frozen_blocks_do_not_change(tmp_path):
    from train.model.config import TraceNetConfig
    from train.model.tracenet import build_model
    from train.trainer import backbone_blocks

    torch.manual_seed(0)
    init = build_model(TraceNetConfig(**TINY), load_pretrained=False).state_dict()
    trained = weights(train(cfg(tmp_path, "frozen", epochs=1, freeze_blocks=2), progress=False))
    model = build_model(TraceNetConfig(**TINY), load_pretrained=False)
    names = {id(p): n for n, p in model.named_parameters()}
    names.update({id(b): n for n, b in model.named_buffers()})
    first = backbone_blocks(model.backbone)
    frozen = [names[id(t)] for b in first[:2] for t in [*b.parameters(), *b.buffers()]]
    later = [names[id(p)] for p in first[2].parameters()]
    assert frozen and all(torch.equal(init[k], trained[k]) for k in frozen)
    assert any(not torch.equal(init[k], trained[k]) for k in later)


def _count_calls(monkeypatch, owner, name):
    """Wrap owner.name so each call is counted; returns the list of calls' first arguments."""
    real, calls = getattr(owner, name), []

    def counted(*args, **kwargs):
        calls.append((args, kwargs))
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_zone_negatives_and_pu_prior_train_and_are_recorded(tmp_path, monkeypatch):
    """The opt-in supervisions run end to end, change the weights, and land in the checkpoint;
    each of the two losses is computed on every step (both fold into the ml part, so the weights
    alone would not tell one missing)."""
    from train import losses

    plain = train(cfg(tmp_path, "plain", epochs=1), progress=False)
    zone = _count_calls(monkeypatch, losses, "outside_zone_loss")
    pu = _count_calls(monkeypatch, losses, "pu_risk")
    extra = train(cfg(tmp_path, "extra", epochs=1, zone_negatives=True, pu_prior=0.3, ml_pos_weight=2.0),
                  progress=False)
    steps = cfg(tmp_path, "x").steps_per_epoch
    assert len(zone) == steps and len(pu) == steps
    p = read_payload(extra)
    assert p["extra"]["train_config"]["zone_negatives"] is True
    assert p["extra"]["train_config"]["pu_prior"] == 0.3 and p["extra"]["train_config"]["ml_pos_weight"] == 2.0
    rows = list(csv.DictReader(open(tmp_path / "extra" / "metrics.csv")))
    assert float(rows[0]["loss_ml"]) > 0
    a, b = weights(plain), weights(extra)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))


def test_absence_views_train_from_absences_jsonl_and_are_recorded(tmp_path, monkeypatch):
    """--absence-views draws "A" views from the index's absences.jsonl (none from a held-out
    drive), lands in the checkpoint, and is refused on labels that have no absences."""
    from train import dataset

    with pytest.raises(ValueError, match="has no absences-only frames"):
        train(cfg(tmp_path, "none", epochs=1, absence_views=0.5), progress=False)
    for other in (dict(batch_size=0, full_frames=2), dict(oracle=True)):   # no views, or truth's targets
        with pytest.raises(ValueError, match="not with --batch 0 or --oracle-truth"):
            train(cfg(tmp_path, "none", epochs=1, absence_views=0.5, **other), progress=False)
    index = tmp_path / "labels" / "labels-index.json"
    data = json.loads(index.read_text())
    entry = data["drives"][0]
    rows = [{"frame": f, "t": 0.1 * f, "image": f"images/{f:06d}.png", "turn": "left", "absent": ["straight", "right"]}
            for f in (1, 4)]
    (tmp_path / "labels" / entry["name"] / "absences.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    entry |= {"absences": f"{entry['name']}/absences.jsonl", "absence_frames": 2}
    index.write_text(json.dumps(data))
    drawn = []
    real = dataset.ViewSampler._absence_view
    monkeypatch.setattr(dataset.ViewSampler, "_absence_view",
                        lambda self, rng: drawn.append(1) or real(self, rng))
    ckpt = train(cfg(tmp_path, "abs", epochs=1, absence_views=0.5), progress=False)
    assert 0 < len(drawn) < 2 * 4   # about half of 2 steps x 4 views
    assert read_payload(ckpt)["extra"]["train_config"]["absence_views"] == 0.5
    with pytest.raises(ValueError, match="has no absences-only frames"):
        train(cfg(tmp_path, "held", epochs=1, absence_views=0.5, hold_out=(entry["name"],)), progress=False)


def test_centre_loss_trains_and_is_recorded(tmp_path):
    """--centre-loss: its own balanced loss, in the epoch line's parts, the metrics CSV and the
    learning curves, recorded in the checkpoint; the weights differ from a plain run's."""
    plain = train(cfg(tmp_path, "plain", epochs=1), progress=False)
    centred = train(cfg(tmp_path, "centre", epochs=1, centre_loss="all"), progress=False)
    p = read_payload(centred)
    assert p["extra"]["train_config"]["centre_loss"] == "all"
    assert "centre" in p["extra"]["balancer"]["names"]
    rows = list(csv.DictReader(open(tmp_path / "centre" / "metrics.csv")))
    assert 0 < float(rows[0]["loss_centre"]) < 10
    assert "loss_centre" not in next(csv.DictReader(open(tmp_path / "plain" / "metrics.csv")))
    a, b = weights(plain), weights(centred)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))
    head = train(cfg(tmp_path, "head", epochs=1, centre_loss="all", centre_head_only=True), progress=False)
    assert read_payload(head)["extra"]["train_config"]["centre_head_only"] is True
    c = weights(head)
    assert any(not torch.equal(b[k], c[k]) for k in b if k.startswith("attention."))
    # --centre-head: the centre loss trains the centre maps; recorded in the model's config
    own = train(cfg(tmp_path, "own", epochs=1, centre_loss="all", model={**TINY, "centre_head": True}), progress=False)
    assert read_payload(own)["model_args"]["centre_head"] is True
    assert "centre" not in read_payload(own)["extra"]["balancer"]["names"]   # kept out of the balancing
    d = weights(own)
    assert any(k.startswith("centre.") for k in d) and not any(k.startswith("centre.") for k in a)


def test_whole_frames_train_beside_the_views_and_are_recorded(tmp_path, monkeypatch):
    """--full-frames (here with --global-context): whole frames join each step's multi-label loss,
    move the weights, land in the checkpoint; under torchrun (WORLD_SIZE > 1) the option is
    refused before anything starts."""
    from train.dataset import ViewSampler

    model = {**TINY, "photometric_norm": "standardise", "global_context": True}
    plain = train(cfg(tmp_path, "plain", epochs=1, model=model), progress=False)   # the same net, views only
    batches = _count_calls(monkeypatch, ViewSampler, "full_batch")
    whole = train(cfg(tmp_path, "whole", epochs=1, full_frames=2, model=model), progress=False)
    assert len(batches) == cfg(tmp_path, "x").steps_per_epoch and all(c[0][2] == 2 for c in batches)
    assert read_payload(whole)["extra"]["train_config"]["full_frames"] == 2
    assert read_payload(whole)["model_args"]["global_context"] is True
    a, b = weights(plain), weights(whole)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))
    assert b["context.net.weight"].abs().max() > 0   # the zero-initialised context head learnt
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(ValueError, match="--full-frames runs in one process only"):
        train(cfg(tmp_path, "ddp", full_frames=1), progress=False)
    assert not (tmp_path / "ddp").exists()


def test_photometric_norm_trains_with_frame_statistics_and_is_recorded(tmp_path, monkeypatch):
    """--photometric-norm: the sampler hands the model frame statistics, validation gives them
    too, and the checkpoint rebuilds a model that normalises."""
    from train.checkpoint import load_checkpoint
    from train.model.photometric import PhotometricNorm

    make_labelled_drives(tmp_path, n_drives=2)  # two 50-frame blocks: one is held out for validation
    calls = _count_calls(monkeypatch, PhotometricNorm, "forward")
    last = train(cfg(tmp_path, "photo", epochs=1, augment="light",
                     model={**TINY, "photometric_norm": "standardise"}), progress=False)
    # every pass, training and validation, got frame statistics: without them it would fall back
    # to each view's own, quietly (the robot normalises with the whole frame's)
    stats = [c[1].get("stats", c[0][2] if len(c[0]) > 2 else None) for c in calls]
    assert len(stats) > cfg(tmp_path, "x").steps_per_epoch and all(st is not None for st in stats)
    assert read_payload(last)["model_args"]["photometric_norm"] == "standardise"
    net = load_checkpoint(last)[0]
    assert net.photometric.mode == "standardise"
    rows = list(csv.DictReader(open(tmp_path / "photo" / "metrics.csv")))
    assert float(rows[0]["loss_ml"]) > 0 and 0.0 <= float(rows[0]["val_top1"]) <= 1.0


def test_cli_rejects_an_unknown_photometric_mode(tmp_path):
    index = make_labelled_drives(tmp_path)
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "train", str(index), "--out", str(tmp_path / "o"),
                        "--photometric-norm", "histogram"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr.startswith("error: --photometric-norm 'histogram'"), r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "o").exists()


def test_cli_rejects_a_non_positive_pos_weight(tmp_path):
    index = make_labelled_drives(tmp_path)
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "train", str(index), "--out", str(tmp_path / "o"),
                        "--ml-pos-weight", "0"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr.startswith("error: --ml-pos-weight must be positive"), r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("option, value, message", [("--full-frames", "-1", "--full-frames must be >= 0"),
                                                     ("--extra-anchor", "1.5", "--extra-anchor must be in [0, 1]"),
                                                     ("--absence-views", "1", "--absence-views must be in [0, 1)"),
                                                     ("--view-size", "300", "--view-size must be a multiple of 16"),
                                                     ("--batch", "0", "--batch must be >= 1, or 0 with --full-frames N"),
                                                     ("--teacher", "missing.onnx", "--teacher missing.onnx: no such file"),
                                                     ("--teacher-band", "0.9 0.1", "--teacher-band 0.9 0.1: need 0 <= LO < HI"),
                                                     ("--centre-loss", "left", "--centre-loss 'left': use none, turns, all"),
                                                     ("--centre-weight", "0", "--centre-weight must be positive"),
                                                     ("--centre-head-only", "", "--centre-head-only needs --centre-loss"),
                                                     ("--centre-head", "", "--centre-head needs --centre-loss"),
                                                     ("--centre-head-grad", "", "--centre-head-grad needs --centre-head"),
                                                     ("--epochs", "0", "--epochs must be >= 1, got 0"),
                                                     ("--steps", "-1", "--steps must be >= 1, got -1"),
                                                     ("--lr", "0", "--lr must be positive, got 0.0")])
def test_cli_rejects_bad_whole_frame_and_anchor_options(tmp_path, option, value, message):
    index = make_labelled_drives(tmp_path)
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "train", str(index), "--out", str(tmp_path / "o"),
                        option, *value.split()], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr.startswith(f"error: {message}"), r.stderr
    assert not (tmp_path / "o").exists()


def test_batchnorm_frozen_neither_uses_nor_updates_batch_statistics():
    from train.trainer import batchnorm_frozen

    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 1), torch.nn.BatchNorm2d(4), torch.nn.BatchNorm2d(4).eval())
    net.train()
    net[2].eval()                      # a frozen block's BatchNorm stays in eval mode after the block
    before = net[1].running_mean.clone()
    x = torch.randn(2, 3, 8, 8) * 5 + 3
    with batchnorm_frozen(net):
        y = net(x)
        assert not net[1].training
    assert torch.equal(net[1].running_mean, before)            # running statistics untouched
    with torch.no_grad():
        expected = net[2](torch.nn.functional.batch_norm(net[0](x), net[1].running_mean, net[1].running_var,
                                                         net[1].weight, net[1].bias, False))
    assert torch.allclose(y, expected, atol=1e-6)              # normalised with the running ones
    assert net[1].training and not net[2].training             # modes restored as they were
    net(x)
    assert not torch.equal(net[1].running_mean, before)        # outside the block: train mode again


def test_whole_frames_only_oracle_trains_on_every_truth_frame(tmp_path, capsys):
    """--oracle-truth --batch 0 --full-frames N: no views, every frame of the training drives
    (labelled or not) on its truth, the multi-label branch only; without --full-frames, refused."""
    from train.dataset import FrameStore, truth_examples
    from train.labels.labelset import read_labels

    make_labelled_drives(tmp_path, truth=True, unlabelled_tail=3)
    plain = train(cfg(tmp_path, "plain", epochs=1), progress=False)
    whole = train(cfg(tmp_path, "whole", epochs=1, batch_size=0, full_frames=2, oracle=True), progress=False)
    rows = list(csv.DictReader(open(tmp_path / "whole" / "metrics.csv")))
    assert float(rows[0]["loss_ml"]) > 0 and rows[0]["loss_distance"] == "" and rows[0]["loss_top1"] == ""
    a, b = weights(plain), weights(whole)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("attention."))
    labelled = sum(len(r) for _, r in read_labels(tmp_path / "labels" / "labels-index.json"))
    drives = FrameStore([p for p, _ in read_labels(tmp_path / "labels" / "labels-index.json")]).drives
    pool = truth_examples(drives, range(len(drives)), skip={(0, 0)})   # the tiny run validates on nothing
    assert len(pool) == sum(len(d.truth) for d in drives) - 1 > labelled   # unlabelled frames are in the pool
    import re

    used = int(re.search(r"whole frames from (\d+) frames of the training drives on their truth",
                         capsys.readouterr().out).group(1))
    assert labelled < used <= len(pool) + 1   # every frame but the validation frames
    with pytest.raises(ValueError, match="--batch 0 trains on whole frames only"):
        train(cfg(tmp_path, "none", batch_size=0), progress=False)


@pytest.mark.parametrize("edit, message", [
    ("past_end", "labels.jsonl:12: frame 20: "),
    ("other_image", "labels.jsonl:3: frame 2 is 'images/000009.png' here and 'images/000002.png' in "),
    ("frame_count", "labelled with 99 frames, the drive has 12 now (re-run tracenet label)"),
    # the localiser re-run on the same frames: every frame still matches, the poses do not
    ("poses_changed", "poses.txt has changed since it was labelled (re-run tracenet label)")])
def test_labels_that_do_not_match_their_drive_are_refused_before_training(tmp_path, edit, message):
    """A drive re-recorded or re-imported after `tracenet label`: a label past its last frame, a
    label whose image is another frame's, an index whose frame count is not the drive's ->
    one line naming the labels file (and line), before any step."""
    index = make_labelled_drives(tmp_path)
    labels = next(tmp_path.rglob("labels.jsonl"))
    lines = labels.read_text().splitlines()
    if edit == "past_end":
        lines[-1] = json.dumps({**json.loads(lines[-1]), "frame": 20})
    elif edit == "other_image":
        lines[2] = json.dumps({**json.loads(lines[2]), "image": "images/000009.png"})
    elif edit == "frame_count":
        idx = json.loads(index.read_text())
        idx["drives"][0]["frames"] = 99
        index.write_text(json.dumps(idx))
    else:
        from pathlib import Path

        poses = Path(json.loads(index.read_text())["drives"][0]["drive"]) / "poses.txt"
        poses.write_text("# localiser re-run\n" + poses.read_text())
    labels.write_text("\n".join(lines) + "\n")
    r = subprocess.run([sys.executable, "-m", "tracenet.cli", "train", str(index), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr.startswith("error: ") and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_second_training_into_the_same_folder_is_refused_and_the_first_untouched(tmp_path):
    from runtime.files import FolderInUse, folder_lock

    first = train(cfg(tmp_path, "busy", epochs=1), progress=False)
    before = first.read_bytes()
    with folder_lock(tmp_path / "busy", "training"):   # as a running training holds it
        with pytest.raises(FolderInUse, match="busy: in use by another training"):
            train(cfg(tmp_path, "busy", epochs=1), resume=True, progress=False)
    assert first.read_bytes() == before


def test_a_fresh_run_into_a_folder_holding_a_run_is_refused_unless_overwrite(tmp_path):
    """A forgotten --resume must not overwrite a run epoch by epoch; --overwrite replaces it
    whole (the old checkpoint first, so a kill in the new run's first epoch cannot resume it)."""
    first = train(cfg(tmp_path, "run", epochs=2), progress=False)
    before = first.read_bytes()
    with pytest.raises(ValueError, match=r"run: holds a training run \(last.pt, epoch 2 of 2\); --resume"):
        train(cfg(tmp_path, "run", epochs=1, seed=5), progress=False)
    assert first.read_bytes() == before
    # a typo found after the old run's checks must not cost it
    with pytest.raises(ValueError, match="--hold-out nope: no such drive"):
        train(cfg(tmp_path, "run", epochs=1, hold_out=("nope",)), overwrite=True, progress=False)
    assert first.read_bytes() == before
    # half-written metrics / plot from a killed run go too
    (tmp_path / "run" / ".metrics.csv.ab12cd34.tmp").write_text("epoch\n")
    (tmp_path / "run" / ".learning-curves.png.ab12cd34.png").write_bytes(b"\x89PNG")
    replaced = train(cfg(tmp_path, "run", epochs=1, seed=5), overwrite=True, progress=False)
    fresh = train(cfg(tmp_path, "other", epochs=1, seed=5), progress=False)
    a, b = weights(replaced), weights(fresh)
    assert read_payload(replaced)["epoch"] == 0 and all(torch.equal(a[k], b[k]) for k in a)
    assert [r["epoch"] for r in csv.DictReader(open(tmp_path / "run" / "metrics.csv"))] == ["1"]
    assert not [p.name for p in (tmp_path / "run").iterdir() if p.name.startswith(".") and p.name != ".lock"]


def test_resume_with_overwrite_continues_this_run_and_replaces_another(tmp_path):
    """`--resume --overwrite` (what tracenet demo passes): the same run killed after an epoch
    continues to the uninterrupted result; a run of other options is replaced by a fresh one."""
    train(cfg(tmp_path, "cut", epochs=3, _stop_after_epochs=1), progress=False)
    resumed = train(cfg(tmp_path, "cut", epochs=3), resume=True, overwrite=True, progress=False)
    full = train(cfg(tmp_path, "full", epochs=3), progress=False)
    a, b = weights(resumed), weights(full)
    assert read_payload(resumed)["epoch"] == 2 and all(torch.equal(a[k], b[k]) for k in a)
    replaced = train(cfg(tmp_path, "cut", epochs=1, lr=2e-3), resume=True, overwrite=True, progress=False)
    fresh = train(cfg(tmp_path, "fresh", epochs=1, lr=2e-3), progress=False)
    a, b = weights(replaced), weights(fresh)
    assert read_payload(replaced)["epoch"] == 0 and all(torch.equal(a[k], b[k]) for k in a)
    assert [r["epoch"] for r in csv.DictReader(open(tmp_path / "cut" / "metrics.csv"))] == ["1"]
