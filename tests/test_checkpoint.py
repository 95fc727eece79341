"""Checkpoints: round trip, atomic writes, and clear errors for bad files / other architectures."""
from __future__ import annotations

import os

import pytest
import torch

from runtime.errors import TraceNetError
from train.checkpoint import load_checkpoint, read_payload, save_checkpoint
from train.model import TraceNetConfig, build_model

torch.set_num_threads(1)


def small(width=0.5, backbone="mobilenetv2"):
    torch.manual_seed(0)
    cfg = TraceNetConfig(backbone=backbone, width_mult=width, att_hidden=32)
    return build_model(cfg), cfg


def test_round_trip_restores_weights_config_and_optimizer(tmp_path):
    net, cfg = small()
    opt = torch.optim.SGD(net.parameters(), lr=0.1, momentum=0.9)
    net(torch.randn(2, 3, 224, 224))["ml"].sum().backward()
    opt.step()
    path = save_checkpoint(tmp_path / "ckpt.pt", net, cfg, opt, epoch=3, extra={"balancer": {"ema": {"ml": 0.5}}})
    loaded, cfg2, payload = load_checkpoint(path)
    assert cfg2 == cfg and payload["model_args"] == cfg.to_dict()
    assert payload["epoch"] == 3 and payload["extra"]["balancer"]["ema"]["ml"] == 0.5
    assert not loaded.training
    x = torch.randn(1, 3, 314, 628)
    net.eval()
    with torch.no_grad():
        for a, b in zip(net.infer(x), loaded.infer(x)):
            assert torch.equal(a, b)
    opt2 = torch.optim.SGD(loaded.parameters(), lr=0.1, momentum=0.9)
    opt2.load_state_dict(payload["optimizer"])
    assert opt2.state_dict()["state"].keys() == opt.state_dict()["state"].keys()
    assert [f for f in os.listdir(tmp_path) if f != "ckpt.pt"] == []  # no temp files left


def test_wrapped_model_is_saved_without_the_wrapper_prefix(tmp_path):
    net, cfg = small()
    save_checkpoint(tmp_path / "c.pt", torch.nn.DataParallel(net), cfg)
    assert not any(k.startswith("module.") for k in read_payload(tmp_path / "c.pt")["model"])
    load_checkpoint(tmp_path / "c.pt")


def test_failed_write_keeps_the_previous_checkpoint(tmp_path):
    net, cfg = small()
    path = tmp_path / "c.pt"
    save_checkpoint(path, net, cfg, epoch=1)
    before = path.read_bytes()
    with pytest.raises(Exception):
        save_checkpoint(path, net, cfg, epoch=2, extra={"not picklable": lambda: 0})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["c.pt"]


def test_truncated_and_foreign_files_raise_clear_errors(tmp_path):
    net, cfg = small()
    save_checkpoint(tmp_path / "c.pt", net, cfg)
    data = (tmp_path / "c.pt").read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(TraceNetError, match="trunc.pt: cannot read checkpoint, truncated"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(TraceNetError, match="truncated or not a PyTorch file") as e:
        load_checkpoint(tmp_path / "text.pt")
    assert "weights_only" not in str(e.value)  # torch's advice to unpickle code is not passed on
    with pytest.raises(TraceNetError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(TraceNetError, match="is a folder, not a checkpoint file"):
        load_checkpoint(tmp_path)
    import fractions  # a real PyTorch file holding code to run: torch's reason is kept
    torch.save({"model_args": {}, "model": {}, "x": fractions.Fraction(1, 3)}, tmp_path / "code.pt")
    with pytest.raises(TraceNetError, match=r"\(UnpicklingError: .*Unsupported global: .*Fraction") as e:
        load_checkpoint(tmp_path / "code.pt")
    assert "weights_only" not in str(e.value)
    torch.save({"weights": net.state_dict()}, tmp_path / "plain.pt")
    with pytest.raises(TraceNetError, match="not a TraceNet checkpoint"):
        load_checkpoint(tmp_path / "plain.pt")


def test_checkpoint_of_another_architecture_is_refused(tmp_path):
    net, cfg = small()
    payload = read_payload(save_checkpoint(tmp_path / "c.pt", net, cfg))
    # same keys, other widths: a width-1.0 config with width-0.5 weights
    torch.save({**payload, "model_args": {**payload["model_args"], "width_mult": 1.0}}, tmp_path / "w.pt")
    with pytest.raises(TraceNetError, match="do not fit a mobilenetv2 TraceNet.*size mismatch"):
        load_checkpoint(tmp_path / "w.pt")
    # other backbone named in model_args
    torch.save({**payload, "model_args": {**payload["model_args"], "backbone": "vgg16"}}, tmp_path / "v.pt")
    with pytest.raises(TraceNetError, match="do not fit a vgg16 TraceNet.*missing"):
        load_checkpoint(tmp_path / "v.pt")
    # a checkpoint of a different model family (nanoGPT-style model_args)
    torch.save({"model_args": {"n_layer": 12, "n_head": 12}, "model": {}}, tmp_path / "gpt.pt")
    with pytest.raises(TraceNetError, match="unknown field.*n_head"):
        load_checkpoint(tmp_path / "gpt.pt")
    torch.save({**payload, "format": "something-else"}, tmp_path / "fmt.pt")
    with pytest.raises(TraceNetError, match="format"):
        load_checkpoint(tmp_path / "fmt.pt")


def test_pretrained_file_is_not_needed_to_load(tmp_path):
    """A checkpoint records where the backbone started; loading does not re-read that file."""
    net, _ = small()
    cfg = TraceNetConfig(backbone="mobilenetv2", width_mult=0.5, att_hidden=32, pretrained="/nowhere/mnv2.pth")
    save_checkpoint(tmp_path / "c.pt", net, cfg)
    loaded, cfg2, _ = load_checkpoint(tmp_path / "c.pt")
    assert cfg2.pretrained == "/nowhere/mnv2.pth" and loaded.backbone.pretrained == "file:/nowhere/mnv2.pth"
