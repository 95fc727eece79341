"""TraceNet model: shapes, the stride-16 ceil convention, the receptive-field offset, fully
convolutional behaviour, the distance head's window geometry, the layout contract, and
loading torchvision-format weights."""
from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch

from runtime.decode import decode, distance_column
from runtime.errors import TraceNetError
from runtime.layout import parse_layout
from train.model import CLASSES, TraceNetConfig, build_model
from train.model.backbones import build_backbone
from train.views import PartialLabel, standard_view

torch.set_num_threads(1)

LIGHT = ["mobilenetv2"] + (["efficientnet_lite0"] if importlib.util.find_spec(
    "train.model.backbones.efficientnet_lite") else [])
ALL = ["vgg16"] + LIGHT


def calibrate_bn(net, seed=0):
    """Real BatchNorm statistics (a train-mode pass over random views), so that eval mode has
    unit-scale activations; with torchvision's init and default statistics they vanish."""
    g = torch.Generator().manual_seed(seed)
    bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    if not bns:  # vgg16
        return net.eval()
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    net.train()
    with torch.no_grad():
        for _ in range(2):
            net(torch.randn(4, 3, 224, 224, generator=g))
    return net.eval()


def model(backbone, **kw):
    torch.manual_seed(0)
    return calibrate_bn(build_model(TraceNetConfig(backbone=backbone, **kw)))


@pytest.mark.parametrize("backbone", ALL)
def test_shapes_on_a_view_and_on_the_full_frame(backbone):
    net = model(backbone)
    x = torch.randn(1, 3, 314, 628)
    with torch.no_grad():
        view = net(torch.randn(2, 3, 224, 224))
        full = net(x)
        att, dist = net.infer(x)
    assert view["attention"].shape == (2, 3, 14, 14)
    assert view["distance"].shape == (2, 3, 1, 1)
    assert view["top1"].shape == (2, 3) and view["ml"].shape == (2, 3)
    # full frame: 6 rows of top padding -> 320 rows -> 20 cells; ceil(628/16) = 40 columns
    assert full["attention"].shape == (1, 3, 20, 40)
    assert full["distance"].shape == (1, 3, 7, 27)
    assert net.output_hw((314, 628)) == ((20, 40), (7, 27))
    assert torch.equal(view["ml"], view["attention"].amax(dim=(2, 3)))
    assert (full["distance"] >= 0).all()
    assert torch.equal(att, full["attention"]) and torch.equal(dist, full["distance"])


@pytest.mark.parametrize("backbone", ALL)
def test_backbone_returns_ceil_of_h_over_16(backbone):
    bb = build_backbone(TraceNetConfig(backbone=backbone)).eval()
    assert bb.stride == 16
    with torch.no_grad():
        for h, w in [(224, 224), (225, 239), (241, 256), (314, 628)]:
            f = bb(torch.randn(1, 3, h, w))
            assert f.shape == (1, bb.out_channels, -(-h // 16), -(-w // 16)), (h, w)


def rf_support(fn, x, i, j, reps=2):
    """Bounding box (y0, y1, x0, x1) of the pixels whose gradient reaches output cell (i, j)."""
    total = torch.zeros(x.shape[-2:])
    g = torch.Generator().manual_seed(1)
    for _ in range(reps):
        xi = torch.randn(x.shape, generator=g).requires_grad_(True)
        out = fn(xi)
        out[0, :, i, j].sum().backward()
        total += xi.grad.abs().sum(dim=(0, 1))
    rows = torch.nonzero(total.sum(dim=1) > 0).flatten()
    cols = torch.nonzero(total.sum(dim=0) > 0).flatten()
    return int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])


_RF = {}


def receptive_field(backbone):
    """(net, bbox of the support of the centre cell (i, j) on an n x n input, (i, j)), cached."""
    if backbone not in _RF:
        net = model(backbone)
        n = 256 if backbone == "vgg16" else 576  # receptive field 100 px / up to ~340 px
        i = j = n // 32
        _RF[backbone] = net, rf_support(lambda x: net.infer(x)[0], torch.zeros(1, 3, n, n), i, j), (i, j), n
    return _RF[backbone]


def margin_cells(backbone):
    """Cells from a crop's border whose receptive field lies inside the crop."""
    _, (y0, y1, _, _), _, _ = receptive_field(backbone)
    return -(-(y1 - y0 + 1) // 32) + 1


@pytest.mark.parametrize("backbone", ALL)
def test_offset_is_the_centre_of_the_receptive_field(backbone):
    """Cell (i, j) of the attention map is centred on pixel (16 j + offset, 16 i + offset)."""
    net, (y0, y1, x0, x1), (i, j), n = receptive_field(backbone)
    assert y0 > 0 and x0 > 0 and y1 < n - 1 and x1 < n - 1, "receptive field touches the border"
    assert (x0 + x1) / 2 == pytest.approx(16 * j + net.attention_offset)
    assert (y0 + y1) / 2 == pytest.approx(16 * i + net.attention_offset)
    assert net.attention_offset == net.backbone.offset
    if backbone == "vgg16":  # known geometry: 100-pixel receptive field, offset 7.5
        assert (x1 - x0 + 1, net.attention_offset) == (100, 7.5)
    if backbone == "mobilenetv2":  # 267 pixels, offset 0
        assert (x1 - x0 + 1, net.attention_offset) == (267, 0.0)


def test_row_offset_follows_the_top_padding():
    """On a 314-row frame (6 rows of top padding) rows move up by 6 pixels, columns do not."""
    net = model("vgg16")
    y0, y1, x0, x1 = rf_support(lambda x: net.infer(x)[0], torch.zeros(1, 3, 314, 240), 10, 7)
    lay = net.layout((314, 240))
    assert (lay.attention.offset, lay.attention.row_offset) == (7.5, 1.5)
    assert (x0 + x1) / 2 == 16 * 7 + lay.attention.offset
    assert (y0 + y1) / 2 == 16 * 10 + lay.attention.row_offset


def interior_equal(full, crop, dy, dx, margin, rel=1e-4):
    """crop cells (a, b) == full cells (a + dy, b + dx) for cells >= margin from the crop border,
    to rel x the output's scale; and the border cells do differ (the test can fail)."""
    _, _, h, w = crop.shape
    c = crop[..., margin:h - margin, margin:w - margin]
    f = full[..., dy + margin:dy + h - margin, dx + margin:dx + w - margin]
    assert c.numel() > 0
    scale = float(full.abs().max())
    assert scale > 1e-3, "outputs too small for a meaningful comparison"
    torch.testing.assert_close(c, f, atol=rel * scale, rtol=0)
    edge = (crop[..., 0, :] - full[..., dy, dx:dx + w]).abs().max()
    assert float(edge) > 100 * rel * scale  # padding at the crop's top edge changes those cells


def features_and_attention(net, x):
    f = net.backbone(torch.nn.functional.pad(x, (0, 0, net.pad_top(x.shape[-2]), 0)))
    return f, net.attention(f)


@pytest.mark.parametrize("backbone", ALL)
def test_fully_convolutional_crop_matches_full_image(backbone):
    net = model(backbone)
    margin = margin_cells(backbone)  # 5 for vgg16, 10 for mobilenetv2
    if backbone == "vgg16":
        full_hw, crop_box = (320, 384), (48, 64, 224, 256)           # y0, x0, h, w
    else:
        full_hw, crop_box = (16 * (2 * margin + 8), 768), (32, 64, 16 * (2 * margin + 4), 480)
    x = torch.randn(1, 3, *full_hw)
    y0, x0, h, w = crop_box
    with torch.no_grad():
        full = features_and_attention(net, x)
        crop = features_and_attention(net, x[..., y0:y0 + h, x0:x0 + w])
    for a, b in zip(full, crop):  # backbone features, attention logits
        interior_equal(a, b, y0 // 16, x0 // 16, margin)


def test_global_context_starts_as_the_paper_heads_and_is_one_bias_per_class():
    """--global-context: zero-initialised, the net is the paper's; with trained (here random)
    weights, the maps of any input are the paper heads' maps plus one constant per class, and
    that constant depends on the whole input: a crop gets another one than the full image."""
    torch.manual_seed(0)
    plain = calibrate_bn(build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.25)))
    torch.manual_seed(0)
    ctx = calibrate_bn(build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.25, global_context=True)))
    ctx.load_state_dict({**ctx.state_dict(), **plain.state_dict()})
    x = torch.randn(1, 3, 320, 768)
    x[..., :, 400:] += 2.0   # the crop below leaves this brighter part out
    with torch.no_grad():
        assert torch.equal(plain(x)["attention"], ctx(x)["attention"])
        torch.nn.init.normal_(ctx.context.net.weight, 0.0, 0.5)
        terms = []
        for inp in (x, x[..., 32:32 + 224, 64:64 + 320]):
            term = ctx.infer(inp)[0] - plain.infer(inp)[0]        # (1, K, h, w)
            flat = term[0].flatten(1)                             # (K, h*w)
            assert torch.allclose(flat, flat[:, :1].expand_as(flat), atol=1e-5)
            terms.append(flat[:, 0])
    assert (terms[0] - terms[1]).abs().max() > 1e-3


def test_grid_is_anchored_at_the_image_bottom():
    """H = 506 gets 6 rows of top padding; a crop of the bottom 448 rows then lies on the grid."""
    net = model("mobilenetv2")
    x = torch.randn(1, 3, 506, 640)
    assert net.pad_top(506) == 6 and net.pad_top(448) == 0 and net.pad_top(314) == 6
    with torch.no_grad():
        full = features_and_attention(net, x)                    # (1, C, 32, 40): the padded 512 rows
        crop = features_and_attention(net, x[..., 58:, 64:544])  # bottom 448 rows: top 58 = 4*16 - 6
    for a, b in zip(full, crop):
        interior_equal(a, b, 4, 4, margin_cells("mobilenetv2"))


@pytest.mark.parametrize("backbone", ALL)
def test_distance_cell_is_the_view_at_its_window(backbone):
    """distance(full)[i, j] is exactly the distance head on the 14 x 14 feature cells of the view
    whose top-left is (16 j, 16 i - pad); the last row is the view reaching the image bottom."""
    net = model(backbone)
    x = torch.randn(1, 3, 314, 400)
    with torch.no_grad():
        f = net.backbone(torch.nn.functional.pad(x, (0, 0, net.pad_top(314), 0)))
        dist = net.distance(f)
        assert dist.shape == (1, 3, 7, 12)
        for i, j in [(0, 0), (6, 5), (6, 11), (3, 7)]:
            one = net.distance(f[..., i:i + 14, j:j + 14])
            assert one.shape == (1, 3, 1, 1)
            torch.testing.assert_close(dist[..., i, j], one[..., 0, 0], atol=1e-5, rtol=1e-5)
    hd = dist.shape[2]
    # last row's window: padded rows [16*(hd-1), 16*(hd-1) + 224) = image rows [90, 314)
    assert 16 * (hd - 1) - net.pad_top(314) == 314 - 224
    # column j is the standard view centred at u = 16 j + 111.5 (pixel centres at integers), as
    # the decoder and the sampler say
    lay = net.layout((314, 628))
    for j in range(net.output_hw((314, 628))[1][1]):
        u = 16 * j + 111.5
        if 16 * j + 224 <= 628:
            assert distance_column(u, lay, 27) == j
            assert standard_view((314, 628), PartialLabel(0, u, 200.0, 5.0)) == (16 * j, 90)
        else:  # the last column's view sticks out 12 px: the sampler clamps the view at 404, nearest column 25
            assert standard_view((314, 628), PartialLabel(0, u, 200.0, 5.0)) == (404, 90)
            assert distance_column(u, lay, 27) == 25 == round(404 / 16)


def test_layout_round_trips_and_decodes_at_the_cell_centre():
    net = model("mobilenetv2", threshold=0.8)
    lay = net.layout((314, 628), {"checkpoint_sha256": "ab" * 32})
    meta = lay.to_metadata()
    assert all(isinstance(v, str) for v in meta.values())
    back = parse_layout(meta)
    assert back == lay
    assert back.classes == CLASSES and back.threshold == 0.8 and back.input.height == 314
    assert back.distance.window == (224, 224) and back.distance.offset == 111.5
    assert back.distance.row_offset == 111.5 - 6
    assert json.loads(meta["tracenet.provenance"])["backbone"] == "mobilenetv2"
    att = np.full((3, 20, 40), -9.0, np.float32)
    att[1, 12, 5] = 4.0
    dist = np.zeros((3, 7, 27), np.float32)
    dist[1, -1, distance_column(5 * 16 + lay.attention.offset, lay, 27)] = 3.5
    left = decode(att, dist, lay)[1]
    assert left.exists and left.cell == (12, 5)
    assert (left.u, left.v) == (5 * 16 + 0.0, 12 * 16 - 6.0)
    assert left.distance_m == 3.5


def test_small_input_is_refused():
    net = model("mobilenetv2")
    with pytest.raises(ValueError, match="224"):
        net(torch.randn(1, 3, 200, 300))


@pytest.mark.parametrize("width,channels", [(1.0, 96), (0.75, 72), (0.5, 48)])
def test_mobilenet_width(width, channels):
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=width))
    assert net.backbone.out_channels == channels


def test_config_round_trip_and_errors():
    cfg = TraceNetConfig(backbone="vgg16", pretrained="/x/vgg16.pth", att_hidden=0)
    d = cfg.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert TraceNetConfig.from_dict(json.loads(json.dumps(d))) == cfg
    with pytest.raises(TraceNetError, match="n_layer"):
        TraceNetConfig.from_dict({**d, "n_layer": 12})
    with pytest.raises(TraceNetError, match="multiple"):
        TraceNetConfig(view_size=230)
    with pytest.raises(TraceNetError, match="unknown backbone"):
        build_model(TraceNetConfig(backbone="resnet50"))


# --- torchvision-format weights, generated in torchvision's key layout ---------------------

def torchvision_vgg16_keys():
    """torchvision vgg16 (cfg "D") key names, from torchvision's make_layers indexing."""
    cfg_d = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
    keys, idx, c_in = {}, 0, 3
    for v in cfg_d:
        if v == "M":
            idx += 1
        else:
            keys[f"features.{idx}.weight"] = (v, c_in, 3, 3)
            keys[f"features.{idx}.bias"] = (v,)
            c_in, idx = v, idx + 2  # conv, relu
    # the real classifier.0 is (4096, 25088); small here, the loader ignores it anyway
    keys.update({"classifier.0.weight": (16, 32), "classifier.0.bias": (16,), "classifier.6.weight": (10, 16)})
    return keys


def test_vgg16_loads_a_torchvision_state_dict(tmp_path):
    g = torch.Generator().manual_seed(3)
    sd = {k: torch.randn(s, generator=g) for k, s in torchvision_vgg16_keys().items()}
    path = tmp_path / "vgg16-torchvision.pth"
    torch.save(sd, path)
    net = build_model(TraceNetConfig(backbone="vgg16", pretrained=str(path)))
    own = net.backbone.state_dict()
    assert len(own) == 20  # conv1_1 ... conv4_3, weight + bias
    for name in ("features.0.weight", "features.21.weight", "features.21.bias"):  # conv1_1, conv4_3
        assert torch.equal(own[name], sd[name])
    assert "features.24.weight" in sd and "features.24.weight" not in own  # conv5_1 left out
    assert net.backbone.pretrained == f"file:{path}"
    assert net.layout((314, 628)).provenance["pretrained"] == f"file:{path}"
    # without loading (a checkpoint will overwrite), the source is still recorded
    fresh = build_model(TraceNetConfig(backbone="vgg16", pretrained=str(path)), load_pretrained=False)
    assert not torch.equal(fresh.backbone.state_dict()["features.0.weight"], sd["features.0.weight"])
    assert fresh.backbone.pretrained == f"file:{path}"


def test_vgg16_weights_errors(tmp_path):
    sd = {k: torch.zeros(s) for k, s in torchvision_vgg16_keys().items()}
    sd["features.21.weight"] = torch.zeros(512, 256, 3, 3)
    torch.save(sd, tmp_path / "bad.pth")
    with pytest.raises(TraceNetError, match="features.21.weight.*shape"):
        build_model(TraceNetConfig(backbone="vgg16", pretrained=str(tmp_path / "bad.pth")))
    del sd["features.21.weight"]
    torch.save(sd, tmp_path / "missing.pth")
    with pytest.raises(TraceNetError, match="lacks"):
        build_model(TraceNetConfig(backbone="vgg16", pretrained=str(tmp_path / "missing.pth")))
    with pytest.raises(TraceNetError, match="not found"):
        build_model(TraceNetConfig(backbone="vgg16", pretrained=str(tmp_path / "nope.pth")))
    (tmp_path / "text.pth").write_text("not a checkpoint")
    with pytest.raises(TraceNetError, match="cannot read"):
        build_model(TraceNetConfig(backbone="vgg16", pretrained=str(tmp_path / "text.pth")))
    with pytest.raises(TraceNetError, match="no packaged"):
        build_model(TraceNetConfig(backbone="vgg16", pretrained="imagenet"))


def torchvision_mobilenet_v2_key_prefixes():
    """Module names of torchvision's mobilenet_v2 (features.0 ... features.18, classifier.1)."""
    names = ["features.0.0", "features.0.1"]
    idx = 1
    for t, _c, n, _s in [[1, 16, 1, 1], [6, 24, 2, 2], [6, 32, 3, 2], [6, 64, 4, 2],
                         [6, 96, 3, 1], [6, 160, 3, 2], [6, 320, 1, 1]]:
        for _ in range(n):
            sub = ["conv.0.0", "conv.0.1", "conv.1", "conv.2"] if t == 1 else \
                ["conv.0.0", "conv.0.1", "conv.1.0", "conv.1.1", "conv.2", "conv.3"]
            names += [f"features.{idx}.{s}" for s in sub]
            idx += 1
    return names + ["features.18.0", "features.18.1", "classifier.1"]


def test_mobilenetv2_loads_a_torchvision_state_dict(tmp_path):
    net = build_model(TraceNetConfig(backbone="mobilenetv2"))
    own = net.backbone.state_dict()
    g = torch.Generator().manual_seed(4)
    sd = {}
    for prefix in torchvision_mobilenet_v2_key_prefixes():
        idx = int(prefix.split(".")[1]) if prefix.startswith("features.") else 99
        for leaf in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked"):
            key = f"{prefix}.{leaf}"
            if idx <= 13:  # our truncated net has exactly these
                if key in own:
                    sd[key] = torch.randn(own[key].shape, generator=g).to(own[key].dtype)
            elif leaf == "weight":
                sd[key] = torch.randn(8, generator=g)  # layers past stride 16: ignored
    assert set(own) <= set(sd), sorted(set(own) - set(sd))[:3]  # our names are torchvision's
    torch.save(sd, tmp_path / "mobilenet_v2.pth")
    loaded = build_model(TraceNetConfig(backbone="mobilenetv2", pretrained=str(tmp_path / "mobilenet_v2.pth")))
    for k, v in loaded.backbone.state_dict().items():
        assert torch.equal(v, sd[k]), k


def test_row_position_starts_as_the_paper_head_and_follows_the_frame_bottom():
    """--row-position: zero-initialised, the maps are the paper head's; with trained (here random)
    row weights, a crop that shares the frame's bottom edge needs nothing to match the full
    frame, and one cut above it matches only when told its lift (the sampler's targets["lift"])."""
    plain, rows = model("mobilenetv2"), model("mobilenetv2", row_position=True)
    rows.load_state_dict({**rows.state_dict(), **plain.state_dict()}, strict=True)
    margin = margin_cells("mobilenetv2")
    x = torch.randn(1, 3, 16 * (2 * margin + 8), 768)                 # (448, 768)
    y0, x0, h, w = 32, 64, 16 * (2 * margin + 4), 480                 # bottom 32 px above the frame's
    with torch.no_grad():
        assert torch.equal(plain(x)["attention"], rows(x)["attention"])
        torch.nn.init.normal_(rows.attention.row_weight, 0.0, 0.1)
        full = rows(x)["attention"]
        assert (full - plain(x)["attention"]).abs().max() > 1e-2       # the term moves the maps
        bottom = rows(x[..., y0 + 32:, x0:x0 + w])["attention"]        # shares the bottom edge
        lifted = rows(x[..., y0:y0 + h, x0:x0 + w], lift=torch.tensor([32.0]))["attention"]
        unlifted = rows(x[..., y0:y0 + h, x0:x0 + w])["attention"]
    interior_equal(full, bottom, (y0 + 32) // 16, x0 // 16, margin)
    interior_equal(full, lifted, y0 // 16, x0 // 16, margin)
    with pytest.raises(AssertionError):
        interior_equal(full, unlifted, y0 // 16, x0 // 16, margin)


def test_head_only_maps_train_the_attention_head_and_not_the_backbone():
    """forward(head_only_maps=True) (--centre-head-only): the extra maps equal the attention maps,
    and a loss on them reaches the attention head's weights but no backbone weight; the same loss
    on the ordinary maps reaches both."""
    from train.losses import centre_loss

    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.25))
    x = torch.randn(2, 3, 224, 224)
    centre, cls, cells = torch.tensor([[40.0, 180.0], [150.0, 60.0]]), torch.tensor([0, 2]), (16, 8.0, 8.0)
    grads = {}
    for key in ("attention_head", "attention"):
        net.zero_grad(set_to_none=True)
        out = net(x, head_only_maps=True)
        torch.testing.assert_close(out["attention_head"], out["attention"])
        centre_loss(out[key], centre, cls, cells, sigma_px=8.0).backward()
        grads[key] = {part: sum(float(p.grad.abs().sum()) for p in getattr(net, part).parameters() if p.grad is not None)
                      for part in ("backbone", "attention")}
    assert grads["attention_head"]["backbone"] == 0.0 and grads["attention_head"]["attention"] > 0
    assert grads["attention"]["backbone"] > 0 and grads["attention"]["attention"] > 0
    assert "attention_head" not in net(x)


def test_the_centre_head_says_where_and_the_attention_maps_say_whether():
    """cfg.centre_head: the decoded maps take each class's max from the attention maps (the
    class logit is the paper's) and their argmax from the centre maps; the centre loss on the
    centre maps reaches the centre head only, neither the backbone nor the attention head; infer
    gives what the decoder gets."""
    from train.losses import centre_loss

    torch.manual_seed(0)
    net = build_model(TraceNetConfig(backbone="mobilenetv2", width_mult=0.25, centre_head=True))
    torch.nn.init.normal_(net.centre.net[-1].weight, 0.0, 0.5)   # a centre map unlike the attention map
    x = torch.randn(2, 3, 224, 224)
    out = net(x)
    att, cen, dec = out["attention"], out["centre"], out["decoded"]
    torch.testing.assert_close(dec.amax(dim=(2, 3)), att.amax(dim=(2, 3)))
    assert torch.equal(dec.flatten(2).argmax(2), cen.flatten(2).argmax(2))
    assert not torch.equal(dec.flatten(2).argmax(2), att.flatten(2).argmax(2))  # the two maps differ
    net.zero_grad(set_to_none=True)
    centre_loss(out["centre"], torch.tensor([[40.0, 180.0], [150.0, 60.0]]), torch.tensor([0, 2]),
                (16, 8.0, 8.0), sigma_px=8.0).backward()
    grad = {part: sum(float(p.grad.abs().sum()) for p in getattr(net, part).parameters() if p.grad is not None)
            for part in ("backbone", "attention", "centre")}
    assert grad["backbone"] == 0.0 and grad["attention"] == 0.0 and grad["centre"] > 0
    # --centre-head-grad: the same loss reaches the backbone, still not the attention head
    net.zero_grad(set_to_none=True)
    centre_loss(net(x, centre_detached=False)["centre"], torch.tensor([[40.0, 180.0], [150.0, 60.0]]),
                torch.tensor([0, 2]), (16, 8.0, 8.0), sigma_px=8.0).backward()
    assert sum(float(p.grad.abs().sum()) for p in net.backbone.parameters() if p.grad is not None) > 0
    assert all(p.grad is None or float(p.grad.abs().sum()) == 0 for p in net.attention.parameters())
    net.eval()
    with torch.no_grad():
        full = torch.randn(1, 3, 314, 628)
        att_out, _ = net.infer(full)
        again = net(full)
    torch.testing.assert_close(att_out, again["decoded"])
    assert net.layout((314, 628)).provenance["centre_head"] is True
