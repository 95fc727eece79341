"""The model contract: what an exported TraceNet ONNX file says about itself.

Export writes these keys into the ONNX file's metadata_props (values are JSON); the runtime
and evaluation parse them by name, one parse function per head, and hard-code nothing
(the idea of openpilot modeld's output_slices).

    tracenet.format        "1"
    tracenet.classes       ["straight", "left", "right"]    order of the K channels (each name once)
    tracenet.input         {"height", "width", "color": "RGB", "layout": "NHWC-uint8" | "NCHW-float",
                            "mean": [3], "std": [3],        (mean/std apply to 0..1 pixels)
                            "photometric_norm": "none" | "standardise" | "grey_world"}
                                                            (per-frame, inside the graph: informative)
    tracenet.head.attention {"output": name, "stride": 16, "offset": 7.5}
    tracenet.head.distance  {"output": name, "stride": 16, "offset": 7.5, "window": [224, 224]}
    tracenet.threshold     0.9
    tracenet.max_distance_m 15.0
    tracenet.provenance    {"checkpoint_sha256", "git", "data", "backbone", ...}

A cell (i, j) of a head with stride s and offset o covers pixel centre (j*s + o, i*s + o_y), where
o_y is the optional "offset_y" (default o): TraceNet anchors its grid to the image bottom (so the
last distance row is the standard view reaching the bottom), which shifts rows but not columns.
For the distance head each cell is the value for a window (view) of `window` pixels whose
top-left corner is at (j*s, i*s + o_y - o) (TraceNet gives the window's centre as its offsets):
the distance for a standard view centred at column u and reaching the image bottom is read at
the last row, column round((u - window_w/2) / s).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from .errors import TraceNetError

FORMAT_VERSION = "1"
REQUIRED_KEYS = ("tracenet.format", "tracenet.classes", "tracenet.input", "tracenet.head.attention",
                 "tracenet.head.distance", "tracenet.threshold", "tracenet.max_distance_m")


class ModelMetadataError(TraceNetError):
    pass


@dataclass(frozen=True)
class InputSpec:
    height: int
    width: int
    color: str = "RGB"
    layout: str = "NCHW-float"  # or "NHWC-uint8": preprocessing folded into the graph
    mean: tuple = (0.485, 0.456, 0.406)
    std: tuple = (0.229, 0.224, 0.225)
    photometric_norm: str = "none"  # done inside the graph after mean/std; the runtime feeds frames as usual


@dataclass(frozen=True)
class AttentionHead:
    output: str
    stride: int
    offset: float
    offset_y: float | None = None  # rows' offset where it differs from the columns'

    @property
    def row_offset(self) -> float:
        return self.offset if self.offset_y is None else self.offset_y


@dataclass(frozen=True)
class DistanceHead:
    output: str
    stride: int
    offset: float
    window: tuple  # (height, width) in pixels
    offset_y: float | None = None

    @property
    def row_offset(self) -> float:
        return self.offset if self.offset_y is None else self.offset_y


@dataclass(frozen=True)
class ModelLayout:
    classes: tuple
    input: InputSpec
    attention: AttentionHead
    distance: DistanceHead
    threshold: float = 0.9
    max_distance_m: float = 15.0
    provenance: dict = field(default_factory=dict)

    def to_metadata(self) -> dict:
        """The metadata_props dict (str -> str) that export writes."""
        a, d, i = self.attention, self.distance, self.input
        att = {"output": a.output, "stride": a.stride, "offset": a.offset}
        dist = {"output": d.output, "stride": d.stride, "offset": d.offset, "window": list(d.window)}
        for head, spec in ((a, att), (d, dist)):
            if head.offset_y is not None:
                spec["offset_y"] = head.offset_y
        return {
            "tracenet.format": FORMAT_VERSION,
            "tracenet.classes": json.dumps(list(self.classes)),
            "tracenet.input": json.dumps({"height": i.height, "width": i.width, "color": i.color,
                                          "layout": i.layout, "mean": list(i.mean), "std": list(i.std),
                                          "photometric_norm": i.photometric_norm}),
            "tracenet.head.attention": json.dumps(att),
            "tracenet.head.distance": json.dumps(dist),
            "tracenet.threshold": json.dumps(self.threshold),
            "tracenet.max_distance_m": json.dumps(self.max_distance_m),
            "tracenet.provenance": json.dumps(self.provenance),
        }


def _load(meta: dict, key: str):
    try:
        return json.loads(meta[key])
    except KeyError:
        raise ModelMetadataError(f"model metadata lacks '{key}' (not a TraceNet export?)") from None
    except (TypeError, json.JSONDecodeError):
        raise ModelMetadataError(f"model metadata '{key}' is not valid JSON") from None


def _int(v, what: str) -> int:
    """An integer that is really one: int() would truncate 16.5 to 16 and take true as 1."""
    if isinstance(v, str):
        return int(v)  # "16" as before; "16.5" is a ValueError
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v != int(v):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(v)


def parse_input(meta: dict) -> InputSpec:
    d = _load(meta, "tracenet.input")
    try:
        spec = InputSpec(_int(d["height"], "height"), _int(d["width"], "width"), str(d.get("color", "RGB")),
                         str(d.get("layout", "NCHW-float")), tuple(map(float, d["mean"])),
                         tuple(map(float, d["std"])), str(d.get("photometric_norm", "none")))
    except (KeyError, TypeError, ValueError) as e:
        raise ModelMetadataError(f"model metadata 'tracenet.input' is malformed ({e})") from None
    if spec.height < 1 or spec.width < 1 or len(spec.mean) != 3 or len(spec.std) != 3 \
            or not all(math.isfinite(v) for v in spec.mean + spec.std) or min(spec.std) <= 0:
        raise ModelMetadataError("model metadata 'tracenet.input' is malformed (height and width must be positive, "
                                 "mean and std three finite numbers, std above 0)")
    if spec.layout not in ("NCHW-float", "NHWC-uint8") or spec.color not in ("RGB", "BGR"):
        raise ModelMetadataError(f"model metadata 'tracenet.input': unknown layout/colour {spec.layout}/{spec.color}")
    return spec


def _offset_y(d: dict):
    return None if d.get("offset_y") is None else float(d["offset_y"])


def _check_head(key: str, head):
    offsets = (head.offset, head.row_offset)
    window = getattr(head, "window", (1, 1))
    if head.stride < 1 or not all(math.isfinite(v) for v in offsets) or min(window) < 1:
        raise ModelMetadataError(f"model metadata '{key}' is malformed (stride and window must be positive, "
                                 "offsets finite)")
    return head


def parse_attention_head(meta: dict) -> AttentionHead:
    d = _load(meta, "tracenet.head.attention")
    try:
        head = AttentionHead(str(d["output"]), _int(d["stride"], "stride"), float(d["offset"]), _offset_y(d))
    except (KeyError, TypeError, ValueError) as e:
        raise ModelMetadataError(f"model metadata 'tracenet.head.attention' is malformed ({e})") from None
    return _check_head("tracenet.head.attention", head)


def parse_distance_head(meta: dict) -> DistanceHead:
    d = _load(meta, "tracenet.head.distance")
    try:
        head = DistanceHead(str(d["output"]), _int(d["stride"], "stride"), float(d["offset"]),
                            (_int(d["window"][0], "window"), _int(d["window"][1], "window")), _offset_y(d))
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise ModelMetadataError(f"model metadata 'tracenet.head.distance' is malformed ({e})") from None
    return _check_head("tracenet.head.distance", head)


def _number(meta: dict, key: str, ok, what: str) -> float:
    """A finite number for key that passes ok, else ModelMetadataError (never a bare TypeError)."""
    v = _load(meta, key)
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(v, bool) or not math.isfinite(x) or not ok(x):
        raise ModelMetadataError(f"model metadata '{key}' is {meta[key]!r}: {what}")
    return x


def _check_classes(classes: list):
    """Each channel one of the CAN contract's directions, once: the filter, the command and the
    affordance frames go by name, so a repeated name would drive one channel as another and an
    unknown one would fail every frame at the packer instead of once at start."""
    from firmware_bridge.protocol import BRANCHES

    if len(set(classes)) != len(classes) or not set(classes) <= set(BRANCHES):
        raise ModelMetadataError(f"model metadata 'tracenet.classes' is {classes}: each name must be one of "
                                 f"{', '.join(BRANCHES)}, at most once")


def parse_layout(meta: dict) -> ModelLayout:
    """Parse an ONNX file's metadata_props (a str -> str dict) into a ModelLayout."""
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise ModelMetadataError(f"model metadata lacks {', '.join(missing)} (not a TraceNet export?)")
    if meta["tracenet.format"] != FORMAT_VERSION:
        raise ModelMetadataError(f"model metadata format {meta['tracenet.format']!r}; this runtime reads {FORMAT_VERSION!r}")
    classes = _load(meta, "tracenet.classes")
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
        raise ModelMetadataError("model metadata 'tracenet.classes' must be a list of names")
    _check_classes(classes)
    prov = _load(meta, "tracenet.provenance") if "tracenet.provenance" in meta else {}
    if not isinstance(prov, dict):
        raise ModelMetadataError("model metadata 'tracenet.provenance' must be a JSON object")
    # 0 is no threshold at all (every sigmoid is >= 0: every direction always drivable), 1 is never met
    threshold = _number(meta, "tracenet.threshold", lambda x: 0.0 < x < 1.0, "must be a probability in (0, 1)")
    max_distance = _number(meta, "tracenet.max_distance_m", lambda x: x > 0.0, "must be a positive number of metres")
    return ModelLayout(tuple(classes), parse_input(meta), parse_attention_head(meta), parse_distance_head(meta),
                       threshold, max_distance, prov)
