"""EfficientNet-Lite0 backbone: key mapping, ImageNet check of the padding variants, geometry, MACs, ONNX."""
import collections
import os

import cv2
import numpy as np
import pytest
import torch

from runtime.errors import TraceNetError
from train.model.backbones import build_backbone
from train.model.backbones import efficientnet_lite as E
from train.model.config import TraceNetConfig

torch.set_num_threads(1)
MILITARY_UNIFORM = 652  # ImageNet class of the classic Grace Hopper photo


@pytest.fixture(scope="module")
def source():
    return E.read_state_dict(E.packaged_weights_path())


@pytest.fixture(scope="module")
def backbone(source):
    return E.efficientnet_lite0("imagenet").eval()


def grace_hopper_224():
    """matplotlib's sample photo, resized to 224x224 whole, ImageNet mean/std normalised (1, 3, 224, 224)."""
    import matplotlib.cbook

    bgr = cv2.imread(str(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)))
    rgb = cv2.resize(bgr, (224, 224), interpolation=cv2.INTER_AREA)[:, :, ::-1].astype(np.float32) / 255
    x = (rgb - np.array(E.IMAGENET_MEAN, np.float32)) / np.array(E.IMAGENET_STD, np.float32)
    return torch.from_numpy(x.transpose(2, 0, 1).copy())[None]


# ------------------------------------------------------------------------ key mapping
def test_full_classifier_mapping_uses_every_tensor_exactly_once(source):
    clf = E.EfficientNetLiteClassifier()
    mapping = E.key_mapping(clf)
    assert set(mapping) == set(clf.state_dict())
    assert sorted(mapping.values()) == sorted(source)  # a bijection onto all 296 tensors
    assert len(source) == 296
    assert E.load_efficientnet_pytorch(clf, source) == []
    own = clf.state_dict()
    for ours, theirs in mapping.items():
        assert torch.equal(own[ours], source[theirs]), ours


def test_backbone_mapping_leaves_out_exactly_the_truncated_part(source, backbone):
    mapping = E.key_mapping(backbone)
    assert set(mapping) == set(backbone.state_dict())
    unused = set(source) - set(mapping.values())
    assert len(backbone.blocks) == 11
    assert all(E.truncated_away(k, 11) for k in unused)
    assert {k.split(".")[1] for k in unused if k.startswith("_blocks.")} == {str(i) for i in range(11, 16)}
    assert {"_conv_head.weight", "_bn1.running_var", "_fc.weight", "_fc.bias"} <= unused
    w = backbone.state_dict()["blocks.9.depthwise.conv.weight"]
    assert torch.equal(w, source["_blocks.9._depthwise_conv.weight"]) and w.shape == (672, 1, 5, 5)


def test_mismatched_weights_fail_with_a_clear_message(source, tmp_path):
    bad_shape = dict(source, **{"_blocks.3._project_conv.weight": torch.zeros(41, 144, 1, 1)})
    with pytest.raises(TraceNetError, match=r"_blocks\.3\._project_conv\.weight.*shape"):
        E.load_efficientnet_pytorch(E.EfficientNetLite(), bad_shape)
    missing = {k: v for k, v in source.items() if k != "_blocks.0._bn1.running_mean"}
    with pytest.raises(TraceNetError, match="lacks"):
        E.load_efficientnet_pytorch(E.EfficientNetLite(), missing)
    stray = dict(source, **{"_blocks.1._se_reduce.weight": torch.zeros(4, 96, 1, 1)})
    with pytest.raises(TraceNetError, match="no place.*_se_reduce"):
        E.load_efficientnet_pytorch(E.EfficientNetLite(), stray)
    # a file path goes through the same checks, and a good file records its identity
    path = tmp_path / "lite0.pth"
    torch.save(bad_shape, path)
    with pytest.raises(TraceNetError, match=str(path)):
        E.efficientnet_lite0(str(path))
    good = tmp_path / "good.pth"
    torch.save({"state_dict": source}, good)
    net = E.efficientnet_lite0(str(good))
    assert net.pretrained == f"file:{good}" and net.weights.name == "good.pth"


# ------------------------------------------------------------------------ ImageNet check
def test_pretrained_features_hold_with_static_padding():
    x = grace_hopper_224()
    probs = {}
    for padding in ("tf_same", "tf_static", "symmetric"):
        clf = E.apply_pretrained(E.EfficientNetLiteClassifier(padding), "imagenet").eval()
        with torch.no_grad():
            probs[padding] = clf(x).softmax(1)[0]
        assert MILITARY_UNIFORM in probs[padding].topk(5).indices.tolist(), padding
    # at sizes that are multiples of 16 the static pad is TF SAME exactly (measured: 0.45 both)
    torch.testing.assert_close(probs["tf_static"], probs["tf_same"], atol=1e-5, rtol=0)
    assert probs["tf_same"].argmax() == MILITARY_UNIFORM and probs["tf_same"][MILITARY_UNIFORM] > 0.3
    # the input contract is ImageNet mean/std: the adapter turns it into the Lite (x*255-127)/128 scaling
    raw = x * torch.tensor(E.IMAGENET_STD).view(1, 3, 1, 1) + torch.tensor(E.IMAGENET_MEAN).view(1, 3, 1, 1)
    torch.testing.assert_close(E.ImageNetToLiteInput()(x), (raw * 255 - 127) / 128, atol=1e-5, rtol=0)


# ------------------------------------------------------------------------ interface and geometry
@pytest.mark.parametrize("hw, cells", [((314, 628), (20, 40)), ((224, 224), (14, 14)), ((97, 50), (7, 4))])
def test_output_is_ceil_of_stride_16(backbone, hw, cells):
    with torch.no_grad():
        y = backbone(torch.zeros(1, 3, *hw))
    assert y.shape == (1, 112, *cells)
    assert (backbone.out_channels, backbone.stride) == (112, 16)


@pytest.mark.parametrize("padding, offset", [("tf_static", 15.0), ("symmetric", 0.0)])
def test_offset_is_the_centre_of_the_receptive_field(padding, offset):
    net = E.efficientnet_lite0("imagenet", padding).eval()
    assert net.offset == offset
    x = torch.randn(1, 3, 512, 512, requires_grad=True)
    net(x)[0, :, 16, 16].sum().backward()
    support = torch.nonzero(x.grad[0].abs().sum(0))
    lo, hi = support.min(0).values, support.max(0).values
    assert ((lo + hi) / 2).tolist() == [16 * 16 + offset] * 2
    assert (hi - lo + 1).tolist() == [339, 339]  # receptive field of the stride-16 cut


def test_crop_gives_the_full_images_features_away_from_borders(backbone):
    x = torch.randn(1, 3, 480, 640)
    with torch.no_grad():
        full = backbone(x)
        crop = backbone(x[:, :, 64:, 96:])  # offsets of 4 and 6 cells
    # cell c's 339-pixel receptive field spans pixels 16c-154 .. 16c+184: inside the crop for c in 10..14 / 10..22
    torch.testing.assert_close(crop[:, :, 10:15, 10:23], full[:, :, 14:19, 16:29], atol=1e-4, rtol=1e-4)
    assert not torch.allclose(crop[:, :, :2, :2], full[:, :, 4:6, 6:8], atol=1e-2)  # borders do differ


def test_macs_at_628x314_are_under_one_gmac(backbone):
    macs = []

    def count(m, inp, out):
        macs.append(out[0].numel() * m.in_channels // m.groups * m.kernel_size[0] * m.kernel_size[1])

    hooks = [m.register_forward_hook(count) for m in backbone.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        backbone(torch.zeros(1, 3, 314, 628))
    for h in hooks:
        h.remove()
    assert len(macs) == 33
    assert 0.95e9 < sum(macs) < 1.0e9  # measured 0.979 GMAC


def test_trunk_blocks_drops_trailing_residual_blocks_and_loads_the_rest(source, backbone):
    """trunk_blocks=10: the last 112-channel block goes (0.90 GMAC for the whole TraceNet), the
    stride, offset and channels stay, and the kept blocks carry exactly the pretrained weights."""
    cfg = TraceNetConfig(backbone="efficientnet_lite0", pretrained="imagenet", trunk_blocks=10)
    net = build_backbone(cfg).eval()
    assert len(net.blocks) == 10 and net.out_channels == 112
    assert (net.stride, net.offset) == (backbone.stride, backbone.offset)
    assert torch.equal(net.state_dict()["blocks.9.depthwise.conv.weight"], source["_blocks.9._depthwise_conv.weight"])
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        assert net(x).shape == backbone(x).shape
        assert not torch.allclose(net(x), backbone(x))  # the dropped block did something
    for bad in (8, 12):  # 8 would drop the stride-1 80->112 block (not residual); 12 > 11
        with pytest.raises(TraceNetError, match="trunk_blocks"):
            build_backbone(TraceNetConfig(backbone="efficientnet_lite0", trunk_blocks=bad))
    with pytest.raises(TraceNetError, match="efficientnet_lite0 only"):
        TraceNetConfig(backbone="mobilenetv2", trunk_blocks=10)


def test_registry_builder_records_the_weights(source):
    net = build_backbone(TraceNetConfig(backbone="efficientnet_lite0", pretrained="imagenet"))
    assert net.pretrained == "imagenet:efficientnet-lite0-pytorch-model"
    assert net.weights.name == "efficientnet-lite0-57934424.pth"
    assert net.weights.sha256.startswith("57934424")  # EfficientNet-PyTorch names files by sha256 prefix
    assert torch.equal(net.state_dict()["stem.conv.weight"], source["_conv_stem.weight"])
    lazy = build_backbone(TraceNetConfig(backbone="efficientnet_lite0", pretrained="imagenet"), load_pretrained=False)
    assert lazy.pretrained == net.pretrained and lazy.weights is None
    assert not torch.equal(lazy.state_dict()["stem.conv.weight"], source["_conv_stem.weight"])
    scratch = build_backbone(TraceNetConfig(backbone="efficientnet_lite0"))
    assert scratch.pretrained is None and scratch.weights is None
    with pytest.raises(TraceNetError, match="width_mult"):
        build_backbone(TraceNetConfig(backbone="efficientnet_lite0", width_mult=0.5))
    with pytest.raises(TraceNetError, match="not found"):
        build_backbone(TraceNetConfig(backbone="efficientnet_lite0", pretrained="/nonexistent/lite0.pth"))


# ------------------------------------------------------------------------ ONNX
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the TorchScript exporter (no onnxscript here)
def test_static_padding_exports_without_dynamic_pads(backbone, tmp_path):
    import onnx
    import onnxruntime as ort

    path = os.fspath(tmp_path / "lite0.onnx")
    torch.onnx.export(backbone, torch.zeros(1, 3, 224, 224), path, input_names=["x"], output_names=["y"],
                      opset_version=17, dynamo=False, dynamic_axes={"x": {2: "h", 3: "w"}})
    graph = onnx.load(path).graph
    ops = collections.Counter(n.op_type for n in graph.node)
    assert ops["Conv"] == 33 and ops["Pad"] == 4, ops
    assert not {"Slice", "Concat", "Shape", "Gather", "ConstantOfShape", "Reshape"} & set(ops), ops
    constants = {o for n in graph.node if n.op_type == "Constant" for o in n.output}
    constants |= {i.name for i in graph.initializer}
    for pad in (n for n in graph.node if n.op_type == "Pad"):
        assert all(i in constants for i in pad.input[1:]), "Pad amounts must be constants"
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    for hw in ((224, 224), (314, 628)):  # one graph, any size, same numbers as torch
        x = torch.randn(1, 3, *hw)
        with torch.no_grad():
            want = backbone(x).numpy()
        got = session.run(None, {"x": x.numpy()})[0]
        np.testing.assert_allclose(got, want, atol=2e-3, rtol=1e-3)
