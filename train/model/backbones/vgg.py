"""VGG16 forepart (the paper's backbone): conv1_1 ... conv4_3 and pool4, stride 16, 512 channels.

Reading of the paper: "VGG16-forepart" with attention cells of 16x16 pixels.  conv4_3 comes
after three pools (stride 8), so we keep pool4 as well to reach stride 16.  The layers are
built from a cfg table exactly like torchvision's vgg.py (`cfgs` / `make_layers`), and the
Sequential is named `features` with torchvision's indices, so a torchvision VGG16 state dict
maps key for key (features.0 ... features.21; pool4 is features.23 and has no weights).

Pools use ceil_mode=True so every backbone returns ceil(H/16) x ceil(W/16) cells (see the
interface in backbones/__init__.py).  Offset: each 2x2/2 pool centres output i on inputs
2i, 2i+1 (centre 2i + 0.5) and the 3x3 pad-1 convs keep centres, so four pools give
0.5 * (1 + 2 + 4 + 8) = 7.5.
"""
from __future__ import annotations

import torch.nn as nn

from .weights import copy_mapped, read_state_dict

# "M" = 2x2 max pool, stride 2.  torchvision cfg "D" up to and including pool4.
CFGS = {
    "vgg16_stride16": [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M"],
}


def make_layers(cfg: list) -> nn.Sequential:
    layers, c_in = [], 3
    for v in cfg:
        if v == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2, ceil_mode=True))
        else:
            layers += [nn.Conv2d(c_in, v, kernel_size=3, padding=1), nn.ReLU(inplace=True)]
            c_in = v
    return nn.Sequential(*layers)


class VGGForepart(nn.Module):
    stride = 16
    offset = 7.5

    def __init__(self, cfg_name: str = "vgg16_stride16"):
        super().__init__()
        cfg = CFGS[cfg_name]
        self.features = make_layers(cfg)
        self.out_channels = [v for v in cfg if v != "M"][-1]
        self.pretrained = None
        for m in self.modules():  # torchvision's VGG init
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x):  # (N, 3, H, W) -> (N, 512, ceil(H/16), ceil(W/16))
        return self.features(x)


def torchvision_key_map(net: VGGForepart) -> dict:
    """{our key: torchvision vgg16 key}; identical indices by construction, listed explicitly."""
    return {k: k for k in net.state_dict()}  # features.{0,2,5,...,21}.{weight,bias}


def load_torchvision_vgg16(net: VGGForepart, path) -> int:
    """Load conv1_1..conv4_3 from a torchvision-format VGG16 state dict file (classifier ignored)."""
    n = copy_mapped(net, read_state_dict(path), torchvision_key_map(net), where=str(path))
    net.pretrained = f"file:{path}"
    return n


def build_vgg16(cfg, load_pretrained: bool = True) -> VGGForepart:
    net = VGGForepart()
    if cfg.pretrained in (None, ""):
        return net
    if cfg.pretrained == "imagenet":
        from runtime.errors import TraceNetError
        raise TraceNetError("vgg16 has no packaged ImageNet weights; pass the path of a torchvision "
                            "vgg16 state dict file (e.g. vgg16-397923af.pth) as pretrained")
    if load_pretrained:
        load_torchvision_vgg16(net, cfg.pretrained)
    else:
        net.pretrained = f"file:{cfg.pretrained}"
    return net
