"""TraceNet hyperparameters: one dataclass, saved inside every checkpoint as 'model_args'.

(The idea of nanoGPT's GPTConfig: the checkpoint carries what is needed to rebuild the net.)
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from runtime.errors import TraceNetError

CLASSES = ("straight", "left", "right")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PHOTOMETRIC_MODES = ("none", "standardise", "grey_world")  # train/model/photometric.py


def mirror_classes(classes=CLASSES) -> tuple:
    """Index, for each class, of the class a left-right mirror image shows (left <-> right)."""
    swap = {"left": "right", "right": "left"}
    names = list(classes)
    return tuple(names.index(swap.get(c, c)) for c in names)


@dataclass
class TraceNetConfig:
    backbone: str = "mobilenetv2"      # "vgg16" | "mobilenetv2" | "efficientnet_lite0"
    width_mult: float = 1.0            # channel multiplier of the light backbones (vgg16 ignores it)
    pretrained: str | None = None      # what the backbone weights started from (see backbones/__init__)
    trunk_blocks: int = 0              # efficientnet_lite0: keep the first N MBConv blocks (0: all 11)
    classes: tuple = CLASSES           # order of the K channels of every head
    view_size: int = 224               # side of a training view; the distance head spans exactly one
    safe_zone_hw: tuple = (90, 160)    # (h, w) box around the attention centre (paper: 90 x 160)
    max_distance_m: float = 15.0       # distance targets lie in [0, max_distance_m]
    threshold: float = 0.9             # class exists if sigmoid(max attention logit) >= threshold
    att_hidden: int = 128              # attention head: 1x1 conv C->att_hidden->K (0: one 1x1 conv C->K)
    dist_reduce: int = 16              # distance head: 1x1 conv C->dist_reduce before the view-sized conv
    dist_hidden: int = 64              # ... view-sized valid conv dist_reduce->dist_hidden, then 1x1 ->K
    top1_hidden: int = 0               # top-1 head: pooled C (->top1_hidden) ->K; 0: one Linear
    mean: tuple = IMAGENET_MEAN        # input normalisation of 0..1 RGB pixels
    std: tuple = IMAGENET_STD
    photometric_norm: str = "none"     # per-frame normalisation before the backbone (model/photometric.py)
    global_context: bool = False       # attention maps + a per-image bias from the mean of all cells (heads.ContextHead)
    row_position: bool = False         # attention head also sees each cell's height above the frame's bottom (heads.AttentionHead)
    centre_head: bool = False          # a second set of K maps, on detached features, that only says where (model/tracenet.py)

    def __post_init__(self):
        for name in ("classes", "safe_zone_hw", "mean", "std"):  # JSON/YAML give lists
            setattr(self, name, tuple(getattr(self, name)))
        if self.view_size % 16:
            raise TraceNetError(f"view_size {self.view_size} is not a multiple of the stride 16")
        zh, zw = self.safe_zone_hw
        if not (0 < zh < self.view_size and 0 < zw < self.view_size):
            raise TraceNetError(f"safe zone {self.safe_zone_hw} must be smaller than the view {self.view_size}")
        if self.trunk_blocks and self.backbone != "efficientnet_lite0":
            raise TraceNetError(f"trunk_blocks applies to efficientnet_lite0 only, not {self.backbone}")
        if self.photometric_norm not in PHOTOMETRIC_MODES:
            raise TraceNetError(f"photometric_norm must be one of {', '.join(PHOTOMETRIC_MODES)}, "
                                f"not {self.photometric_norm!r}")
        if self.width_mult <= 0:
            raise TraceNetError(f"width_mult must be positive, got {self.width_mult}")

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "TraceNetConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise TraceNetError(f"model config has unknown field(s) {', '.join(unknown)} "
                                "(written by another version of TraceNet?)")
        return cls(**d)
