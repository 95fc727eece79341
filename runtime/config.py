"""The daemon's configuration: /etc/tracenet/runtime.toml, one dataclass per [section].

Every field has a default, so an empty file is a valid configuration (it expects the model at
/var/lib/tracenet/model.onnx and a V4L2 camera at /dev/video0).  Unknown keys, wrong types and
out-of-range values are refused with one line naming the key, e.g.
``runtime.toml: [filter] k = 9 must be in [1, [filter] n (5)]``.

The [can] section is special: besides the few keys this runtime reads itself (CAN_OWN_KEYS),
every key is handed to ``can.Bus(**kwargs)`` unchanged (interface, channel, bitrate, fd, ...).
Keys left out fall back to python-can's own configuration (CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE in the environment, ~/.canrc, /etc/can.conf, or the file named by `config_file`).
docs/runtime.md describes every field; systemd/runtime.toml is the documented default file that
`tracenet install-service` installs (a test checks that it parses to exactly these defaults).
"""
from __future__ import annotations

import math
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI (pyproject.toml adds it)
    import tomli as tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from .errors import TraceNetError

DEFAULT_PATH = Path("/etc/tracenet/runtime.toml")


class ConfigError(TraceNetError):
    pass


@dataclass(frozen=True)
class ModelConfig:
    path: str = "/var/lib/tracenet/model.onnx"  # the exported ONNX file
    sha256: str = ""  # pin: a model whose SHA-256 differs is refused at start ("" = no pin)
    threads: int = 1  # ONNX Runtime intra-op threads (one core for inference, one for the rest)
    providers: tuple = ("CPUExecutionProvider",)  # ONNX Runtime execution providers, in order
    threshold: float = -1.0  # existence threshold; < 0 uses the model's own (tracenet.threshold)
    warmup_runs: int = 3  # inferences on a blank frame at start (first runs are slow)


@dataclass(frozen=True)
class CameraConfig:
    source: str = "/dev/video0"  # V4L2 device, video file, image folder or drive-log folder
    kind: str = "auto"  # auto | v4l2 | video | images | drive  (auto: guessed from the path)
    fps: float = 25.0  # camera rate: requested from V4L2, pacing of video files / image folders
    width: int = 0  # V4L2 capture size to request (0 = the driver's default)
    height: int = 0
    stereo_side_by_side: bool = False  # side-by-side stereo (e.g. ZED): keep the left half
    crop: tuple = ()  # [x, y, w, h] in source pixels (after the stereo split); () = none
    fit: str = "crop"  # to the model's input size: "crop" (centre-crop to its aspect, then resize) | "stretch"
    calibration: str = ""  # camera.yaml (drive-log format) for bearings; a drive log's own is used if ""
    hfov_deg: float = 90.0  # horizontal field of view for bearings when there is no calibration
    loop: bool = False  # start file sources over at their end (bench); else the daemon stops there
    lost_after_ms: float = 250.0  # no frame for this long (or an open/read error) -> camera lost
    retry_initial_s: float = 0.1  # reopen backoff: first wait ...
    retry_max_s: float = 2.0  # ... doubling up to this


@dataclass(frozen=True)
class FilterConfig:
    k: int = 3  # a direction exists when it was seen in at least k ...
    n: int = 5  # ... of the last n processed frames
    distance_alpha: float = 0.5  # exponential smoothing weight of the newest distance (1 = none)
    reset_after_ms: float = 300.0  # a gap between frames longer than this clears the history


@dataclass(frozen=True)
class CanConfig:
    # Keys the runtime reads; every other key of [can] goes to can.Bus(**kwargs).
    bus: dict = field(default_factory=dict)
    send_retries: int = 1  # extra tries of a frame whose send failed, right away
    reopen_after: int = 25  # consecutive failed sends before the bus is shut down and reopened
    intent_timeout_ms: float = 500.0  # no valid navigator intent for this long -> wanted = default_intent
    default_intent: str = "straight"  # what the navigator is taken to want without an intent


def no_frame_deadline_ms(cfg: RuntimeConfig) -> float:
    """How long after the newest frame the daemon covers the controller with a stop: 1.5 frame
    periods, so that a slow camera (10 fps and under, with the default 100 ms) does not get a
    stop between every two frames; never shorter than stale_frame_ms."""
    return max(cfg.deadline.stale_frame_ms, 1.5 * 1000.0 / cfg.camera.fps)


CAN_OWN_KEYS = ("send_retries", "reopen_after", "intent_timeout_ms", "default_intent")


@dataclass(frozen=True)
class HeartbeatConfig:
    rate_hz: float = 10.0  # heartbeat period, from its own thread, independent of frames


@dataclass(frozen=True)
class DeadlineConfig:
    stale_frame_ms: float = 100.0  # a frame older than this when processing starts is not used (stop)
    fault_hold_s: float = 1.0  # a fault bit (and a model fault state) stays set this long after it happened
    model_errors_to_fault: int = 3  # consecutive inference errors before the state is "fault"


@dataclass(frozen=True)
class DebugConfig:
    candump_log: str = ""  # record all CAN traffic sent/received as a candump .log here ("" = off)
    snapshot_dir: str = ""  # write frames with the predictions drawn here ("" = off)
    snapshot_every_s: float = 5.0  # at most one snapshot this often
    snapshot_keep: int = 100  # newest snapshots kept; older ones are deleted
    stats_path: str = ""  # write the run's counters and latencies (JSON) here at exit ("" = off)
    frame_log: str = ""  # one line per processed frame (capture/send times, command) ("" = off)


@dataclass(frozen=True)
class RuntimeConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    can: CanConfig = field(default_factory=CanConfig)
    heartbeat: HeartbeatConfig = field(default_factory=HeartbeatConfig)
    deadline: DeadlineConfig = field(default_factory=DeadlineConfig)
    debug: DebugConfig = field(default_factory=DebugConfig)
    origin: str = "<defaults>"  # the file it came from, for messages


SECTIONS = {"model": ModelConfig, "camera": CameraConfig, "filter": FilterConfig, "can": CanConfig,
            "heartbeat": HeartbeatConfig, "deadline": DeadlineConfig, "debug": DebugConfig}
INTENTS = ("straight", "left", "right")


def _coerce(where: str, value, default):
    """Check a TOML value against the type of the field's default; return the stored value."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, not {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, not {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, not {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, not {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list, not {value!r}")
        return tuple(value)
    raise AssertionError(f"unhandled default type for {where}")  # a bug in this module


def _section(name: str, cls, table, origin: str):
    if not isinstance(table, dict):
        raise ConfigError(f"{origin}: [{name}] must be a table")
    defaults = cls()
    values = {}
    if cls is CanConfig:  # python-can's own kwargs pass through unchecked (python-can checks them)
        values["bus"] = {k: v for k, v in table.items() if k not in CAN_OWN_KEYS}
        table = {k: v for k, v in table.items() if k in CAN_OWN_KEYS}
    known = {f.name for f in fields(cls)}
    for key, value in table.items():
        where = f"{origin}: [{name}] {key}"
        if key not in known or key == "bus":
            raise ConfigError(f"{where}: unknown key (known: {', '.join(sorted(known - {'bus'}))})")
        values[key] = _coerce(where, value, getattr(defaults, key))
    return cls(**values)


def _check(cfg: RuntimeConfig) -> None:
    """Range checks that need more than a type; each names its key."""
    o = cfg.origin

    def need(ok, key, msg):
        if not ok:
            section, _, name = key.partition(".")
            raise ConfigError(f"{o}: [{section}] {name} = {_value(cfg, key)!r} {msg}")

    need(cfg.model.threads >= 1, "model.threads", "must be >= 1")
    need(cfg.model.warmup_runs >= 0, "model.warmup_runs", "must be >= 0")
    sha = cfg.model.sha256
    need(sha == "" or (len(sha) == 64 and all(c in "0123456789abcdefABCDEF" for c in sha)), "model.sha256",
         "must be 64 hex digits (or empty for no pin)")
    need(len(cfg.model.providers) >= 1 and all(isinstance(p, str) for p in cfg.model.providers),
         "model.providers", "must list at least one provider name")
    # 0 would be no threshold at all: every sigmoid is >= 0, so every direction always drivable
    need(cfg.model.threshold < 0.0 or 0.0 < cfg.model.threshold < 1.0, "model.threshold",
         "must be in (0, 1) (or negative for the model's own)")
    need(cfg.camera.kind in ("auto", "v4l2", "video", "images", "drive"), "camera.kind",
         "must be one of auto, v4l2, video, images, drive")
    need(0 < cfg.camera.fps <= 240, "camera.fps", "must be in (0, 240]")
    # "" would resolve to the config's own folder and be read as an image folder
    need(cfg.camera.source.strip() != "", "camera.source", "must name a device, video file, image folder or drive log")
    need(cfg.camera.width >= 0 and cfg.camera.height >= 0, "camera.width", "and height must be >= 0")
    # V4L2 takes a size as a pair: a width alone would be dropped without a word
    need((cfg.camera.width == 0) == (cfg.camera.height == 0), "camera.width",
         f"and height = {cfg.camera.height} must both be set (or both 0 for the driver's default)")
    need(cfg.camera.crop == () or (len(cfg.camera.crop) == 4 and all(
        isinstance(v, int) and not isinstance(v, bool) for v in cfg.camera.crop) and cfg.camera.crop[0] >= 0
        and cfg.camera.crop[1] >= 0 and cfg.camera.crop[2] > 0 and cfg.camera.crop[3] > 0),
        "camera.crop", "must be [x, y, width, height] in whole pixels (or [])")
    need(cfg.camera.fit in ("crop", "stretch"), "camera.fit", "must be crop or stretch")
    need(1 <= cfg.camera.hfov_deg < 180, "camera.hfov_deg", "must be in [1, 180)")
    # the two gaps between frames must outlast the camera's own frame period, or they fire on
    # every frame: a fault heartbeat between any two frames, or a k-of-n history never filled
    period_ms = 1000.0 / cfg.camera.fps
    per_frame = f"must be longer than one frame period ({period_ms:g} ms at [camera] fps = {cfg.camera.fps:g})"
    need(cfg.camera.lost_after_ms > period_ms, "camera.lost_after_ms", per_frame)
    need(0 < cfg.camera.retry_initial_s <= cfg.camera.retry_max_s, "camera.retry_initial_s",
         "must be > 0 and <= [camera] retry_max_s")
    need(cfg.filter.n >= 1, "filter.n", "must be >= 1")
    need(1 <= cfg.filter.k <= cfg.filter.n, "filter.k", f"must be in [1, [filter] n ({cfg.filter.n})]")
    need(0 < cfg.filter.distance_alpha <= 1, "filter.distance_alpha", "must be in (0, 1]")
    need(cfg.filter.reset_after_ms > period_ms, "filter.reset_after_ms", per_frame)
    need(cfg.can.send_retries >= 0, "can.send_retries", "must be >= 0")
    need(cfg.can.reopen_after >= 1, "can.reopen_after", "must be >= 1")
    need(cfg.can.intent_timeout_ms > 0, "can.intent_timeout_ms", "must be > 0")
    need(cfg.can.default_intent in INTENTS, "can.default_intent", f"must be one of {', '.join(INTENTS)}")
    need(0 < cfg.heartbeat.rate_hz <= 100, "heartbeat.rate_hz", "must be in (0, 100]")
    need(cfg.deadline.stale_frame_ms > 0, "deadline.stale_frame_ms", "must be > 0")
    # The controller stops on its own once a message is overdue (RxTimeoutMs in tracenet.dbc).
    # The daemon must speak before that: a turn command per frame and, when no frame comes, its
    # own stop after no_frame_deadline_ms; a heartbeat every period.  Otherwise the robot stops
    # between every two frames (5 fps and under) or the fail-safe, not the daemon, covers a gap.
    from firmware_bridge.protocol import specs

    turn_ms, beat_ms = specs()["TurnCommand"].timeout_ms, specs()["Heartbeat"].timeout_ms
    need(cfg.deadline.stale_frame_ms < turn_ms, "deadline.stale_frame_ms",
         f"must be < {turn_ms} ms, the controller's TurnCommand timeout (tracenet.dbc): "
         "a stop sent later comes after the controller has stopped on its own")
    need(no_frame_deadline_ms(cfg) < turn_ms, "camera.fps",
         f"must be above {1500.0 / turn_ms:g}: the daemon sends a turn command per frame, and a stop "
         f"1.5 frame periods after the newest, which must come before the controller's {turn_ms} ms "
         "TurnCommand timeout (tracenet.dbc)")
    need(1000.0 / cfg.heartbeat.rate_hz < beat_ms, "heartbeat.rate_hz",
         f"must be above {1000.0 / beat_ms:g} Hz: the controller takes {beat_ms} ms without a heartbeat "
         "as a timeout (tracenet.dbc)")
    # the navigator sends its intent every GenMsgCycleTime: a timeout within one cycle would drop
    # to default_intent between every two intents
    intent_ms = specs()["NavigatorIntent"].cycle_ms
    need(cfg.can.intent_timeout_ms > intent_ms, "can.intent_timeout_ms",
         f"must be longer than the navigator's {intent_ms} ms NavigatorIntent cycle (tracenet.dbc)")
    need(cfg.deadline.fault_hold_s >= 1.0 / cfg.heartbeat.rate_hz, "deadline.fault_hold_s",
         f"must be >= one heartbeat period ({1.0 / cfg.heartbeat.rate_hz:g} s), or a heartbeat could miss a fault")
    need(cfg.deadline.model_errors_to_fault >= 1, "deadline.model_errors_to_fault", "must be >= 1")
    need(cfg.debug.snapshot_every_s > 0, "debug.snapshot_every_s", "must be > 0")
    need(cfg.debug.snapshot_keep >= 1, "debug.snapshot_keep", "must be >= 1")


def _value(cfg, key):
    section, _, name = key.partition(".")
    return getattr(getattr(cfg, section), name)


def parse_config(data: dict, origin: str = "<config>") -> RuntimeConfig:
    """A RuntimeConfig from a parsed TOML document (a dict)."""
    sections = {}
    for name, table in data.items():
        if name not in SECTIONS:
            raise ConfigError(f"{origin}: unknown section [{name}] (known: {', '.join(SECTIONS)})")
        sections[name] = _section(name, SECTIONS[name], table, origin)
    cfg = RuntimeConfig(**sections, origin=origin)
    _check(cfg)
    return cfg


def load_config(path=DEFAULT_PATH) -> RuntimeConfig:
    """Read and validate a runtime.toml.  Relative paths inside it are relative to the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: configuration file not found") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}): a TOML file is UTF-8") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    return resolve_paths(parse_config(data, str(path)), path.parent)


def resolve_paths(cfg: RuntimeConfig, base: Path) -> RuntimeConfig:
    """Make the config's relative file paths relative to `base` (the config file's folder)."""
    from dataclasses import replace

    def fix(p: str) -> str:
        if not p or p.startswith("/") or p.isdigit():
            return p
        return str((base / p).resolve())

    # a camera device ("v4l2:/dev/video0", "0", or anything under kind = "v4l2") names a device,
    # not a file beside the config
    device = cfg.camera.kind == "v4l2" or cfg.camera.source.startswith("v4l2:")

    return replace(
        cfg,
        model=replace(cfg.model, path=fix(cfg.model.path)),
        camera=replace(cfg.camera, source=cfg.camera.source if device else fix(cfg.camera.source),
                       calibration=fix(cfg.camera.calibration)),
        debug=replace(cfg.debug, candump_log=fix(cfg.debug.candump_log), snapshot_dir=fix(cfg.debug.snapshot_dir),
                      stats_path=fix(cfg.debug.stats_path), frame_log=fix(cfg.debug.frame_log)))


def to_toml(cfg: RuntimeConfig) -> str:
    """A TOML text that parses back to cfg (used by install-service and the bench)."""
    out = []
    for name, cls in SECTIONS.items():
        sec = getattr(cfg, name)
        out.append(f"[{name}]")
        for f in fields(cls):
            v = getattr(sec, f.name)
            if f.name == "bus":
                out += [f"{k} = {_toml_value(x)}" for k, x in v.items()]
            else:
                out.append(f"{f.name} = {_toml_value(v)}")
        out.append("")
    return "\n".join(out)


def _toml_value(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {v!r} as TOML")
