"""MobileNetV2 truncated at stride 16 (after the 96-channel stage): the light backbone.

Built from MobileNetV2's `# t, c, n, s` table by one builder.  Module names mirror
torchvision's mobilenet_v2 (features.N, InvertedResidual.conv.M), so at width 1.0 a
torchvision state dict file maps key for key onto features.0 ... features.13.

Geometry: every stride-2 layer is a 3x3 conv with symmetric padding 1, which maps H to
ceil(H/2) and centres output i on input 2i; stride-1 layers keep centres.  Hence
ceil(H/16) cells and offset 0 (cell (i, j) is centred on pixel (16j, 16i)).
"""
from __future__ import annotations

import torch.nn as nn

from runtime.errors import TraceNetError

from .weights import copy_mapped, read_state_dict

# t: expansion, c: output channels (at width 1.0), n: repeats, s: stride of the first repeat.
CFGS = {
    "mobilenetv2_stride16": dict(stem=32, blocks=[
        # t, c, n, s
        [1, 16, 1, 1],
        [6, 24, 2, 2],
        [6, 32, 3, 2],
        [6, 64, 4, 2],
        [6, 96, 3, 1],
    ]),
}


def make_divisible(v: float, divisor: int = 8) -> int:
    """torchvision / TF rounding of channel counts: nearest multiple of 8, never below 90 %."""
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new_v + divisor if new_v < 0.9 * v else new_v


class ConvBNAct(nn.Sequential):
    def __init__(self, c_in, c_out, kernel=3, stride=1, groups=1):
        super().__init__(nn.Conv2d(c_in, c_out, kernel, stride, kernel // 2, groups=groups, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU6(inplace=True))


class InvertedResidual(nn.Module):
    def __init__(self, c_in, c_out, stride, expand):
        super().__init__()
        hidden = int(round(c_in * expand))
        self.use_res = stride == 1 and c_in == c_out
        layers = [ConvBNAct(c_in, hidden, kernel=1)] if expand != 1 else []
        layers += [ConvBNAct(hidden, hidden, stride=stride, groups=hidden),   # depthwise
                   nn.Conv2d(hidden, c_out, 1, bias=False), nn.BatchNorm2d(c_out)]  # linear bottleneck
        self.conv = nn.Sequential(*layers)

    def forward(self, x):
        return x + self.conv(x) if self.use_res else self.conv(x)


class MobileNetV2Forepart(nn.Module):
    stride = 16
    offset = 0.0

    def __init__(self, width_mult: float = 1.0, cfg_name: str = "mobilenetv2_stride16"):
        super().__init__()
        cfg = CFGS[cfg_name]
        c = make_divisible(cfg["stem"] * width_mult)
        layers = [ConvBNAct(3, c, stride=2)]
        for t, c_out, n, s in cfg["blocks"]:
            c_out = make_divisible(c_out * width_mult)
            for i in range(n):
                layers.append(InvertedResidual(c, c_out, s if i == 0 else 1, t))
                c = c_out
        self.features = nn.Sequential(*layers)
        self.out_channels = c
        self.width_mult = width_mult
        self.pretrained = None
        for m in self.modules():  # torchvision's MobileNetV2 init
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x):  # (N, 3, H, W) -> (N, out_channels, ceil(H/16), ceil(W/16))
        return self.features(x)


def torchvision_key_map(net: MobileNetV2Forepart) -> dict:
    """{our key: torchvision mobilenet_v2 key}: same module tree, so same names (features.0..13)."""
    return {k: k for k in net.state_dict()}


def build_mobilenetv2(cfg, load_pretrained: bool = True) -> MobileNetV2Forepart:
    net = MobileNetV2Forepart(cfg.width_mult)
    if cfg.pretrained in (None, ""):
        return net
    if cfg.pretrained == "imagenet":
        raise TraceNetError("mobilenetv2 has no packaged ImageNet weights; pass the path of a torchvision "
                            "mobilenet_v2 state dict file as pretrained, or use efficientnet_lite0")
    if load_pretrained:
        copy_mapped(net, read_state_dict(cfg.pretrained), torchvision_key_map(net), where=str(cfg.pretrained))
    net.pretrained = f"file:{cfg.pretrained}"
    return net
