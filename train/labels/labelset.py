"""Label files: OUT/labels-index.json, OUT/<name>/labels.jsonl and, when asked for,
OUT/<name>/absences.jsonl (frames with known negatives only; format: docs/labels.md).

The index is written last, so an index on disk means every labels.jsonl it names is complete;
every file goes through a temporary name and os.replace (runtime.drivelog.atomic_write_text).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

from runtime.drivelog import atomic_write_text
from runtime.errors import TraceNetError
from runtime.files import not_text

from .actions import CLASSES

INDEX_NAME = "labels-index.json"
LABEL_KEYS = ("frame", "t", "image", "direction", "u", "v", "distance_m", "state")
EXTRA_KEYS = ("direction", "u", "v", "distance_m", "from", "match_m")  # "extra": optional list of these
# "absent": optional list of direction names known not to be drivable here (train/labels/crossdrive.py)
DRIVE_KEYS = ("name", "drive", "labels", "frames", "labelled")
ABSENCE_KEYS = ("frame", "t", "image", "turn", "absent")   # one row of absences.jsonl


class LabelFileError(TraceNetError):
    def __init__(self, path, message, line=None):
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")


def safe_name(name: str) -> str:
    """A folder name from a drive name (letters, digits, . _ - only)."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._") or "drive"
    return s


def unique_names(names):
    """Folder-safe names, made unique by a suffix _2, _3, ... that no other name holds:
    ["run", "run", "run_2"] gives run, run_3, run_2 (the suffix is checked against every name,
    not only those with the same base, or two drives would share one labels.jsonl)."""
    bases = [safe_name(n) for n in names]
    used, out = set(), []
    for i, base in enumerate(bases):
        cand, k = base, 1
        # a later drive's own name is kept for it: a suffix never takes it
        while cand in used or (cand != base and cand in bases[i + 1:]):
            k += 1
            cand = f"{base}_{k}"
        used.add(cand)
        out.append(cand)
    return out


def write_labels(out_dir, version: str, params: dict, seed: int, drives):
    """Write every drive's labels, then the index.

    drives: list of dicts {"name", "drive" (path), "frames" (int), "labels" (list of label dicts),
    optionally "inputs" (input_hashes of the drive when it was read; tracenet train checks them)
    and "absences" (rows of ABSENCE_KEYS: frames with known negatives only, written to
    <name>/absences.jsonl and named in the index when the key is there, even empty)}.
    Returns the index path.
    """
    out_dir = Path(out_dir)
    # an index left by an earlier run would describe the label files this run is replacing:
    # it goes first, so an interrupted run leaves no index rather than a wrong one
    (out_dir / INDEX_NAME).unlink(missing_ok=True)
    entries = []
    for name, d in zip(unique_names([d["name"] for d in drives]), drives):
        rel = f"{name}/labels.jsonl"
        lines = []
        for lab in d["labels"]:
            missing = [k for k in LABEL_KEYS if k not in lab]
            if missing:
                raise ValueError(f"label for frame {lab.get('frame')} lacks {', '.join(missing)}")
            row = {k: lab[k] for k in LABEL_KEYS}
            if lab.get("extra"):  # directions other drives took here (train/labels/crossdrive.py)
                row["extra"] = [{k: e[k] for k in EXTRA_KEYS if k in e} for e in lab["extra"]]
            if lab.get("absent"):  # known negatives (train/labels/crossdrive.py)
                row["absent"] = list(lab["absent"])
            lines.append(json.dumps(row))
        atomic_write_text(out_dir / rel, "".join(x + "\n" for x in lines))
        root = Path(d["drive"]).resolve()
        entry = {"name": name, "drive": str(root), "labels": rel,
                 "frames": int(d["frames"]), "labelled": len(d["labels"])}
        if "absences" in d:
            rel_a = f"{name}/absences.jsonl"
            atomic_write_text(out_dir / rel_a, "".join(json.dumps({k: a[k] for k in ABSENCE_KEYS}) + "\n"
                                                       for a in d["absences"]))
            entry |= {"absences": rel_a, "absence_frames": len(d["absences"])}
        else:
            # one an earlier run wrote here (labelled with --absent-unseen-turn, now without)
            # describes frames this run did not judge: the index no longer names it, so it goes
            (out_dir / name / "absences.jsonl").unlink(missing_ok=True)
        if d.get("inputs"):  # sha256 of the drive's LABEL_INPUTS as labelled (input_hashes)
            entry["inputs"] = dict(d["inputs"])
        entries.append(entry)
    index = {"version": version, "params": params, "seed": int(seed), "drives": entries}
    path = out_dir / INDEX_NAME
    atomic_write_text(path, json.dumps(index, indent=1) + "\n")
    return path


def read_index(index_path) -> dict:
    path = Path(index_path)
    if path.is_dir():
        path = path / INDEX_NAME
    if not path.is_file():
        raise LabelFileError(path, "missing label index")
    try:
        index = json.loads(path.read_text())
    except UnicodeDecodeError as e:
        raise LabelFileError(path, not_text(e, "a labels index")) from None
    except json.JSONDecodeError as e:
        raise LabelFileError(path, f"invalid JSON: {e.msg}", e.lineno) from None
    for key in ("version", "params", "seed", "drives"):
        if not isinstance(index, dict) or key not in index:
            raise LabelFileError(path, f"missing key '{key}'")
    if not isinstance(index["drives"], list):
        raise LabelFileError(path, "'drives' must be a list")
    for i, d in enumerate(index["drives"]):
        for key in DRIVE_KEYS:
            if not isinstance(d, dict) or key not in d:
                raise LabelFileError(path, f"drives[{i}] lacks '{key}'")
    rels = [d["labels"] for d in index["drives"]]
    for i, rel in enumerate(rels):
        if rel in rels[:i]:
            raise LabelFileError(path, f"drives[{i}] names the label file {rel} of drives[{rels.index(rel)}]")
    return index


def _number(x) -> bool:
    """A finite JSON number (not true / false, which Python counts as ints)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_label(lab, path, n):
    if not isinstance(lab, dict):
        raise LabelFileError(path, "expected a JSON object", n)
    for key in LABEL_KEYS:
        if key not in lab:
            raise LabelFileError(path, f"missing key '{key}'", n)
    if lab["direction"] not in CLASSES:
        raise LabelFileError(path, f"direction '{lab['direction']}' is not one of {', '.join(CLASSES)}", n)
    for key in ("t", "u", "v", "distance_m"):
        if not _number(lab[key]):
            raise LabelFileError(path, f"'{key}' must be a finite number", n)
    if not isinstance(lab["frame"], int) or isinstance(lab["frame"], bool) or lab["frame"] < 0:  # true is an int
        raise LabelFileError(path, "'frame' must be a non-negative integer", n)
    extra = lab.get("extra", [])
    if not isinstance(extra, list):
        raise LabelFileError(path, "'extra' must be a list", n)
    for j, e in enumerate(extra):
        if not isinstance(e, dict) or e.get("direction") not in CLASSES or e["direction"] == lab["direction"]:
            raise LabelFileError(path, f"extra[{j}]: 'direction' must be one of {', '.join(CLASSES)} "
                                       "other than the label's own", n)
        for key in ("u", "v", "distance_m"):
            if not _number(e.get(key)):
                raise LabelFileError(path, f"extra[{j}]: '{key}' must be a finite number", n)
    absent = lab.get("absent", [])
    taken = {lab["direction"], *(e["direction"] for e in extra)}
    if not isinstance(absent, list) or any(a not in CLASSES or a in taken for a in absent) \
            or len(set(absent)) != len(absent):
        raise LabelFileError(path, f"'absent' must list distinct directions among {', '.join(CLASSES)} that "
                                   "are neither the label's own nor an extra's", n)


def _check_absence(row, path, n):
    if not isinstance(row, dict):
        raise LabelFileError(path, "expected a JSON object", n)
    for key in ("frame", "t", "turn", "absent"):
        if key not in row:
            raise LabelFileError(path, f"missing key '{key}'", n)
    if not isinstance(row["frame"], int) or isinstance(row["frame"], bool) or row["frame"] < 0:
        raise LabelFileError(path, "'frame' must be a non-negative integer", n)
    if not _number(row["t"]):
        raise LabelFileError(path, "'t' must be a finite number", n)
    if row["turn"] not in CLASSES or row["turn"] == CLASSES[0]:
        raise LabelFileError(path, f"'turn' must be one of {', '.join(CLASSES[1:])}", n)
    absent = row["absent"]
    if not isinstance(absent, list) or not absent or any(a not in CLASSES or a == row["turn"] for a in absent) \
            or len(set(absent)) != len(absent):
        raise LabelFileError(path, f"'absent' must list distinct directions among {', '.join(CLASSES)} "
                                   "other than the frame's turn", n)


def _lines(f, path):
    """The lines of text file f; a non-UTF-8 file is a LabelFileError naming it."""
    try:
        yield from f
    except UnicodeDecodeError as e:
        raise LabelFileError(path, not_text(e, "a labels file")) from None


def read_drive_labels(path, check=_check_label):
    """The rows of one labels.jsonl (or, with check=_check_absence, one absences.jsonl), checked
    and in increasing frame order."""
    path = Path(path)
    if not path.is_file():
        raise LabelFileError(path, "missing labels file")
    out, last = [], -1
    with open(path) as f:
        for n, raw in enumerate(_lines(f, path), start=1):
            if not raw.strip():
                continue
            try:
                lab = json.loads(raw)
            except json.JSONDecodeError as e:
                raise LabelFileError(path, f"invalid JSON: {e.msg}", n) from None
            check(lab, path, n)
            if lab["frame"] <= last:
                raise LabelFileError(path, f"frame {lab['frame']} is not after frame {last}", n)
            last = lab["frame"]
            out.append(lab)
    return out


# The files of a drive log that a label depends on: its pose, its frame, its pixel frame.
LABEL_INPUTS = ("poses.txt", "images.txt", "camera.yaml")


def input_hashes(drive_root) -> dict:
    """sha256 of each LABEL_INPUTS file of a drive log, recorded in the index beside its labels."""
    from runtime.files import sha256_file

    return {name: sha256_file(Path(drive_root) / name) for name in LABEL_INPUTS}


def check_against_drives(index_path, drives) -> None:
    """The labels name frames of these drives (DriveLog, in the index's order): each label's
    frame exists and, where the label gives its `image`, it is that frame's image; the index's
    frame count is the drive's.  A drive re-recorded or re-imported since `tracenet label` ran
    would otherwise train on other frames than were labelled, or fail minutes in."""
    path = Path(index_path)
    root = path if path.is_dir() else path.parent
    index = read_index(path)
    index_file = path / INDEX_NAME if path.is_dir() else path
    for entry, drive in zip(index["drives"], drives):
        n = len(drive)
        if "frames" in entry and int(entry["frames"]) != n:
            raise LabelFileError(index_file,
                                 f"{entry['drive']}: labelled with {entry['frames']} frames, the drive has {n} "
                                 "now (re-run tracenet label)")
        recorded = entry.get("inputs") or {}  # indices written before 2026-12-24 have none
        now = input_hashes(drive.root) if recorded else {}
        for name, digest in recorded.items():
            if now.get(name) != digest:
                raise LabelFileError(index_file, f"{entry['drive']}: {name} has changed since it was labelled "
                                                 "(re-run tracenet label)")
        for key in ("labelled", "absence_frames"):
            if key in entry and (isinstance(entry[key], bool) or not isinstance(entry[key], int)):
                raise LabelFileError(index_file,
                                     f"{entry['drive']}: '{key}' must be a whole number, not {entry[key]!r}")
        _check_frames(root / entry["labels"], entry, drive, n, entry.get("labelled"))
        if entry.get("absences"):
            # the trainer checks this file even when it does not train on it (no --absence-views):
            # read it with its own checks first, so a damaged file names its line
            read_drive_labels(root / entry["absences"], _check_absence)
            _check_frames(root / entry["absences"], entry, drive, n, entry.get("absence_frames"))


def _check_frames(labels, entry, drive, n, expected=None) -> None:
    """Every row of a labels / absences file names a frame of the drive, by its image; and there
    are as many rows as the index counted (a copy cut short at a line break is valid JSON lines)."""
    rows = 0
    with open(labels) as f:
        for line, raw in enumerate(f, start=1):
            if not raw.strip():
                continue
            rows += 1
            lab = json.loads(raw)
            frame = lab["frame"]
            if frame >= n:
                raise LabelFileError(labels, f"frame {frame}: {entry['drive']} has {n} frames", line)
            if "image" in lab and lab["image"] != drive.frame_paths[frame]:
                raise LabelFileError(labels, f"frame {frame} is '{lab['image']}' here and "
                                             f"'{drive.frame_paths[frame]}' in {entry['drive']} "
                                             "(re-run tracenet label)", line)
    if expected is not None and rows != expected:
        raise LabelFileError(labels, f"{rows} rows, the index counted {expected} "
                                     "(a copy cut short? re-run tracenet label)")


def read_labels(index_path):
    """[(absolute drive path, [label dict, ...]), ...] in the index's order (for the trainer)."""
    path = Path(index_path)
    root = path if path.is_dir() else path.parent
    index = read_index(path)
    return [(d["drive"], read_drive_labels(root / d["labels"])) for d in index["drives"]]


def read_absences(index_path):
    """[(absolute drive path, [absence row, ...]), ...] in the index's order; drives labelled
    without absences (or before they existed) have none."""
    path = Path(index_path)
    root = path if path.is_dir() else path.parent
    index = read_index(path)
    return [(d["drive"], read_drive_labels(root / d["absences"], _check_absence) if d.get("absences") else [])
            for d in index["drives"]]
