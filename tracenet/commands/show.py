"""tracenet show DRIVE --out DIR: draw truth (and labels) on a drive's frames, PNGs and an MP4."""
from tracenet.commands import finite_float

HELP = "draw truth (and labels) on a drive's frames as PNGs and an MP4"
DESCRIPTION = (
    "Draw a drive's ground truth on its frames (green straight, blue left, red right; squares at "
    "the attention centres, distances in metres) and, with --labels, the labels.jsonl that `tracenet label` wrote for this drive (or any "
    "JSONL with one 'affordances' object per frame, like truth.jsonl) as hollow squares. Writes DIR/NNNNNN.png for "
    "every Nth frame and, with --mp4, DIR/<drive>.mp4.")


def add_arguments(p):
    p.add_argument("drive", metavar="DRIVE", help="drive log folder")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--labels", metavar="LABELS_JSONL", help="labels (or predictions) to draw as well")
    p.add_argument("--labels-style", default="label", choices=("label", "prediction"),
                   help="marker style for --labels (default label)")
    p.add_argument("--every", type=int, default=10, metavar="N", help="every Nth frame (default 10)")
    p.add_argument("--mp4", action="store_true", help="also write an MP4 of the drawn frames")
    p.add_argument("--fps", type=finite_float, default=10.0, help="MP4 frame rate (default 10)")


def read_labels(path, n_frames):
    """Per-frame rows {'affordances': [...]} from either a truth-like JSONL (one object per frame)
    or the labels.jsonl that `tracenet label` writes (one object per labelled frame, keyed by
    'frame'); errors name the line."""
    import json

    from runtime.errors import TraceNetError
    from runtime.files import not_text

    try:
        with open(path) as f:
            first = next((ln for ln in f if ln.strip()), "")
            for _ in f:  # the whole file decodes (a binary file is named, not a codec error)
                pass
    except UnicodeDecodeError as e:
        raise TraceNetError(f"{path}: {not_text(e, 'a JSONL file')}") from None
    try:
        flat = "frame" in json.loads(first) and "direction" in json.loads(first)
    except (json.JSONDecodeError, TypeError):
        flat = False
    if flat:
        from train.labels.labelset import read_drive_labels

        rows = [{"affordances": []} for _ in range(n_frames)]
        for lab in read_drive_labels(path):
            if lab["frame"] >= n_frames:
                raise TraceNetError(f"{path}: label for frame {lab['frame']}, but the drive has {n_frames} frames")
            rows[lab["frame"]] = {"affordances": [{"direction": lab["direction"], "visible": True, "u": lab["u"],
                                                   "v": lab["v"], "distance_m": lab["distance_m"]}]}
        return rows
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise TraceNetError(f"{path}:{n}: invalid JSON: {e.msg}") from None
            if not isinstance(row, dict) or not isinstance(row.get("affordances"), list):
                raise TraceNetError(f"{path}:{n}: each line needs an 'affordances' list")
            rows.append(row)
    if len(rows) != n_frames:
        raise TraceNetError(f"{path}: {len(rows)} lines, but the drive has {n_frames} frames")
    return rows


def run(args) -> int:
    import os
    from pathlib import Path

    import cv2

    from runtime.drivelog import read_drive
    from runtime.overlay import draw_affordances, put_text

    if args.every < 1:
        raise ValueError("--every must be at least 1")
    if args.mp4 and args.fps <= 0:
        raise ValueError(f"--fps must be positive, got {args.fps:g}")
    drive = read_drive(args.drive)
    labels = read_labels(args.labels, len(drive)) if args.labels else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    writer = None
    mp4 = out / f"{drive.name}.mp4"
    tmp_mp4 = out / f".{drive.name}.tmp.mp4"
    count = 0
    try:
        for i in range(0, len(drive), args.every):
            img = drive.image(i)
            row = 0
            if drive.truth is not None:
                draw_affordances(img, drive.truth[i].get("affordances", []), "truth", row=row)
                row += 1
            if labels is not None:
                draw_affordances(img, labels[i]["affordances"], args.labels_style, row=row)
                row += 1
            action = drive.truth[i].get("action") if drive.truth is not None else None
            caption = f"{drive.name} #{i} t={drive.frame_times[i]:.1f}s" + (f" action={action}" if action else "")
            put_text(img, caption, (6, img.shape[0] - 8), (255, 255, 255))
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise OSError(f"could not encode frame {i} as PNG")
            tmp = out / f".{i:06d}.png.tmp"
            tmp.write_bytes(buf.tobytes())
            os.replace(tmp, out / f"{i:06d}.png")
            if args.mp4:
                if writer is None:
                    writer = cv2.VideoWriter(str(tmp_mp4), cv2.VideoWriter_fourcc(*"mp4v"), args.fps,
                                             (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        raise OSError(f"could not open an MP4 writer for {mp4}")
                writer.write(img)
            count += 1
            if count % 100 == 0:
                print(f"  {count} frames drawn", flush=True)
    except BaseException:  # no half-written video left behind, under either name
        if writer is not None:
            writer.release()
        tmp_mp4.unlink(missing_ok=True)
        raise
    if writer is not None:
        writer.release()
        os.replace(tmp_mp4, mp4)
    print(f"wrote {count} frames to {out}" + (f" and {mp4}" if writer is not None else ""))
    return 0
