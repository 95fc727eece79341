"""Drives -> partial labels: features, synchronisation, sticky HDP-HMM, states -> actions, labels.

`segment(tracks, params)` is the array-level core (also what the bench times);
`label_drives(paths, out_dir, params)` reads drive logs, writes labels, figures and a report.
"""
from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from runtime.errors import TraceNetError

from . import hdphmm
from .actions import CLASSES, DEFAULT_STRAIGHT_BELOW, classify_states, describe
from .crossdrive import CrossDriveParams, complete_across_drives
from .features import FeatureParams, drive_tracks
from .partial import TrackLabels, label_drive, unseen_turn_absences
from .sync import SyncParams, consensus_path, synchronise

UNITS = {"angular_speed": "rad/s", "curvature": "1/m"}


@dataclass
class LabelParams:
    max_distance: float = 15.0
    features: FeatureParams = field(default_factory=FeatureParams)
    sync: SyncParams = field(default_factory=SyncParams)
    hmm: hdphmm.HMMConfig = field(default_factory=hdphmm.HMMConfig)
    noise_fraction: float = 0.02  # prior emission variance as a fraction of the data's variance
    straight_below: float | None = None  # |state mean| under this is straight; None: per feature
    stage_ratio: float = 0.5  # turn-in/out stages weaker than this x the turn's state are straight
    path: str = "consensus"  # "consensus": the own future path moved onto the drives' mean line; "own": as driven
    min_turn_deg: float = 25.0  # turning runs that turn the heading less are straight (clean_turns)
    cross_drive: CrossDriveParams = field(default_factory=CrossDriveParams)  # extras from other drives
    seed: int = 0

    def straight_threshold(self) -> float:
        if self.straight_below is not None:
            return self.straight_below
        return DEFAULT_STRAIGHT_BELOW[self.features.feature]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["straight_below"] = self.straight_threshold()
        return d


@dataclass
class Segmentation:
    reference: object  # sync.Reference
    track_nodes: list  # node index per sample, per track
    node_state: np.ndarray  # (N,) HMM state of each reference node
    node_class: np.ndarray  # (N,) class index of each node
    states: list  # actions.StateInfo, by mean
    hmm: hdphmm.HMMResult
    seconds_sync: float
    seconds_hmm: float


def _say(log, msg):
    if log is not None:
        log(msg)


def segment(tracks, params: LabelParams = LabelParams(), log=print) -> Segmentation:
    """Synchronise tracks onto a reference and segment its chains with the sticky HDP-HMM."""
    t0 = time.perf_counter()
    ref, track_nodes = synchronise(tracks, params.sync)
    t1 = time.perf_counter()
    chains = ref.chains()
    _say(log, f"reference: {len(ref)} nodes in {len(chains)} chains, "
              f"{np.mean(ref.drives):.1f} drives per node on average ({t1 - t0:.1f} s)")
    sequences = [ref.feature[c] for c in chains]
    y = np.concatenate(sequences)
    prior = hdphmm.NIX2Prior.from_data(y, params.noise_fraction)
    every = max(1, params.hmm.sweeps // 8)

    def progress(sweep, n, ll, used):
        if sweep % every == 0 or sweep == n:
            _say(log, f"  HDP-HMM sweep {sweep}/{n}: log-likelihood {ll:.1f}, {used} states in use")

    result = hdphmm.fit(sequences, params.hmm, prior, seed=params.seed, progress=progress)
    t2 = time.perf_counter()
    node_state = np.empty(len(ref), dtype=np.int64)
    for c, z in zip(chains, result.z):
        node_state[c] = z
    states, cls_of = classify_states(ref.feature, node_state, params.straight_threshold())
    node_class = np.array([cls_of[int(s)] for s in node_state], dtype=np.int64)
    _say(log, f"HDP-HMM: {result.sweeps} sweeps in {t2 - t1:.1f} s ({result.sweeps_per_s:.1f} sweeps/s), "
              f"{result.n_sampled_states} states sampled, {len(states)} after merging duplicates")
    for line in describe(states, UNITS[params.features.feature]):
        _say(log, line)
    return Segmentation(ref, track_nodes, node_state, node_class, states, result, t1 - t0, t2 - t1)


def track_labels(tracks, seg: Segmentation, params: "LabelParams"):
    """TrackLabels (class and state per sample) for each track, turns cleaned (clean_turns)."""
    mean_of = {s.state: s.mean for s in seg.states}
    out = []
    for tr, nodes in zip(tracks, seg.track_nodes):
        state = seg.node_state[nodes]
        strength = np.abs(np.array([mean_of[int(k)] for k in state])) if len(state) else np.zeros(0)
        # a piece cut by a pose gap or by the recording's start or end may hold only part of a
        # turn: at its ends the turn is measured on every track through the same reference node
        ends = (turn_through(seg, tracks, nodes[0]), turn_through(seg, tracks, nodes[-1])) if len(nodes) \
            else (0.0, 0.0)
        cls = clean_turns(seg.node_class[nodes], strength, tr.yaw, params.stage_ratio,
                          np.radians(params.min_turn_deg), max(1, int(round(1.5 / params.features.ds))),
                          ends_turned=ends)
        p = consensus_path(tr, nodes, seg.reference) if params.path == "consensus" else tr.p
        out.append(TrackLabels(tr.t, p, cls, state))
    return out


def turn_through(seg: Segmentation, tracks, node: int) -> float:
    """Heading change (rad) of the largest turn through a reference node: over every track that
    passed it, the run of the node's class holding that pass, from the sample before the run to
    the one after it; 0 for a straight node.  (The reference's chains break wherever a piece
    starts or ends, so the tracks, not the chains, say how far a turn goes.)"""
    v = seg.node_class[node]
    best = 0.0
    if v == 0:
        return best
    for tr, nodes in zip(tracks, seg.track_nodes):
        hits = np.nonzero(nodes == node)[0]
        if not len(hits):
            continue
        same = seg.node_class[nodes] == v
        i = int(hits[0])
        lo, hi = i, i
        while lo > 0 and same[lo - 1]:
            lo -= 1
        while hi < len(nodes) - 1 and same[hi + 1]:
            hi += 1
        best = max(best, float(abs(tr.yaw[min(hi + 1, len(nodes) - 1)] - tr.yaw[max(lo - 1, 0)])))
    return best


def _runs(x):
    """(start, stop, value) of the runs of equal values in x."""
    cut = np.nonzero(np.diff(x))[0] + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(x)]])
    return [(int(a), int(b), int(x[a])) for a, b in zip(starts, stops)]


def clean_turns(cls, strength, yaw, stage_ratio: float, min_turn_rad: float, gap_samples: int,
                ends_turned=(0.0, 0.0)):
    """Per-sample classes of one track, made into turns that a road has.

    1. Straight gaps shorter than gap_samples between two runs of the same turn join the turn.
    2. Turn-in / turn-out stages: at both ends of a turning run, samples whose state's |mean|
       is below stage_ratio times the run's strongest become straight.  A driver who keeps
       to one side swings across before a turn; that swerve is a weakly-turning state next to
       the turn (the paper's 5-state result), not part of the road's turning arc.  A run made
       of weak states only (a sweeping bend) keeps all of them.
    3. Runs that turn the heading by less than min_turn_rad (a kink, a swerve, a noisy node)
       become straight: no single node's median angular speed may become "the nearest turn"
       of every frame 15 m before it.  A run that touches the track's first or last sample may
       be the rest of a turn the track does not hold (a pose gap or the recording's start or end
       cut it): there the heading change is at least ends_turned[0] or [1], the largest turn any
       track made through that end's reference node (turn_through), so the rest of a real turn
       is not relabelled straight.
    """
    cls = np.asarray(cls).copy()
    if len(cls) == 0:
        return cls
    runs = _runs(cls)
    for i in range(1, len(runs) - 1):
        a, b, v = runs[i]
        if v == 0 and b - a < gap_samples and runs[i - 1][2] == runs[i + 1][2] != 0:
            cls[a:b] = runs[i - 1][2]
    for a, b, v in _runs(cls):
        if v == 0:
            continue
        core = np.nonzero(strength[a:b] >= stage_ratio * strength[a:b].max())[0]
        c0, c1 = a + int(core[0]), a + int(core[-1]) + 1
        cls[a:c0] = 0
        cls[c1:b] = 0
        turned = abs(yaw[min(c1, len(yaw) - 1)] - yaw[max(c0 - 1, 0)])
        if a == 0:
            turned = max(turned, ends_turned[0])
        if b == len(cls):
            turned = max(turned, ends_turned[1])
        if turned < min_turn_rad:
            cls[c0:c1] = 0
    return cls


def label_drives(drive_paths, out_dir, params: LabelParams = LabelParams(), log=print,
                 figures: bool = True, overlays: int = 6):
    """The whole of `tracenet label`. Returns a summary dict (also written to labels-report.json)."""
    from runtime.drivelog import check_image_sample, read_drive
    from runtime.files import folder_lock

    from .labelset import input_hashes, unique_names

    if not drive_paths:
        raise TraceNetError("no drive logs given")
    out_dir = Path(out_dir)
    drives, inputs = [], []
    for i, path in enumerate(drive_paths):
        d = read_drive(path)
        # hashed as read, so the index vouches for the files these labels came from (a file
        # rewritten while labelling runs is caught by tracenet train, not recorded as current)
        inputs.append(input_hashes(d.root))
        # labelling reads no pixels, but u / v are in camera.yaml's pixel frame: a drive whose
        # frames were resized (or do not decode) would get labels for another image
        check_image_sample(d)
        drives.append(d)
        _say(log, f"[{i + 1}/{len(drive_paths)}] read {d.root}: {len(d)} frames, {len(d.poses)} poses")
    names = unique_names([d.name for d in drives])  # the names of the label folders, used everywhere
    out_real = out_dir.resolve()
    targets = {out_real / name for name in names}   # every drive's label folder, not only its own
    for d in drives:
        root = d.root.resolve()
        if out_real == root or root in out_real.parents or root in targets:
            raise TraceNetError(f"--out {out_dir}: the labels would be written into the drive log {d.root}; "
                                "choose a folder outside the drives")
    # one run per folder: two runs into one --out would interleave label files and index
    with folder_lock(out_dir, "labelling"):
        return _label_into(drives, names, inputs, out_dir, params, log, figures, overlays)


def _label_into(drives, names, inputs, out_dir, params, log, figures, overlays):
    from runtime.drivelog import atomic_write_text
    from tracenet import __version__

    from . import figures as figs
    from .labelset import write_labels
    from .quality import (absent_quality, compare, extras_quality, format_summary, summarise, summarise_absent,
                          summarise_extras)

    if len(drives) == 1:
        _say(log, "warning: only one drive: the angular speed is that drive's own, with no averaging across drives")

    tracks, per_drive = [], []
    for i, d in enumerate(drives):
        trs, breaks = drive_tracks(i, d.poses.t, d.poses.p, d.poses.q, params.features, name=str(d.root))
        for b in breaks:
            _say(log, f"warning: {names[i]}: pose {b.kind} at t={b.time:.2f} s ({b.detail}); the drive is split there")
        if not trs:
            _say(log, f"warning: {names[i]}: no piece of at least {params.features.min_piece_m} m of travel; "
                      f"its frames stay unlabelled")
        tracks.extend(trs)
        per_drive.append(trs)
    if not tracks:
        raise TraceNetError(f"no drive has a usable track: each needs at least {params.features.min_piece_m} m of "
                            f"unbroken travel ({len(drives)} drive(s) given)")
    _say(log, f"features: {sum(len(t) for t in tracks)} track samples every {params.features.ds} m "
              f"({params.features.feature}) from {len(tracks)} pieces")

    seg = segment(tracks, params, log)
    tls = track_labels(tracks, seg, params)
    by_drive = {}
    for tr, tl in zip(tracks, tls):
        by_drive.setdefault(tr.drive, []).append(tl)

    results, reasons_all, quality_rows, poses = [], Counter(), [], []
    for i, d in enumerate(drives):
        p, q, valid = d.frame_poses()
        poses.append((p, q, valid))
        if valid.sum() < 0.5 * len(d):  # e.g. images.txt on an epoch clock, poses.txt on one from boot
            _say(log, f"warning: {names[i]}: only {int(valid.sum())} of {len(d)} frames lie within the poses' time "
                      f"span (frames {d.frame_times[0]:.3f}-{d.frame_times[-1]:.3f} s, poses {d.poses.t[0]:.3f}-"
                      f"{d.poses.t[-1]:.3f} s): do images.txt and poses.txt use one clock?")
        unseen = [] if params.cross_drive.unseen_turn else None
        labels, reasons = label_drive(by_drive.get(i, []), d.camera, d.frame_times, p, q, valid, params.max_distance,
                                      unseen)
        for lab in labels:
            lab["image"] = d.frame_paths[lab["frame"]]
        reasons_all.update(reasons)
        counts = Counter(lab["direction"] for lab in labels)
        _say(log, f"labels {names[i]}: {len(labels)}/{len(d)} frames ("
                  + ", ".join(f"{c} {counts.get(c, 0)}" for c in CLASSES) + ")"
                  + (("; unlabelled: " + ", ".join(f"{k} {v}" for k, v in reasons.items())) if reasons else ""))
        results.append({"name": names[i], "drive": str(d.root), "frames": len(d), "labels": labels,
                        "reasons": dict(reasons), "inputs": inputs[i]})
        if unseen is not None:
            results[-1]["absences"] = [{**row, "image": d.frame_paths[row["frame"]]}
                                       for row in unseen_turn_absences(unseen)]
        if d.truth is not None:
            quality_rows.extend(compare(labels, d.truth, len(d)))
    n_extra, n_absent = complete_across_drives(drives, poses, results, by_drive, params.max_distance,
                                               params.cross_drive)
    extras_summary = absent_summary = None
    if params.cross_drive.enabled and len(drives) > 1:
        _say(log, f"cross-drive: {n_extra} extra directions on "
                  f"{sum(1 for r in results for lab in r['labels'] if lab.get('extra'))} frames "
                  "(where another drive took another branch at the same place)")
        parts = [extras_quality(r["labels"], d.truth) for r, d in zip(results, drives) if d.truth is not None]
        if parts and n_extra:
            extras_summary = summarise_extras(parts)
            _say(log, f"  extras vs truth: {100 * extras_summary['in_truth']:.1f}% name a direction truth has there; "
                      f"centre median {extras_summary['px_median']:.1f} px, "
                      f"{100 * extras_summary['within_cell']:.1f}% within 16 px")
    cd = params.cross_drive
    if cd.enabled and cd.absent_enabled:
        on_turn = cd.on_turn + (f", straight from {cd.straight_after_deg:g} deg into it" if cd.straight_after_deg else "")
        sources = ([f"on the frame's own turn ({on_turn})"] if cd.on_turn != "none" else []) + \
            ([f"no drive of >= {cd.consensus_min_drives} took it"] if cd.consensus_min_drives else []) + \
            ([f"next turn {cd.absent_margin_m:g}-{cd.beyond_horizon_m:g} m past the horizon ({cd.beyond_classes})"]
             if cd.beyond_horizon_m > 0 else [])
        _say(log, f"cross-drive: {n_absent} absent directions on "
                  f"{sum(1 for r in results for lab in r['labels'] if lab.get('absent'))} frames "
                  f"({'; '.join(sources)})")
    if cd.unseen_turn:
        n_rows = sum(len(r["absences"]) for r in results)
        _say(log, f"absences: {n_rows} frames on their own turn with the turn out of view "
                  f"({sum(len(a['absent']) for r in results for a in r['absences'])} absent directions; "
                  "written to <drive>/absences.jsonl)")
        n_absent += n_rows   # (for the quality line below)
    if (cd.enabled and cd.absent_enabled) or cd.unseen_turn:
        # absences-only rows carry their source here (in memory only), as on-turn labels do
        rows = [r["labels"] + [a | {"absent_source": {c: "unseen" for c in a["absent"]}}
                               for a in r.get("absences", [])] for r in results]
        parts = [absent_quality(rw, d.truth) for rw, d in zip(rows, drives) if d.truth is not None]
        if parts and n_absent:
            absent_summary = summarise_absent(parts)
            _say(log, "  absent vs truth: " + "; ".join(
                f"{src} {v['absent']} ({100 * v['wrong']:.1f}% where truth has that direction)"
                for src, v in absent_summary.items() if v["absent"]))

    if not any(r["labels"] for r in results):
        raise TraceNetError(f"no frame of the {len(drives)} drive(s) got a label (unlabelled: "
                            + ", ".join(f"{k} {v}" for k, v in reasons_all.items()) + "); nothing written")
    # a report left by an earlier run would sit beside this run's index if this one is killed
    (out_dir / "labels-report.json").unlink(missing_ok=True)
    index_path = write_labels(out_dir, __version__, params.to_dict(), params.seed, results)
    _say(log, f"wrote {index_path}")
    report = {
        "version": __version__,
        "states": [asdict(s) | {"class": CLASSES[s.cls]} for s in seg.states],
        "hmm": {"sweeps": seg.hmm.sweeps, "sweeps_per_s": seg.hmm.sweeps_per_s,
                "sampled_states": seg.hmm.n_sampled_states, "best_sweep": seg.hmm.best_sweep,
                "alpha": seg.hmm.alpha, "gamma": seg.hmm.gamma, "kappa": seg.hmm.kappa},
        "reference": {"nodes": len(seg.reference), "chains": len(seg.reference.chains())},
        "seconds": {"sync": seg.seconds_sync, "hmm": seg.seconds_hmm},
        "frames": sum(r["frames"] for r in results),
        "labelled": sum(len(r["labels"]) for r in results),
        "unlabelled": dict(reasons_all),
        "absence_frames": sum(len(r.get("absences", [])) for r in results),
        "drives": [{k: r[k] for k in ("name", "drive", "frames", "reasons")} | {"labelled": len(r["labels"])}
                   for r in results],
    }
    if quality_rows:
        summary = summarise(quality_rows)
        report["quality"] = summary
        if extras_summary is not None:
            report["quality"]["extras"] = extras_summary
        if absent_summary is not None:
            report["quality"]["absent"] = absent_summary
        for line in format_summary(summary):
            _say(log, line)
    atomic_write_text(out_dir / "labels-report.json", json.dumps(report, indent=1, default=float) + "\n")
    if figures:
        top = figs.top_view(tracks, tls, out_dir / "route-classes.png")
        _say(log, f"wrote {top}")
        written = figs.overlays(drives, by_drive, results, params.max_distance, out_dir / "overlays", overlays)
        if written:
            _say(log, f"wrote {len(written)} overlay frames under {out_dir / 'overlays'}")
    return report
