"""TraceNet: backbone (stride 16) + attention / distance / top-1 heads, fully convolutional.

Training runs it on 224x224 views; testing on the full image (sliding window for free).

Optional per-frame photometric normalisation (cfg.photometric_norm, model/photometric.py) runs
first, on the unpadded input: with its own statistics on a full frame, with the frame's
statistics (``stats``, from the sampler) on a training view.

Bottom-anchored grid: the distance head's last row must be exactly the standard view, which
reaches the image bottom, so an input whose height H has (H - 224) % 16 != 0 is first padded
at the TOP with pad = (224 - H) % 16 zero rows (zero = the mean colour after normalisation;
6 rows of sky for H = 314; a static Pad in the exported graph).  Rows then shift by -pad
pixels, columns do not: layout() reports offset_y = offset - pad.

Shapes for a view (N, 3, 224, 224) and a full frame (1, 3, 314, 628), K = 3:

    padded     (N, 3, 224, 224)      (1, 3, 320, 628)    pad = 0 / 6 rows on top
    features   (N, C, 14, 14)        (1, C, 20, 40)      C = backbone.out_channels, ceil(./16)
    attention  (N, K, 14, 14)        (1, K, 20, 40)      logits; cell (i, j) centred on
                                                         pixel (16j + o, 16i + o - pad)
    ml         (N, K)                (1, K)              global max of each attention map
    distance   (N, K, 1, 1)          (1, K, 7, 27)       metres; cell (i, j) = the 224 view whose
                                                         top-left pixel is (16j, 16i - pad)
    top1       (N, K)                (1, K)              training only

Centre head (cfg.centre_head, off by default): a second attention head, on detached features,
trained only by the centre loss (train/losses.centre_loss).  The paper's map must peak both where
its class is most evident (its max is the class's logit) and at the attention centre (its argmax
is the decoder's centre); pulled to the centre it loses the first (docs/benchmarks.md, ninth and
tenth stops).  Here the two jobs get two maps, and what the net outputs for the decoder is the
centre map shifted by a constant per class so that its max is the existence map's max
(`centre_fuse`): the class logit is the paper's, the argmax (and so the distance column) the centre
map's, and the output layout, the decoder and the robot are unchanged.

Mirror averaging (`mirror_average`, inference only: `tracenet export --mirror-average`): the
padded input and its left-right mirror run as one batch of 2N; each class's attention map of
the image is shifted by a constant so that its max becomes the mean of the two max logits, the
mirror's left and right swapped (`mirror_fuse`).  Argmax cells and distances stay the image's,
so the output layout and the decoder are unchanged; the class probabilities are the average of
two looks.  Twice the compute.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from runtime.layout import AttentionHead as AttentionLayout
from runtime.layout import DistanceHead as DistanceLayout
from runtime.layout import InputSpec, ModelLayout

from .backbones import build_backbone
from .config import TraceNetConfig, mirror_classes
from .heads import ROW_SCALE, AttentionHead, ContextHead, DistanceHead, Top1Head
from .photometric import PhotometricNorm


def mirror_fuse(att, swap):
    """att (2N, K, h, w): the image's maps then its mirror's -> (N, K, h, w), the image's maps
    with each class's max moved to the mean of both max logits (mirror classes by `swap`)."""
    n = att.shape[0] // 2
    own, mirrored = att[:n], att[n:, swap]                     # (N, K, h, w) each
    own_max = own.amax(dim=(2, 3), keepdim=True)               # (N, K, 1, 1)
    return own + 0.5 * (mirrored.amax(dim=(2, 3), keepdim=True) - own_max)


def centre_fuse(att, centre):
    """att, centre (N, K, h, w) -> the centre maps, each shifted so its max is att's max."""
    return centre + (att.amax(dim=(2, 3), keepdim=True) - centre.amax(dim=(2, 3), keepdim=True))


class TraceNet(nn.Module):
    mirror_average = False  # inference only (module docstring); the exporter sets it on its copy

    def __init__(self, cfg: TraceNetConfig, load_pretrained: bool = True):
        super().__init__()
        self.cfg = cfg
        self.photometric = PhotometricNorm(cfg.photometric_norm, cfg.mean, cfg.std)
        self.backbone = build_backbone(cfg, load_pretrained=load_pretrained)
        c, k = self.backbone.out_channels, cfg.num_classes
        self.stride = self.backbone.stride                  # 16
        self.view_cells = cfg.view_size // self.stride      # 14
        # 1x1 heads keep the backbone's cell centres, so the attention offset is the backbone's.
        self.attention_offset = float(self.backbone.offset)
        # A distance cell stands for a view; its offset is that view's centre pixel.
        self.distance_offset = (cfg.view_size - 1) / 2.0
        self.distance_window = (cfg.view_size, cfg.view_size)
        self.attention = AttentionHead(c, k, cfg.att_hidden, cfg.row_position)
        self.distance = DistanceHead(c, k, self.view_cells, cfg.dist_reduce, cfg.dist_hidden,
                                     cfg.max_distance_m / 2.0)
        self.top1 = Top1Head(c, k, cfg.top1_hidden)
        self.context = ContextHead(c, k) if cfg.global_context else None
        self.centre = AttentionHead(c, k, cfg.att_hidden, cfg.row_position) if cfg.centre_head else None

    def _check_input(self, x):
        h, w = x.shape[-2:]
        if x.dim() != 4 or x.shape[1] != 3 or h < self.cfg.view_size or w < self.cfg.view_size:
            raise ValueError(f"TraceNet needs (N, 3, H, W) with H, W >= {self.cfg.view_size}; "
                             f"got {tuple(x.shape)}")

    def pad_top(self, height: int) -> int:
        """Rows of zeros put above an input of this height to anchor the grid at its bottom."""
        return (self.cfg.view_size - int(height)) % self.stride

    def _prepare(self, x, stats=None):
        if not torch.jit.is_tracing():  # export traces one fixed size; skip the shape checks there
            self._check_input(x)
        x = self.photometric(x, stats)   # identity unless cfg.photometric_norm
        pad = self.pad_top(x.shape[-2])  # a constant for a fixed-size export
        return F.pad(x, (0, 0, pad, 0)) if pad else x  # (N, 3, H + pad, W)

    def forward(self, x, stats=None, lift=None, head_only_maps: bool = False, centre_detached: bool = True) -> dict:
        """x: (N, 3, H, W) normalised float; stats: None or (N, 2, 3) frame statistics
        (photometric.frame_statistics); lift: None or (N,) pixels from each input's bottom edge
        down to its frame's (a view cut above the bottom; for cfg.row_position);
        head_only_maps: also return the maps recomputed on detached features ("attention_head"),
        for a loss that may train the attention head but not the backbone
        -> dict(attention, ml, distance, top1[, attention_head][, centre, decoded]): with
        cfg.centre_head, "centre" are the centre maps (on detached features) and "decoded" what
        infer outputs for the decoder (centre_fuse); centre_detached=False lets the centre loss
        reach the backbone through them (--centre-head-grad)."""
        f = self.backbone(self._prepare(x, stats))  # (N, C, (H+pad)/16, ceil(W/16))
        att = self.attention_maps(f, lift)      # (N, K, h, w)
        out = {"attention": att,
               "ml": att.amax(dim=(2, 3)),      # (N, K) global max pooling
               "distance": self.distance(f),    # (N, K, h - 13, w - 13)
               "top1": self.top1(f)}            # (N, K)
        if head_only_maps:
            out["attention_head"] = self.attention_maps(f.detach(), lift)   # (N, K, h, w), same values
        if self.centre is not None:
            out["centre"] = self.centre(f.detach() if centre_detached else f, self.cell_rows(f, lift))  # (N, K, h, w)
            out["decoded"] = centre_fuse(att, out["centre"])                   # (N, K, h, w)
        return out

    def infer(self, x, stats=None):
        """What is exported: (attention logits (N, K, h, w), distance metres (N, K, hd, wd))."""
        return self.infer_prepared(self._prepare(x, stats))

    def infer_prepared(self, x):
        """infer on an input already through _prepare (the exporter's network starts here)."""
        n = x.shape[0]
        if self.mirror_average:
            x = torch.cat([x, x.flip(3)])                      # (2N, 3, H + pad, W)
        f = self.backbone(x)
        att, dist = self.attention_maps(f), self.distance(f)
        if self.mirror_average:
            att, dist = mirror_fuse(att, list(mirror_classes(self.cfg.classes))), dist[:n]
        if self.centre is not None:   # where from the centre maps (the image's own, not the mirror's)
            att = centre_fuse(att, self.centre(f[:n], self.cell_rows(f[:n])))
        return att, dist

    def cell_rows(self, f, lift=None):
        """(1 or N, 1, h, 1): each cell row's height above the frame's bottom edge, in
        heads.ROW_SCALE units (the grid is anchored at the input's bottom, see pad_top, so row i
        of h lies h - 1 - i cells up, plus a constant the head's bias absorbs); lift (N,) adds
        the pixels between the input's bottom and its frame's.  None without cfg.row_position."""
        if not self.cfg.row_position:
            return None
        h = f.shape[2]
        up = (h - 1 - torch.arange(h, device=f.device, dtype=f.dtype)) * (self.stride / ROW_SCALE)   # (h,)
        up = up.view(1, 1, -1, 1)                                                        # (1, 1, h, 1)
        return up if lift is None else up + lift.to(f.dtype).view(-1, 1, 1, 1) / ROW_SCALE   # (N, 1, h, 1)

    def attention_maps(self, f, lift=None):
        """The attention maps of features f (the exporter calls this too, on full frames)."""
        att = self.attention(f, self.cell_rows(f, lift))   # (N, K, h, w)
        return att if self.context is None else att + self.context(f)   # + (N, K, 1, 1)

    def output_hw(self, input_hw) -> tuple:
        """((h, w) of the attention map, (hd, wd) of the distance map) for an input (H, W)."""
        h = (int(input_hw[0]) + self.pad_top(input_hw[0])) // self.stride
        w = -(-int(input_hw[1]) // self.stride)  # ceil, see backbones/__init__
        return (h, w), (h - self.view_cells + 1, w - self.view_cells + 1)

    def layout(self, input_hw, provenance: dict | None = None) -> ModelLayout:
        """The runtime contract (runtime/layout.py) of this net exported at input (H, W)."""
        cfg, pad = self.cfg, self.pad_top(input_hw[0])
        prov = {"backbone": cfg.backbone, "width_mult": cfg.width_mult,
                "pretrained": self.backbone.pretrained, "view_size": cfg.view_size,
                "global_context": cfg.global_context, "row_position": cfg.row_position,
                "centre_head": cfg.centre_head, "mirror_average": bool(self.mirror_average)}
        prov.update(provenance or {})
        return ModelLayout(
            classes=tuple(cfg.classes),
            input=InputSpec(int(input_hw[0]), int(input_hw[1]), "RGB", "NCHW-float",
                            tuple(cfg.mean), tuple(cfg.std), cfg.photometric_norm),
            attention=AttentionLayout("attention", self.stride, self.attention_offset,
                                      self.attention_offset - pad),
            distance=DistanceLayout("distance", self.stride, self.distance_offset, self.distance_window,
                                    self.distance_offset - pad),
            threshold=float(cfg.threshold), max_distance_m=float(cfg.max_distance_m), provenance=prov)


def build_model(cfg: TraceNetConfig, load_pretrained: bool = True) -> TraceNet:
    return TraceNet(cfg, load_pretrained=load_pretrained)
