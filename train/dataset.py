"""Training views from partially labelled frames: labels -> (images, targets) batches.

One training example is a labelled frame: its image, its one demonstrated class, attention
centre and distance.  A batch draws frames class-balanced (each class equally often, after
the paper's straight downsampling), mirrors half of them (left <-> right), cuts one view of a
kind drawn from S / P / N in equal proportions with the Path Sampler, and applies the
appearance augmentation to the view.  A frame may also carry extras: directions other drives
took at the same place (train/labels/crossdrive.py), located by their own attention centres;
a view gets +1 / -1 / unknown for each of them from where its safe zone lies (`zone_target`),
the same rule the paper's positive and negative views apply to the assigned class.  A frame may
also list absent directions (the frame is on its own turn, no drive took them there, or its own
next turn is just beyond the horizon: `tracenet label --absent-on-turn` / `--absent-consensus` /
`--absent-beyond-horizon`): those are -1 in every view of the frame.  Frames with absences only
(on the robot's own turn with the turn out of view: `tracenet label --absent-unseen-turn`,
absences.jsonl) have no class to balance, no centre and no distance: with `absence_views` > 0 a
view is drawn from them with that probability, a crop anywhere in the frame, -1 for its absent
directions and unknown for everything else (view kind "A").
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from runtime.drivelog import read_drive
from train.model.config import CLASSES
from train.model.photometric import SUBSAMPLE, frame_statistics
from train.views import (KINDS, PartialLabel, View, crop, mirror_class, mirror_image, mirror_label, negative_view,
                         outside_zone_cells, safe_zone, sample_views, stack_targets, zone_box)


@dataclass(frozen=True)
class Example:
    drive: int          # index into FrameStore.drives
    frame: int          # index into that drive's images.txt
    label: PartialLabel
    extras: tuple = ()  # PartialLabel of directions other drives took here (train/labels/crossdrive.py)
    absent: tuple = ()  # class indices no drive took here: known negatives in every view
    teacher: tuple = ()  # whole frames: (K,) targets from a trained net (train/teacher.py); the above win
    pseudo: bool = False  # the frame has no label: `label` is the teacher's likeliest class, for balancing only


@dataclass(frozen=True)
class AbsenceExample:
    """A frame known only by what is not drivable there (absences.jsonl)."""
    drive: int          # index into FrameStore.drives
    frame: int
    absent: tuple       # class indices: known negatives in every view


class FrameStore:
    """Decoded frames by (drive, frame), cached in memory (uint8 BGR; ~0.6 MB per 628x314 frame)."""

    def __init__(self, drive_paths):
        self.drives = [read_drive(p) for p in drive_paths]
        self._cache = {}

    def image(self, drive: int, frame: int) -> np.ndarray:
        key = (drive, frame)
        img = self._cache.get(key)
        if img is None:
            img = self._cache[key] = self.drives[drive].image(frame)
        return img


def examples_from_labels(index_path):
    """(drive paths, [Example]) from a `tracenet label` output (labels-index.json)."""
    from train.labels.labelset import read_labels

    paths, examples = [], []
    for d, (drive_path, rows) in enumerate(read_labels(index_path)):
        paths.append(Path(drive_path))
        for r in rows:
            extras = tuple(PartialLabel.from_direction(e["direction"], e["u"], e["v"], e["distance_m"])
                           for e in r.get("extra", []))
            absent = tuple(CLASSES.index(a) for a in r.get("absent", []))
            examples.append(Example(d, int(r["frame"]), PartialLabel.from_direction(
                r["direction"], r["u"], r["v"], r["distance_m"]), extras, absent))
    return paths, examples


def absences_from_labels(index_path) -> list:
    """[AbsenceExample] of a `tracenet label --absent-unseen-turn` output, drives numbered in the
    index's order (as examples_from_labels numbers them); [] for labels without absences."""
    from train.labels.labelset import read_absences

    return [AbsenceExample(d, int(r["frame"]), tuple(CLASSES.index(a) for a in r["absent"]))
            for d, (_, rows) in enumerate(read_absences(index_path)) for r in rows]


def truth_examples(drives, drive_ids, skip=frozenset()) -> list:
    """Every frame of these drives that has a truth row, as an Example classed by truth's
    action: the pool of the whole-frame oracle (`tracenet train --oracle-truth --batch 0
    --full-frames N`).  Unlabelled frames are in it too (drive ends, late in a turn), since the
    decoder meets them; the label's centre and distance are unused there.  skip: (drive, frame)
    pairs left out (the validation frames)."""
    out = []
    for d in drive_ids:
        for i, row in enumerate(drives[d].truth or []):
            if row["action"] in CLASSES and (d, i) not in skip:
                out.append(Example(d, i, PartialLabel.from_direction(row["action"], 0.0, 0.0, 0.0)))
    return out


def teacher_examples(labelled, drive_ids, scores, lo: float, hi: float, skip=frozenset()) -> list:
    """Every frame of these drives as a whole-frame Example carrying the teacher's targets
    (train/teacher.py): a labelled frame keeps its label, extras and absences (which override
    the teacher in `ViewSampler.full_batch`); an unlabelled one is `pseudo`, classed by the
    teacher's likeliest direction.  scores: per drive id, (F, K) teacher probabilities.
    skip: (drive, frame) pairs left out (the validation frames)."""
    from train.teacher import frame_targets

    by_frame = {(e.drive, e.frame): e for e in labelled}
    out = []
    for d in drive_ids:
        y = frame_targets(scores[d], lo, hi)   # (F, K)
        for i in range(len(y)):
            if (d, i) in skip:
                continue
            ex = by_frame.get((d, i))
            if ex is None:
                ex = Example(d, i, PartialLabel(int(np.argmax(scores[d][i])), 0.0, 0.0, 0.0), pseudo=True)
            out.append(replace(ex, teacher=tuple(float(t) for t in y[i])))
    return out


def _by_class(examples) -> list:
    """Indices of the examples of each class (the class-balanced draw)."""
    cls = np.array([e.label.cls for e in examples], dtype=int)
    return [np.flatnonzero(cls == c) for c in range(len(CLASSES))]


def zone_target(view_box, image_hw, u: float, v: float, zone_hw=(90, 160)) -> float:
    """A located class's multi-label target in a view of an image (H, W): +1 when its safe zone
    around (u, v) (views.zone_box: shifted into the image, as the assigned class's is) lies
    inside the view (a positive view of it), -1 when the zone is disjoint from the view (a
    negative view of it), 0 (unknown) when the view cuts the zone."""
    x0, y0, x1, y1 = view_box
    zx0, zy0, zx1, zy1 = zone_box(image_hw, u, v, zone_hw)
    if zx0 >= x0 and zx1 <= x1 and zy0 >= y0 and zy1 <= y1:
        return 1.0
    if zx1 <= x0 or zx0 >= x1 or zy1 <= y0 or zy0 >= y1:
        return -1.0
    return 0.0


def extra_targets(view, extras, image_hw, zone_hw=(90, 160)) -> None:
    """Set the view's multi-label entries of the extra (located) classes in place; every other
    class keeps the view's own target (the assigned class) or stays unknown."""
    for e in extras:
        view.targets["ml"][e.cls] = zone_target(view.box, image_hw, e.u, e.v, zone_hw)


def oracle_targets(view, truth_row: dict, assigned: int, image_hw, mirrored: bool = False,
                   zone_hw=(90, 160)) -> None:
    """Complete the view's multi-label target in place from the frame's truth (the oracle).

    The assigned class keeps the view's own target.  Every other class: absent from the frame's
    truth -> -1; present with a visible centre whose safe zone lies inside the view -> +1; whose
    zone is disjoint from the view -> -1 (as a negative view); otherwise (or invisible) unknown.
    image_hw: the frame's (H, W); mirrored: the frame was mirrored (left <-> right, u -> W - 1 - u)."""
    ml = view.targets["ml"]
    mirror_width = image_hw[1] if mirrored else None
    present = {}
    for a in truth_row.get("affordances", []):
        name = a["direction"]
        if mirror_width is not None:
            name = {"left": "right", "right": "left"}.get(name, name)
        if name in CLASSES:
            u = a.get("u")
            if u is not None and mirror_width is not None:
                u = mirror_width - 1 - u
            present[CLASSES.index(name)] = (u, a.get("v")) if a.get("visible", True) and u is not None else None
    for k in range(len(CLASSES)):
        if k == assigned:
            continue
        if k not in present:
            ml[k] = -1.0
        elif present[k] is None:
            ml[k] = 0.0
        else:
            ml[k] = zone_target(view.box, image_hw, *present[k], zone_hw)


def oracle_frame_targets(truth_row: dict, mirrored: bool = False) -> np.ndarray:
    """(K,) frame-level targets from the frame's truth (the oracle of a whole frame): +1 for a
    direction listed with a visible centre, 0 (unknown) for one listed but invisible, -1 for one
    not listed.  mirrored: the frame was mirrored (left <-> right)."""
    y = np.full(len(CLASSES), -1.0, np.float32)
    for a in truth_row.get("affordances", []):
        if a["direction"] in CLASSES:
            k = CLASSES.index(a["direction"])
            y[mirror_class(k) if mirrored else k] = 1.0 if a.get("visible", True) else 0.0
    return y


def to_tensor(views_bgr, mean, std) -> torch.Tensor:
    """List of (S, S, 3) uint8 BGR -> (N, 3, S, S) float, RGB, normalised with mean / std."""
    x = np.stack(views_bgr)[..., ::-1].astype(np.float32) / 255.0    # (N, S, S, 3) RGB 0..1
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))  # (N, 3, S, S)


class ViewSampler:
    """Draws batches of views; deterministic given the numpy Generator passed to `batch`."""

    def __init__(self, store: FrameStore, examples, view_size=224, kinds=KINDS, mirror=True,
                 class_balanced=True, augmenter=None, mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225),
                 zone_negatives=None, zone_hw=(90, 160), oracle=False, frame_stats=False, extra_anchor=0.0,
                 frame_examples=None, centres=(), absences=(), absence_views=0.0):
        """frame_stats: also return each view's frame statistics (targets["frame_stats"], (N, 2, 3)),
        for a model with per-frame photometric normalisation (train/model/photometric.py); the
        statistics are those of the whole frame under the view's photometric augmentation.
        zone_negatives: None (the paper's supervision), or (stride, (cell x offset, cell y
        offset), margin px) to add the outside-the-safe-zone cell masks of S / P views.
        oracle: fill the unknown multi-label entries from the drives' truth.jsonl (`oracle_targets`):
        the fully supervised upper bound of the comparisons, never a way to train the product.
        extra_anchor: the probability that a frame with extras has its view cut around one of them
        (drawn evenly) instead of its own direction: that extra is then the view's assigned class
        (its S / P / N view, top-1 and, on an S view, its distance from the other drive's track),
        and the frame's own direction becomes a located extra.  As that other drive's own frame
        at this place would be labelled; 0 (default): views follow the frame's own direction.
        frame_examples: the pool `full_batch` draws whole frames from (truth_examples,
        teacher_examples); default: the views' examples.
        centres: class indices whose S / P views also carry their attention centre in view
        pixels, moved with the geometric jitter (targets["centre_xy"] (N, 2), targets["centre_cls"]
        (N,): -1 for N views, other classes and centres the jitter moves out of the view), for
        losses.centre_loss; () (default): none.
        absences: AbsenceExample frames; absence_views: the probability that a view is drawn
        from them (`_absence_view`), 0 (default): never (and no random number is spent on it)."""
        if not examples:
            raise ValueError("no labelled frames to train on")
        self.store, self.examples, self.size = store, list(examples), view_size
        self.frame_examples = list(frame_examples) if frame_examples is not None else self.examples
        if not self.frame_examples:
            raise ValueError("no whole frames to train on")
        self.kinds, self.mirror, self.augmenter = tuple(kinds), mirror, augmenter
        # Standard views carry the distance target, which rests on the camera's fixed geometry:
        # they get the photometric part of the augmentation only, never shift / scale / roll.
        self.augmenter_fixed = None
        if augmenter is not None:
            self.augmenter_fixed = type(augmenter)(replace(augmenter.config, geometric_prob=0.0))
        self.mean, self.std = mean, std
        self.zone_negatives, self.zone_hw, self.oracle = zone_negatives, tuple(zone_hw), oracle
        self.frame_stats, self.centres = frame_stats, tuple(centres)
        if not 0.0 <= extra_anchor <= 1.0:
            raise ValueError(f"extra_anchor {extra_anchor}: must lie in [0, 1]")
        self.extra_anchor = float(extra_anchor)
        if not 0.0 <= absence_views < 1.0:
            raise ValueError(f"absence_views {absence_views}: must lie in [0, 1)")
        self.absences, self.absence_views = list(absences), float(absence_views)
        self.by_class = _by_class(self.examples)
        self.frames_by_class = _by_class(self.frame_examples)
        self.class_balanced = class_balanced
        self._views_fit = None   # _some_view_fits: None until first asked

    def _some_view_fits(self) -> bool:
        """Whether a view of one of self.kinds fits some frame the batch can draw.  S and P views
        always fit; a negative view does not where no crop avoids the safe zone (narrow or low
        frames).  Checked without touching the batch's random stream, once."""
        if self._views_fit is None:
            self._views_fit = any(k in ("S", "P") for k in self.kinds)
            probe = np.random.default_rng(0)
            for ex in ([] if self._views_fit else self.examples):
                hw = self.store.image(ex.drive, ex.frame).shape[:2]
                anchors = (ex.label, *ex.extras) if self.extra_anchor else (ex.label,)
                labels = [m for a in anchors for m in ((a, mirror_label(a, hw[1])) if self.mirror else (a,))]
                if any(negative_view(hw, a, probe, self.size, self.zone_hw) is not None for a in labels):
                    self._views_fit = True
                    break
        return self._views_fit

    def _frame_statistics(self, img, params) -> np.ndarray:
        """The view's frame statistics: the frame under the view's light, colour, tone and noise
        (geometry, shadows, blur and JPEG move the statistics little and are left out), rendered
        on the rows and columns the statistics read (photometric.SUBSAMPLE)."""
        if params is not None:
            small = np.ascontiguousarray(img[::SUBSAMPLE, ::SUBSAMPLE])
            light = replace(params, geometric=None, shadows=[], blur_sigma=None, motion=None, jpeg_quality=None)
            return frame_statistics(self.augmenter.apply(small, light)[0], self.mean, self.std, step=1)
        return frame_statistics(img, self.mean, self.std)

    def class_counts(self) -> dict:
        return {name: int(len(ix)) for name, ix in zip(CLASSES, self.by_class)}

    def _draw_example(self, rng, whole_frame: bool = False) -> Example:
        pool, by_class = (self.frame_examples, self.frames_by_class) if whole_frame else (self.examples, self.by_class)
        if self.class_balanced:
            present = [ix for ix in by_class if len(ix)]
            ix = present[rng.integers(len(present))]
            return pool[int(ix[rng.integers(len(ix))])]
        return pool[int(rng.integers(len(pool)))]

    def _absence_view(self, rng):
        """(pixels, View of kind "A", frame statistics or None, lift) from a frame with absences
        only: a crop anywhere (the absences hold for the whole frame), mirrored half the time,
        with the full augmentation; no class is assigned, so no top-1, distance or zone mask."""
        ex = self.absences[int(rng.integers(len(self.absences)))]
        img, absent = self.store.image(ex.drive, ex.frame), list(ex.absent)
        if self.mirror and rng.random() < 0.5:
            img, absent = mirror_image(img), [mirror_class(k) for k in absent]
        h, w = img.shape[:2]
        x0, y0 = int(rng.integers(0, w - self.size + 1)), int(rng.integers(0, h - self.size + 1))
        k = len(CLASSES)
        ml = np.zeros(k, np.float32)
        ml[absent] = -1.0
        view = View("A", x0, y0, self.size, {"ml": ml, "dist": np.zeros(k, np.float32),
                                             "dist_mask": np.zeros(k, np.float32), "top1": -1, "cls": -1})
        pixels, params, lift = crop(img, view), None, float(h - (y0 + self.size))
        if self.augmenter is not None:
            params = self.augmenter.sample(rng, pixels.shape)
            pixels, _ = self.augmenter.apply(np.ascontiguousarray(pixels), params, None)
            if params.geometric is not None:
                lift += params.geometric[2]
        return pixels, view, self._frame_statistics(img, params) if self.frame_stats else None, lift

    def batch(self, rng, n: int):
        crops, views, outside, stats, lifts, centres = [], [], [], [], [], []
        retry = False   # the slot's negative view did not fit: draw again, labelled
        while len(views) < n:
            # once per view slot: a labelled frame, or (with probability absence_views) an
            # absences-only one; a retry keeps the slot labelled, so the share stays absence_views
            if not retry and self.absence_views and self.absences and rng.random() < self.absence_views:
                pixels, view, st, lift = self._absence_view(rng)
                crops.append(np.ascontiguousarray(pixels))
                views.append(view)
                outside.append(None)
                centres.append(((0.0, 0.0), -1))
                lifts.append(lift)
                if self.frame_stats:
                    stats.append(st)
                continue
            retry = False
            ex = self._draw_example(rng)
            img, label, extras, absent = self.store.image(ex.drive, ex.frame), ex.label, ex.extras, ex.absent
            mirrored = self.mirror and rng.random() < 0.5
            if mirrored:
                w = img.shape[1]
                img, label, extras = mirror_image(img), mirror_label(label, w), [mirror_label(e, w) for e in extras]
                absent = [mirror_class(k) for k in absent]
            if extras and self.extra_anchor and rng.random() < self.extra_anchor:
                j = int(rng.integers(len(extras)))
                label, extras = extras[j], [label, *extras[:j], *extras[j + 1:]]
            kind = self.kinds[rng.integers(len(self.kinds))]
            got = sample_views(img.shape[:2], label, rng, kinds=(kind,), size=self.size, zone_hw=self.zone_hw)
            if not got:  # a negative view that does not fit this frame
                if not self._some_view_fits():   # nor any other: drawing again would never end
                    raise ValueError(f"no {'/'.join(self.kinds)} view fits any training frame: a negative "
                                     f"{self.size}-pixel view must avoid the {self.zone_hw[0]}x{self.zone_hw[1]} "
                                     "safe zone inside the frame; add S or P views (--views)")
                retry = True
                continue
            view = got[0]
            if view.kind == "S" and zone_target(view.box, img.shape[:2], label.u, label.v, self.zone_hw) < 1:
                # the safe zone reaches above the standard view (a tall frame, a centre near the
                # horizon): the view does not show its class, so it says nothing of it (a +1
                # here, and a zone mask of all cells, would contradict each other); the distance,
                # read off the ground the view does show, still holds
                view.targets["ml"][label.cls] = 0.0
                view.targets["top1"] = view.targets["cls"] = -1
            if extras:
                extra_targets(view, extras, img.shape[:2], self.zone_hw)
            for k in absent:  # absent from the whole frame, so from every view of it
                view.targets["ml"][k] = -1.0
            if self.oracle:
                row = self.store.drives[ex.drive].truth[ex.frame]
                oracle_targets(view, row, label.cls, img.shape[:2], mirrored, self.zone_hw)
            # two known positives in one view (extras, the oracle): a softmax over "only the
            # assigned class" would train the other known-present class down, so top-1 learns
            # nothing here (the paper's one-class-per-view assumption does not hold)
            if int((view.targets["ml"] > 0).sum()) > 1:
                view.targets["top1"] = -1
            pixels = crop(img, view)
            zone = None
            if self.zone_negatives is not None and view.targets["cls"] >= 0:   # S / P views
                zx0, zy0, zx1, zy1 = safe_zone(img.shape[:2], label, self.zone_hw)
                # the zone's outer pixel edges (pixel centres at integers, as the cells' 16 j + 7.5
                # are): its pixels zx0 .. zx1 - 1 span zx0 - 0.5 .. zx1 - 0.5, symmetric under the mirror
                zone = np.array([[zx0, zy0], [zx1, zy0], [zx0, zy1], [zx1, zy1]], float) - (view.x0 + 0.5, view.y0 + 0.5)
            # the assigned class's attention centre, a point that moves with the pixels like the zone
            centre = None
            if view.targets["cls"] >= 0 and label.cls in self.centres:
                centre = np.array([[label.u - view.x0, label.v - view.y0]], float)
            params = None
            # pixels from the view's bottom edge down to the frame's (TraceNet.cell_rows)
            lift = float(img.shape[0] - (view.y0 + view.size))
            if self.augmenter is not None:
                aug = self.augmenter_fixed if view.kind == "S" else self.augmenter
                params = aug.sample(rng, pixels.shape)
                moved = [q for q in (zone, centre) if q is not None]
                pixels, moved = aug.apply(np.ascontiguousarray(pixels), params,
                                          np.concatenate(moved) if moved else None)  # points move with the pixels
                if zone is not None:
                    zone, moved = moved[:4], moved[4:]
                if centre is not None:
                    centre = moved
                if params.geometric is not None:
                    lift += params.geometric[2]   # content moved down by dy came from dy higher up the frame
            if self.frame_stats:
                stats.append(self._frame_statistics(img, params))
            if zone is not None:
                stride, offset, margin = self.zone_negatives
                box = (*zone.min(axis=0), *zone.max(axis=0))  # corners -> (x0, y0, x1, y1)
                outside.append(outside_zone_cells(box, self.size, stride, offset, margin))
            else:
                outside.append(None)
            inside = centre is not None and bool(np.all((centre > -0.5) & (centre < self.size - 0.5)))
            centres.append((centre[0], int(view.targets["cls"])) if inside else ((0.0, 0.0), -1))
            crops.append(np.ascontiguousarray(pixels))
            views.append(view)
            lifts.append(lift)
        stacked = stack_targets(views, outside if self.zone_negatives is not None else None)
        stacked["lift"] = np.asarray(lifts, np.float32)   # (N,)
        if self.centres:
            stacked["centre_xy"] = np.array([c for c, _ in centres], np.float32).reshape(-1, 2)  # (N, 2) view px
            stacked["centre_cls"] = np.array([k for _, k in centres], np.int64)                  # (N,)
        if self.frame_stats:
            stacked["frame_stats"] = np.stack(stats)  # (N, 2, 3)
        targets = {k: torch.from_numpy(v) for k, v in stacked.items()}
        return to_tensor(crops, self.mean, self.std), targets, [v.kind for v in views]

    def full_batch(self, rng, n: int):
        """n whole frames with their frame-level multi-label targets (TrainConfig.full_frames).

        A view cannot say what the whole image says: its global max sees only the view, while the
        decoder's runs over the full frame, where a road seen from the middle of the robot's own
        turn fires a direction the label calls absent.  Here the max runs where the decoder's
        does.  Targets (N, K): +1 for the assigned class and the extras (a whole frame contains
        every safe zone), -1 for the absent directions, 0 (unknown) for the rest.  Photometric
        augmentation only, as for a standard view; no frame statistics: a whole frame is
        normalised with its own, as at run time.  Measured on the demo campus: it fits the
        absences and misses more positives (docs/benchmarks.md, "What the net gets wrong on a
        drive it trained on"); off by default.  With the oracle the targets are the frame's truth
        instead (oracle_frame_targets); with a teacher (Example.teacher) its targets fill the
        entries the trajectory leaves unknown.  -> (x (N, 3, H, W), ml targets (N, K))."""
        frames, ml = [], np.zeros((n, len(CLASSES)), np.float32)
        for i in range(n):
            ex = self._draw_example(rng, whole_frame=True)
            img = self.store.image(ex.drive, ex.frame)
            own, located, absent = ex.label.cls, [e.cls for e in ex.extras], list(ex.absent)
            mirrored = self.mirror and rng.random() < 0.5
            if mirrored:
                img, own = mirror_image(img), mirror_class(own)
                located, absent = [mirror_class(k) for k in located], [mirror_class(k) for k in absent]
            if self.oracle:
                ml[i] = oracle_frame_targets(self.store.drives[ex.drive].truth[ex.frame], mirrored)
            else:
                for k, t in enumerate(ex.teacher):
                    ml[i, mirror_class(k) if mirrored else k] = t
                ml[i, absent] = -1.0
                # (crossdrive never lists a located direction as absent); a pseudo frame has no own
                ml[i, [*located] if ex.pseudo else [own, *located]] = 1.0
            if self.augmenter_fixed is not None:
                params = self.augmenter_fixed.sample(rng, img.shape)
                img, _ = self.augmenter_fixed.apply(np.ascontiguousarray(img), params)
            frames.append(np.ascontiguousarray(img))
        return to_tensor(frames, self.mean, self.std), torch.from_numpy(ml)
