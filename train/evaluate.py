"""`tracenet evaluate`: the paper's tables on drive logs with truth.jsonl.

Complete affordances (the paper's Tables 5 and 6, YQ21 and YQ-South) come from full-image
inference through the one shared decoder (runtime/decode.py), exactly what the robot runs.
The model is a checkpoint (torch) or an exported ONNX file (ONNX Runtime via
runtime.inference.ModelSession); both give (attention logits, distance maps) for a BGR frame and
a ModelLayout.

Drives are grouped by their meta.yaml `route`: "demo" drives are the familiar route, "test"
the unfamiliar one; the generalisation gap (familiar - unfamiliar) is reported beside the tables.
"""
from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from runtime.decode import decode
from runtime.drivelog import read_drive
from runtime.files import atomic_path, atomic_write_text
from runtime.preprocess import robot_input
from runtime.temporal import TemporalFilter
from train.metrics import (CompleteAffordanceScore, StandardViewScore, complete_table_markdown,
                           demonstration_table_markdown, standard_table_markdown, switch_table_markdown,
                           truth_sets, truth_switch_distance)

# The paper's numbers, for the side-by-side columns (its Tables 5, 6 and 1: YQ21, YQ-South, YQ-South-Part).
PAPER = {
    "familiar": {"direction": 88.2, "image": 74.3, "u": 1.53, "v": 0.52, "distance": 0.79},
    "unfamiliar": {"direction": 80.9, "image": 66.2, "u": 1.25, "v": 0.37, "distance": 3.28},
}


class TorchPredictor:
    """A checkpoint on the CPU: frame (BGR uint8) -> (attention (K,h,w), distance (K,hd,wd), top1)."""

    def __init__(self, checkpoint, threads: int = 0, mirror_average: bool = False):
        import torch

        from train.checkpoint import load_checkpoint

        if threads:
            torch.set_num_threads(threads)
        self.torch = torch
        self.model, self.cfg, _ = load_checkpoint(checkpoint)
        self.model.eval()
        # as `tracenet export --mirror-average` exports it (TraceNet.mirror_average); top-1 (the
        # standard-view table only) stays the plain net's, which the file does not output
        self.model.mirror_average = bool(mirror_average)
        self.classes = tuple(self.cfg.classes)
        self.stride = self.model.stride
        self._layouts = {}

    def layout(self, hw):
        if hw not in self._layouts:
            self._layouts[hw] = self.model.layout(hw)
        return self._layouts[hw]

    def __call__(self, image_bgr):
        from train.dataset import to_tensor

        with self.torch.no_grad():
            x = to_tensor([image_bgr], self.cfg.mean, self.cfg.std)
            out = self.model(x)
            att = out.get("decoded", out["attention"])   # what the exported file outputs (centre head)
            dist = out["distance"]
            if self.model.mirror_average:
                att, dist = self.model.infer(x)          # the exported graph's outputs
        return (att[0].numpy(), dist[0].numpy(), out["top1"][0].numpy(),
                self.layout(tuple(image_bgr.shape[:2])))


class OnnxPredictor:
    """An exported model through the runtime's own session (full images only; no top-1 head).

    The file takes one input size.  resize=False (scoring against truth): a frame of another
    size is refused, because the decoded u, v are in the model's pixels and truth's in the
    frame's.  resize=True (existence only: the teacher, the int8 gate, which compares two
    files on the same frames): the frame is brought to the input size as the robot's default
    [camera] does it (runtime.preprocess.robot_input: centre-crop to its aspect, then resize)."""

    def __init__(self, path, threads: int = 1, resize: bool = False):
        from runtime.inference import ModelSession

        self.path, self.resize = str(path), resize
        self.session = ModelSession(path, threads=threads)
        self.classes = self.session.layout.classes
        self.stride = self.session.layout.attention.stride

    def layout(self, hw):
        return self.session.layout

    def check_size(self, hw, where: str = "frames"):
        """Refuse frames (H, W) of another size than the file's input, naming both."""
        s, (h, w) = self.session, hw
        if (h, w) != (s.height, s.width):
            raise ValueError(f"{where}: {w}x{h} frames, and {self.path} takes {s.width}x{s.height}: score the "
                             f"checkpoint (.pt, any size), or export at this size (--input-size {h}x{w})")

    def __call__(self, image_bgr):
        s = self.session
        if image_bgr.shape[:2] != (s.height, s.width):
            if not self.resize:
                self.check_size(image_bgr.shape[:2])
            image_bgr = robot_input(image_bgr, s.width, s.height)   # as the robot's preprocessing
        att, dist = s.run(image_bgr)
        return att[0], dist[0], None, s.layout


def load_predictor(model_path, threads: int = 0, mirror_average: bool = False):
    p = str(model_path)
    if p.endswith(".onnx"):
        if mirror_average:
            raise ValueError(f"{p}: an ONNX file is scored as it was exported (mirror averaging is part of its "
                             "graph: tracenet export --mirror-average); --mirror-average is for checkpoints (.pt)")
        return OnnxPredictor(p, threads or 1)
    return TorchPredictor(p, threads, mirror_average)


def travel_m(drive) -> np.ndarray:
    """(F,) cumulative metres driven at each frame (frames without a pose add nothing)."""
    p, _, valid = drive.frame_poses()
    step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    step[~(valid[1:] & valid[:-1]) | ~np.isfinite(step)] = 0.0
    return np.r_[0.0, np.cumsum(step)]


def _group(drive) -> str:
    route = str(drive.meta.get("route", "")).lower()
    return {"demo": "familiar", "test": "unfamiliar"}.get(route, route or drive.name)


def evaluate(model_path, drive_paths, out_dir, every: int = 1, threshold: float | None = None,
             pictures: int = 6, threads: int = 0, progress: bool = True, temporal=None,
             mirror_average: bool = False) -> dict:
    """Score `model_path` on drives; write tables (Markdown + JSON) and pictures to out_dir.

    mirror_average (checkpoints only): score the net as `tracenet export --mirror-average`
    exports it.

    temporal: a runtime FilterConfig, to also score what the robot acts on: the daemon's k-of-n
    filter (runtime/temporal.py) fed every frame in order, at the drive's own times, and scored
    on the same frames as the per-frame table (so every frame is inferred, not every N-th)."""
    predictor = load_predictor(model_path, threads, mirror_average)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results, groups = {}, {}
    for path in drive_paths:
        drive = read_drive(path)
        if drive.truth is None:
            raise ValueError(f"{path}: no truth.jsonl to evaluate against")
        if isinstance(predictor, OnnxPredictor) and len(drive):
            predictor.check_size(drive.image(0).shape[:2], str(path))   # before any frame is scored
        groups.setdefault(_group(drive), []).append(drive)
    if temporal is not None:
        from runtime.sources import drive_period

        for drives in groups.values():
            for d in drives:
                period = drive_period(d)
                if period is not None and temporal.reset_after_ms / 1000.0 <= period:
                    # every gap would clear the filter's history: nothing would ever pass
                    raise ValueError(f"{d.root}: frames every {1000 * period:.0f} ms, but the filter's "
                                     f"reset_after_ms = {temporal.reset_after_ms:g} clears its history at every "
                                     "gap: score with the [filter] of a runtime.toml for this camera rate")
    for group, drives in groups.items():
        complete = CompleteAffordanceScore(predictor.classes, predictor.stride)
        standard = StandardViewScore(predictor.classes, predictor.stride) if isinstance(predictor, TorchPredictor) else None
        shown = []
        filtered = CompleteAffordanceScore(predictor.classes, predictor.stride) if temporal is not None else None
        # with the filter every frame is inferred (it must see what the robot sees); only every
        # N-th is scored
        frames = [(d, i) for d in drives for i in range(0, len(d), 1 if temporal is not None else every)]
        it = frames
        if progress:
            from tqdm import tqdm

            it = tqdm(frames, desc=f"evaluate {group}", ncols=90, leave=False)
        switch = {id(d): truth_switch_distance(travel_m(d), d.truth, predictor.classes) for d in drives}
        filt, filt_drive = None, None
        for drive, i in it:
            img, row = drive.image(i), drive.truth[i]
            att, dist, _, layout = predictor(img)
            preds = decode(att, dist, layout, threshold)
            if filtered is not None:
                if filt_drive is not drive:   # each drive starts with an empty history
                    filt_drive, filt = drive, TemporalFilter(predictor.classes, temporal.k, temporal.n,
                                                             temporal.distance_alpha, temporal.reset_after_ms / 1000.0)
                now = filt.update(preds, float(drive.frame_times[i]))
                if i % every == 0:
                    filtered.add(row, [replace(p, exists=now[p.direction].exists,
                                               distance_m=now[p.direction].distance_m) for p in preds],
                                 switch[id(drive)][i])
                if i % every:
                    continue
            complete.add(row, preds, switch[id(drive)][i])
            if standard is not None:
                _standard_view(predictor, img, row, standard, threshold)
            # evenly spaced among the frames scored (with --every N, not among all of them)
            if len(shown) < pictures and (i // every) % max(1, -(-len(drive) // every) // pictures) == 0:
                shown.append((drive, i, img, row, preds, att))
        t = complete.table()
        results[group] = {"complete": t, "drives": [str(d.root) for d in drives]}
        if filtered is not None:
            results[group]["complete_filtered"] = {**filtered.table(), "filter": asdict(temporal)}
        if standard is not None and standard.n:
            results[group]["standard_view"] = standard.table()
        _pictures(out, group, shown, predictor.classes)
    if "familiar" in results and "unfamiliar" in results:
        f, u = results["familiar"]["complete"], results["unfamiliar"]["complete"]
        results["generalisation_gap"] = {"direction_accuracy": f["direction_accuracy"] - u["direction_accuracy"],
                                         "image_accuracy": f["image_accuracy"] - u["image_accuracy"]}
    md = render_markdown(results)
    atomic_write_text(out / "evaluation.md", md)
    atomic_write_text(out / "evaluation.json", json.dumps(results, indent=2))
    for group, r in results.items():
        if "standard_view" in r:
            _confusion_plot(out / f"confusion-{group}.png", r["standard_view"]["confusion"], predictor.classes, group)
    return results


def render_markdown(results: dict) -> str:
    parts = []
    for group, r in results.items():
        if group == "generalisation_gap":
            continue
        parts.append(complete_table_markdown(r["complete"], f"Complete affordances, {group} "
                                             f"({r['complete']['frames']} frames)", PAPER.get(group)))
        if "by_demonstration" in r["complete"]:
            parts.append(demonstration_table_markdown(r["complete"], f"Demonstrated vs inferred classes, {group}"))
        if "by_truth_switch" in r["complete"]:
            parts.append(switch_table_markdown(r["complete"], f"Errors by distance to where the truth switches, {group}"))
        if "complete_filtered" in r:
            f = r["complete_filtered"]["filter"]
            parts.append(complete_table_markdown(r["complete_filtered"], f"Complete affordances after the "
                                                 f"runtime's {f['k']}-of-{f['n']} filter, {group}"))
        if "standard_view" in r:
            parts.append(standard_table_markdown(r["standard_view"], f"Standard views, {group}"))
    if "generalisation_gap" in results:
        g = results["generalisation_gap"]
        parts.append(f"Generalisation gap (familiar - unfamiliar): direction-level "
                     f"{100 * g['direction_accuracy']:.1f} points, image-level {100 * g['image_accuracy']:.1f} points "
                     f"(paper: 7.3 / 8.1).\n")
    return "\n".join(parts)


def _standard_view(predictor, img, row, score, threshold):
    """The demonstrated action's standard view (224, bottom of the image, centred on truth u)."""
    from train.views import PartialLabel, standard_view   # checkpoints only: ONNX scoring loads no torch

    classes = predictor.classes
    action = row.get("action")
    if action not in classes:
        return
    pos, scored, entry = truth_sets(row, classes)
    c = classes.index(action)
    if not pos[c]:
        return
    size = predictor.model.cfg.view_size
    x0, y0 = standard_view(img.shape[:2], PartialLabel(c, entry[c]["u"], entry[c]["v"], entry[c]["distance_m"]), size)
    view = np.ascontiguousarray(img[y0:y0 + size, x0:x0 + size])
    att, dist, top1, layout = predictor(view)
    preds = decode(att, dist, layout, threshold)
    local = {"u": entry[c]["u"] - x0, "v": entry[c]["v"] - y0, "distance_m": entry[c]["distance_m"]}
    score.add(c, top1, preds, local)


def _pictures(out: Path, group: str, shown, classes):
    """Predictions drawn on frames, and attention maps like the paper's Fig. 13."""
    import cv2

    from runtime.overlay import draw_affordances

    for drive, i, img, row, preds, att in shown:
        truth = [dict(a) for a in row["affordances"] if a.get("visible", True)]
        pred = [{"direction": p.direction, "u": p.u, "v": p.v, "distance_m": p.distance_m}
                for p in preds if p.exists]
        canvas = draw_affordances(img.copy(), truth, "truth")
        canvas = draw_affordances(canvas, pred, "prediction", row=1)   # the line under the truth's
        h, w = img.shape[:2]
        maps = [canvas]
        for c, name in enumerate(classes):
            m = 1.0 / (1.0 + np.exp(-att[c]))
            m = cv2.resize((m * 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
            heat = cv2.addWeighted(img, 0.45, cv2.applyColorMap(m, cv2.COLORMAP_JET), 0.55, 0)
            cv2.putText(heat, f"{name} p={preds[c].probability:.2f}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (255, 255, 255), 2, cv2.LINE_AA)
            maps.append(heat)
        grid = np.vstack([np.hstack(maps[:2]), np.hstack(maps[2:])])
        with atomic_path(out / f"{group}-{drive.name}-{i:06d}.png", suffix=".png") as tmp:
            cv2.imwrite(tmp, grid)


def _confusion_plot(path: Path, confusion, classes, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.asarray(confusion, float)
    norm = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(3.8, 3.4))
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    for r in range(len(classes)):
        for c in range(len(classes)):
            ax.text(c, r, f"{100 * norm[r, c]:.0f}%\n({int(m[r, c])})", ha="center", va="center",
                    color="white" if norm[r, c] > 0.5 else "black", fontsize=8)
    ax.set_xticks(range(len(classes)), classes)
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("top-1 prediction")
    ax.set_ylabel("truth (demonstrated action)")
    ax.set_title(f"standard views, {title}")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
