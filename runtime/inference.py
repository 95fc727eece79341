"""The ONNX Runtime session, configured from the model's own metadata (runtime/layout.py) and the
[model] config, checked and warmed up before the daemon reports ready.

Everything that can be wrong with a model file is found here, at start, and reported as one
line naming the file: missing, unreadable, SHA-256 not the pinned one, not ONNX, not a TraceNet
export (metadata), an input or outputs that do not match the metadata, a warm-up run that fails
or returns maps of the wrong shape.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .decode import decode
from .errors import TraceNetError
from .files import sha256_file
from .layout import ModelMetadataError, parse_layout


class ModelError(TraceNetError):
    pass


class ModelSession:
    """load -> check -> warm up; then `run(image_bgr)` -> (attention, distance) and `decode`."""

    def __init__(self, path, threads=1, providers=("CPUExecutionProvider",), sha256="", threshold=None,
                 warmup_runs=3):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"{self.path}: model file not found")
        if sha256:
            actual = sha256_file(self.path)
            if actual.lower() != sha256.lower():
                raise ModelError(f"{self.path}: SHA-256 {actual} does not match the pinned [model] sha256 {sha256}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # one thread that sleeps between frames: spinning would steal the other core from capture
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 4  # a failing run raises; the daemon logs it once, ORT need not per frame
        available = set(ort.get_available_providers())
        missing = [p for p in providers if p not in available]
        if missing:
            raise ModelError(f"[model] providers: {', '.join(missing)} not available in this onnxruntime "
                             f"(available: {', '.join(sorted(available))})")
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=list(providers))
        except Exception as e:  # noqa: BLE001 - onnxruntime raises its own types for bad files
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ModelError(f"{self.path}: not a loadable ONNX model ({first[:200]})") from None
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        try:
            self.layout = parse_layout(meta)
        except ModelMetadataError as e:
            raise ModelError(f"{self.path}: {e}") from None
        self.threshold = threshold if threshold is not None and threshold >= 0 else self.layout.threshold
        self._check_io()
        spec = self.layout.input
        self.width, self.height = spec.width, spec.height
        self.nhwc = spec.layout == "NHWC-uint8"
        self.rgb = spec.color == "RGB"
        # x = (pixel / 255 - mean) / std  ==  pixel * scale + bias, per channel in the model's order
        std, mean = np.array(spec.std, np.float32), np.array(spec.mean, np.float32)
        self._scale = (1.0 / (255.0 * std)).reshape(3, 1, 1)
        self._bias = (-mean / std).reshape(3, 1, 1)
        self._outputs = [self.layout.attention.output, self.layout.distance.output]
        blank = np.zeros((self.height, self.width, 3), np.uint8)
        for _ in range(max(1, warmup_runs)):
            try:
                att, dist = self.run(blank)
                decode(att, dist, self.layout, self.threshold)
            except Exception as e:  # noqa: BLE001
                raise ModelError(f"{self.path}: warm-up inference at {self.width}x{self.height} failed: "
                                 f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        self._check_maps(att.shape, dist.shape)
        self.attention_shape, self.distance_shape = att.shape, dist.shape

    def _check_maps(self, att, dist):
        """The warm-up's maps against the metadata: K channels each, one attention cell per
        `stride` pixels (the graph may round the frame up or down to whole cells), and the
        distance map one window (in cells) narrower and lower.  A wrong stride or window would
        decode every centre on the wrong grid and clamp every distance column, silently."""
        a, d, k = self.layout.attention, self.layout.distance, len(self.layout.classes)
        ok = (len(att) == 4 and len(dist) == 4 and att[:2] == (1, k) and dist[:2] == (1, k)
              and abs(att[2] - self.height / a.stride) < 1 and abs(att[3] - self.width / a.stride) < 1
              and (dist[2], dist[3]) == (att[2] - d.window[0] // d.stride + 1, att[3] - d.window[1] // d.stride + 1))
        if not ok:
            raise ModelError(f"{self.path}: warm-up at {self.width}x{self.height} gave maps of the wrong shape: "
                             f"attention {tuple(att)}, distance {tuple(dist)}; the metadata ({k} classes, stride "
                             f"{a.stride}, window {d.window[1]}x{d.window[0]}) wants attention (1, {k}, "
                             f"~{self.height / a.stride:g}, ~{self.width / a.stride:g}) and distance one window narrower")

    def _check_io(self):
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise ModelError(f"{self.path}: expected one input, the model has {len(inputs)}")
        inp = inputs[0]
        self.input_name = inp.name
        shape = inp.shape
        want = {"NHWC-uint8": ("tensor(uint8)", 3), "NCHW-float": ("tensor(float)", 1)}[self.layout.input.layout]
        channels = shape[want[1]] if len(shape) == 4 else 0
        if inp.type != want[0] or not (channels == 3 or channels is None or isinstance(channels, str)):
            raise ModelError(f"{self.path}: input '{inp.name}' is {inp.type} {shape}, but the metadata says "
                             f"{self.layout.input.layout} (3 channels)")
        names = {o.name for o in self.session.get_outputs()}
        for head in (self.layout.attention, self.layout.distance):
            if head.output not in names:
                raise ModelError(f"{self.path}: metadata names output '{head.output}', the model has "
                                 f"{', '.join(sorted(names))}")

    def prepare(self, image_bgr: np.ndarray) -> np.ndarray:
        """The model's input tensor for a BGR uint8 image (any size: the graph is fully convolutional)."""
        img = image_bgr[:, :, ::-1] if self.rgb else image_bgr
        if self.nhwc:
            return np.ascontiguousarray(img)[None]
        chw = img.transpose(2, 0, 1).astype(np.float32)
        chw *= self._scale
        chw += self._bias
        return chw[None]

    def run(self, image_bgr: np.ndarray):
        att, dist = self.session.run(self._outputs, {self.input_name: self.prepare(image_bgr)})
        return att, dist

    def infer(self, image_bgr: np.ndarray):
        """Affordances (runtime.decode.Affordance, classes order) for one model-size image."""
        if image_bgr.shape != (self.height, self.width, 3) or image_bgr.dtype != np.uint8:
            # run() takes any size (the raw maps of a fully convolutional graph), but every pixel
            # position the layout decodes (centres, distance columns) is for the declared size
            raise ModelError(f"{self.path}: frame is {image_bgr.dtype} {image_bgr.shape}, the model takes uint8 "
                             f"({self.height}, {self.width}, 3) BGR: resize with runtime.preprocess.resize_to")
        att, dist = self.run(image_bgr)
        return decode(att, dist, self.layout, self.threshold)
