"""Backbone registry: name -> builder; every backbone honours one interface.

The interface (what TraceNet's heads, export and the runtime rely on)
-------------------------------------------------------------------
A backbone is an ``nn.Module`` built by ``build_<name>(cfg, load_pretrained=True)`` where
``cfg`` is a ``train.model.config.TraceNetConfig`` (read ``cfg.width_mult``, ``cfg.pretrained``;
ignore what you do not use).  It has these attributes:

    out_channels: int    channels C of the feature map it returns
    stride: int          always 16 (the paper's 16x16-pixel attention cells)
    offset: float        pixel coordinate of the centre of feature cell (0, 0): cell (i, j)
                         is centred on pixel (x, y) = (16*j + offset, 16*i + offset).  It is
                         the centre of the cell's receptive field, derived from the layers
                         (3x3 pad-1 stride-2 convs centre output i on input 2i, so a net of
                         them has offset 0; 2x2 stride-2 pools centre on 2i + 0.5, so VGG has
                         7.5).  tests/test_model.py checks it against the gradient support.
    pretrained: str|None what the weights were loaded from ("imagenet:<package>",
                         "file:<path>") or None when randomly initialised; set by the builder.

and ``forward(x)`` maps x: (N, 3, H, W) float, already normalised with cfg.mean / cfg.std, to
features (N, C, ceil(H/16), ceil(W/16)).  CEIL, for every backbone: a cell exists for every
16-pixel block that starts inside the image (torch's symmetric k//2 padding on stride-2 convs
gives ceil(H/2); VGG's pools use ceil_mode=True to match).  For H, W multiples of 16 this is
exactly H/16, W/16.

Rules that keep the network fully convolutional and the ONNX graph clean:
  * padding is static and symmetric where possible (Conv2d(padding=k//2)); no size-dependent
    ("TF same") padding, no F.pad computed from x.shape, no Slice/Concat built from shapes.
  * no global pooling, no Linear, nothing that mixes positions beyond the receptive field;
    a crop whose offset is a multiple of 16 must give the same features as the full image
    at the matching cells away from the borders (eval mode).
  * ``cfg.pretrained``: None -> random init.  "imagenet" -> weights that ship inside an
    installed package (found at run time, never downloaded); raise TraceNetError if the
    backbone has none.  Any other string -> a local state-dict file in the backbone's
    reference key layout (torchvision for vgg16 / mobilenetv2), mapped by an explicit table.
    ``load_pretrained=False`` (used when a checkpoint is about to overwrite the weights)
    skips loading but still records cfg.pretrained in ``.pretrained``.

Register a new backbone by adding one line to ``BACKBONES`` ("module:function"); the module is
imported lazily so a broken or absent optional backbone never breaks the others.
"""
from __future__ import annotations

import importlib

from runtime.errors import TraceNetError

BACKBONES = {
    "vgg16": "train.model.backbones.vgg:build_vgg16",
    "mobilenetv2": "train.model.backbones.mobilenetv2:build_mobilenetv2",
    "efficientnet_lite0": "train.model.backbones.efficientnet_lite:build_efficientnet_lite0",
}

STRIDE = 16


def backbone_names() -> tuple:
    return tuple(BACKBONES)


def build_backbone(cfg, load_pretrained: bool = True):
    """Build the backbone named by cfg.backbone and check it honours the interface."""
    try:
        target = BACKBONES[cfg.backbone]
    except KeyError:
        raise TraceNetError(f"unknown backbone {cfg.backbone!r}; choose one of {', '.join(BACKBONES)}") from None
    module_name, fn_name = target.split(":")
    try:
        builder = getattr(importlib.import_module(module_name), fn_name)
    except (ImportError, AttributeError) as e:
        raise TraceNetError(f"backbone {cfg.backbone!r} is not available ({e})") from None
    net = builder(cfg, load_pretrained=load_pretrained)
    for attr in ("out_channels", "stride", "offset"):
        if not hasattr(net, attr):
            raise TypeError(f"backbone {cfg.backbone!r} lacks the interface attribute {attr!r}")
    if net.stride != STRIDE:
        raise TypeError(f"backbone {cfg.backbone!r} has stride {net.stride}; TraceNet needs {STRIDE}")
    if not hasattr(net, "pretrained"):
        net.pretrained = None
    return net
