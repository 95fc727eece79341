"""Checkpoint -> one verified, self-describing ONNX file, written atomically.

Order of work (each step raises TraceNetError with one line on failure):
  1. the destination: a temporary file is created next to it first, so an unwritable place
     fails before any work is done;
  2. the checkpoint (train.checkpoint.load_checkpoint: missing, truncated, other architecture);
  3. the graph (export/graph.py) with its metadata (export/metadata.py), saved to the temporary;
  4. the checks on that file (export/verify.py);
  5. with int8: calibrate, quantise, check, measure accuracy and speed against fp32, gate
     (export/quantize.py);
  6. os.replace onto the destination.  Until then the destination is untouched; every
     temporary is removed whatever happens.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path

from runtime.errors import TraceNetError
from runtime.files import fsync_folder

from . import graph, metadata, quantize, verify


def parse_size(text: str) -> tuple:
    """'314x628' (height x width) -> (314, 628)."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise TraceNetError(f"--input-size {text!r}: write HEIGHTxWIDTH, e.g. 314x628") from None
    return h, w


def _temp_next_to(out: Path, tag: str) -> Path:
    blocker = next((p for p in out.parents if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise TraceNetError(f"{out}: cannot write the model there ({blocker} is a file, not a folder)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=f".{tag}.tmp", dir=out.parent)
    except OSError as e:
        raise TraceNetError(f"{out}: cannot write the model there ({e.strerror or e})") from None
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the model is an ordinary file
    return Path(tmp)


def _save(onnx_model, path: Path):
    import onnx

    onnx.save(onnx_model, str(path))
    with open(path, "rb+") as f:  # on disk before the rename makes it the destination
        os.fsync(f.fileno())


def export_checkpoint(checkpoint, out, input_hw=(314, 628), nhwc_uint8: bool = True, color: str | None = None,
                      opset: int = graph.DEFAULT_OPSET, int8: bool = False, calib=(), eval_drives=(),
                      calib_frames: int = 64, max_drop: float = 1.0, mirror_average: bool = False,
                      max_distance_increase: float = 0.5,
                      log=print) -> dict:
    """Export checkpoint to out; returns a report (checks, numbers).  See the module docstring.
    mirror_average: the graph also runs the frame's mirror and averages each class's max logit
    with the mirror's (TraceNet.mirror_average: twice the compute, the same outputs)."""
    out = Path(out)
    if out.is_dir():
        raise TraceNetError(f"{out}: is a folder; give the model file's name, e.g. {out / 'model.onnx'}")
    color = color or ("BGR" if nhwc_uint8 else "RGB")
    if int8:
        eval_drives = _evaluation_drives(calib, eval_drives, log, input_hw)
    temps = [_temp_next_to(out, "fp32")]
    try:
        return _export(checkpoint, out, temps, input_hw, nhwc_uint8, color, opset, int8, calib, eval_drives,
                       calib_frames, (max_drop, max_distance_increase), mirror_average, log)
    except verify.ExportCheckError as e:
        raise verify.ExportCheckError(f"{checkpoint}: export check failed, nothing written to {out}: {e}") from None
    finally:
        for t in temps:
            t.unlink(missing_ok=True)


def _export(checkpoint, out, temps, input_hw, nhwc_uint8, color, opset, int8, calib, eval_drives, calib_frames,
            limits, mirror_average, log) -> dict:
    """The work of export_checkpoint; temps (created by it, removed by it) may gain the int8 file."""
    from train.checkpoint import load_checkpoint

    model, cfg, payload = load_checkpoint(checkpoint)
    model.mirror_average = bool(mirror_average)   # graph, checks and provenance all follow it
    if min(input_hw) < cfg.view_size:
        raise TraceNetError(f"--input-size {input_hw[0]}x{input_hw[1]}: both sides must be at least "
                            f"the view size {cfg.view_size}")
    log(f"export {cfg.backbone} (x{cfg.width_mult}) from {checkpoint}: opset {opset}, "
        f"input {'NHWC-uint8 ' + color if nhwc_uint8 else 'NCHW-float RGB'} {input_hw[0]}x{input_hw[1]}"
        + (", mirror-averaged" if mirror_average else ""))
    prov = metadata.provenance(checkpoint, payload, opset)
    layout = metadata.model_layout(model, input_hw, nhwc_uint8, color, prov)
    grid_note = metadata.grid_note(model, input_hw)
    onnx_model = graph.build_graph(model, opset, nhwc_uint8, color)
    metadata.set_metadata(onnx_model, metadata.metadata_props(layout, grid_note), _doc(cfg, input_hw))
    _save(onnx_model, temps[0])
    report = {"fp32": _check_fp32(temps[0], layout, model, input_hw, log, checkpoint), "file": str(out)}
    final = temps[0]
    if int8:
        temps.append(_temp_next_to(out, "int8"))
        report["int8"] = _int8(temps[0], temps[1], layout, grid_note, model, input_hw, calib,
                               eval_drives, calib_frames, limits, log)
        final = temps[1]
    os.replace(final, out)
    fsync_folder(out.parent)  # the rename itself survives a power cut (the robot's model file)
    temps.remove(final)
    report["bytes"] = out.stat().st_size
    log(f"wrote {out} ({report['bytes'] / 1e6:.1f} MB)")
    return report


def _evaluation_drives(calib, eval_drives, log, input_hw) -> list:
    """Checked before any work: calibration drives given, evaluation drives with truth, all of
    the input's aspect ratio."""
    from runtime.drivelog import read_drive

    if not calib:
        raise TraceNetError("--int8 needs calibration drives: --calib DRIVE...")
    for p in [*calib, *eval_drives]:
        # what a frame of another aspect becomes on the robot depends on its [camera] fit, crop
        # and stereo settings, which the export cannot know (calibration and the gate apply the
        # default centre-crop, runtime.preprocess.robot_input): they might measure a geometry
        # this robot never sees
        cam = read_drive(p).camera
        want = input_hw[1] / input_hw[0]
        if abs(cam.width / cam.height - want) > 0.01 * want:
            raise TraceNetError(f"{p}: {cam.width}x{cam.height} frames, another aspect ratio than the input "
                                f"{input_hw[1]}x{input_hw[0]}: what the robot makes of such frames depends on its [camera] "
                                "fit / crop settings, which int8 calibration and its accuracy gate cannot know; use "
                                "drives of the input's aspect ratio, or export at theirs (--input-size)")
    for p in eval_drives:
        if read_drive(p).truth is None:
            raise TraceNetError(f"{p}: no truth.jsonl to measure the int8 accuracy on (--eval-drive)")
    if eval_drives:
        return list(eval_drives)
    with_truth = [p for p in calib if read_drive(p).truth is not None]
    if not with_truth:
        raise TraceNetError("--int8 needs an evaluation drive with truth.jsonl: --eval-drive DRIVE")
    log("int8: no --eval-drive; measuring the accuracy change on the calibration drives (optimistic)")
    return with_truth


def _doc(cfg, input_hw) -> str:
    return (f"TraceNet {cfg.backbone} x{cfg.width_mult}: road-affordance attention logits and distance maps "
            f"for a full frame (declared {input_hw[0]}x{input_hw[1]}); see metadata_props tracenet.*")


def _check_fp32(path, layout, model, input_hw, log, checkpoint) -> dict:
    import onnx

    from runtime.layout import parse_layout

    # read the metadata back the way the robot does (runtime.inference.ModelSession): a file the
    # runtime would refuse at start (a threshold of 1, say) must fail here, naming the checkpoint
    try:
        parse_layout(metadata.read_metadata(onnx.load(str(path))))
    except (TraceNetError, ValueError) as e:
        raise TraceNetError(f"{checkpoint}: the exported metadata would be refused by the runtime: {e}") from None
    sess = verify.session(path)
    sizes = verify.check_sizes(model.cfg.view_size, input_hw)
    diffs = verify.check_against_torch(sess, layout, model, sizes)
    log("check ONNX Runtime vs torch: " + ", ".join(f"{k} max |diff| {v:.1e}" for k, v in diffs.items())
        + f" (limit {verify.ATOL_FP32:g})")
    margin = verify.receptive_margin(model)
    sliding = verify.check_sliding_window(sess, layout, model, input_hw, margin)
    log("check sliding window: " + ", ".join(
        f"{f['size']} {f['attention_cells']} attention + {f['distance_cells']} distance cells equal "
        f"(max |diff| {f['max_diff']:.1e})" for f in sliding["frames"]) + f", {margin} cells from the crop's edges")
    return {"torch_max_diff": diffs, "sliding_window": sliding}


def _int8(fp32_path, int8_path, layout, grid_note, model, input_hw, calib, eval_drives, n_frames,
          limits, log) -> dict:
    max_drop, max_distance_increase = limits
    import onnx

    frames = quantize.calibration_frames(calib, n_frames, input_hw)
    log(f"int8: calibrating on {len(frames)} frames from {len(calib)} drive(s)")
    info = quantize.quantize(fp32_path, int8_path, layout, frames)
    q = onnx.load(str(int8_path))
    doc = q.doc_string + " (int8 QDQ)"   # once: stamp runs twice on the same model

    def stamp(extra):
        prov = dict(layout.provenance, precision="int8", quantization={**info, **extra})
        lay = dataclasses.replace(layout, provenance=prov)
        metadata.set_metadata(q, metadata.metadata_props(lay, grid_note), doc)
        _save(q, int8_path)

    stamp({"calibration_drives": [Path(p).name for p in calib]})
    sess = verify.session(int8_path)
    sizes = verify.check_sizes(model.cfg.view_size, input_hw)
    verify.check_outputs_sane(sess, layout, model, sizes)
    if verify.per_frame_statistics(model):  # the crop's reference is torch in fp32: see export/verify.py
        sliding = {"skipped": "per-frame photometric statistics; checked on the fp32 file against torch"}
        window = "sliding window checked on the fp32 file (per-frame statistics)"
    else:
        sliding = verify.check_sliding_window(sess, layout, model, input_hw, verify.receptive_margin(model))
        window = "sliding window max |diff| " + ", ".join(f"{f['max_diff']:.1e}" for f in sliding["frames"])
    log("int8: outputs finite with the right shapes at " + ", ".join(f"{h}x{w}" for h, w in sizes) + f"; {window}")
    where = ", ".join(Path(p).name for p in eval_drives)
    acc32 = quantize.direction_accuracy(fp32_path, eval_drives)
    acc8 = quantize.direction_accuracy(int8_path, eval_drives)
    ms32, ms8 = quantize.ms_per_frame([fp32_path, int8_path], layout, input_hw)
    result = {"fp32_direction_accuracy": acc32["direction_accuracy"],
              "int8_direction_accuracy": acc8["direction_accuracy"],
              "fp32_image_accuracy": acc32["image_accuracy"], "int8_image_accuracy": acc8["image_accuracy"],
              "fp32_distance_l1_m": acc32["distance_l1_m"], "int8_distance_l1_m": acc8["distance_l1_m"],
              "eval_frames": acc32["frames"], "eval_drives": [Path(p).name for p in eval_drives],
              "fp32_ms": ms32, "int8_ms": ms8, "speedup": ms32 / ms8, "sliding_window": sliding}
    a32, a8 = 100 * acc32["direction_accuracy"], 100 * acc8["direction_accuracy"]
    log(f"int8: direction accuracy {a32:.1f} % -> {a8:.1f} % ({a8 - a32:+.1f} points) on {where} "
        f"({acc32['frames']} frames); {ms32:.1f} -> {ms8:.1f} ms per {input_hw[1]}x{input_hw[0]} frame "
        f"on 1 thread ({ms32 / ms8:.2f}x)")
    result["accuracy_drop_points"] = quantize.gate(acc32, acc8, max_drop, where, max_distance_increase)
    stamp({"calibration_drives": [Path(p).name for p in calib],
           "eval": {k: (None if isinstance(v, float) and not math.isfinite(v) else v)  # strict JSON
                    for k, v in result.items() if k != "sliding_window"}})
    return result
