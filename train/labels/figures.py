"""Pictures of the labelling: the route from above coloured by class (paper Fig. 9) and frames
with the projected future poses and the attention centre (paper Fig. 3)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from runtime.files import atomic_path

from .actions import CLASSES
from .labelset import safe_name
from .partial import label_one

# straight green, left blue, right red, as runtime/overlay.py and the paper's figures
RGB = {0: (0.1, 0.7, 0.2), 1: (0.15, 0.35, 0.95), 2: (0.9, 0.15, 0.15)}


def _atomic_save(path, save):
    """save(tmp_path) writes the file; it appears under `path` only when complete."""
    path = Path(path)
    with atomic_path(path, suffix=path.suffix) as tmp:
        save(tmp)
    return path


def top_view(tracks, track_labels, path):
    """All drives from above, every track sample coloured by its class."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    xy = np.concatenate([tr.p[:, :2] for tr in tracks])
    cls = np.concatenate([tl.cls for tl in track_labels])
    for c, name in enumerate(CLASSES):
        sel = cls == c
        ax.scatter(xy[sel, 0], xy[sel, 1], s=2, color=RGB[c], label=f"{name} ({100 * sel.mean():.0f}%)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"inferred driving actions, {len({tr.drive for tr in tracks})} drives")
    ax.legend(markerscale=6, loc="best")
    fig.tight_layout()
    out = _atomic_save(path, lambda p: fig.savefig(p))
    plt.close(fig)
    return out


def draw_frame(img, uv_points, point_cls, label, truth_row=None):
    """Projected future poses as dots in their class colour, the label's attention centre as a
    square (runtime.overlay's "label" style; the cross-drive extras beside it, same style), and
    truth's affordances when there are any; the directions the label calls absent as a line of
    text at the bottom."""
    import cv2

    from runtime.overlay import COLORS, draw_affordances, put_text

    for (u, v), c in zip(uv_points, point_cls):
        cv2.circle(img, (int(round(u)), int(round(v))), 3, COLORS[CLASSES[int(c)]], -1, lineType=cv2.LINE_AA)
    draw_affordances(img, [label, *label.get("extra", [])], style="label", row=0)
    if truth_row is not None:
        draw_affordances(img, truth_row.get("affordances", []), style="truth", row=1)
    if label.get("absent"):
        put_text(img, "absent: " + ", ".join(label["absent"]), (6, img.shape[0] - 8), (255, 255, 255))
    return img


def pick_frames(labels, n):
    """Up to n labelled frames, spread over the classes present and over time."""
    by = {c: [lab for lab in labels if lab["direction"] == c] for c in CLASSES}
    present = [c for c in CLASSES if by[c]]
    if not present or n <= 0:
        return []
    per = max(1, n // len(present))
    out = []
    for c in present:
        labs = by[c]
        k = min(per, len(labs))
        idx = np.linspace(0, len(labs) - 1, k + 2)[1:-1].round().astype(int)  # inside, not the ends
        out.extend(labs[i] for i in np.unique(idx))
    out = sorted(out, key=lambda lab: lab["frame"])[:n]
    # and a few frames completed across drives, if there are any (in place of the last picks)
    extra = [lab for lab in labels if lab.get("extra") and lab not in out]
    k = min(len(extra), max(1, n // 3)) if extra else 0
    if k:
        idx = np.unique(np.linspace(0, len(extra) - 1, k + 2)[1:-1].round().astype(int))
        out = sorted(out[:n - len(idx)] + [extra[i] for i in idx], key=lambda lab: lab["frame"])
    return out


def overlays(drives, track_labels_by_drive, results, max_distance, out_dir, n=6):
    """Overlay PNGs for up to n frames of the first drive that has labels."""
    import cv2

    written = []
    for old in Path(out_dir).glob("*.png"):  # a previous run's frames would be mistaken for these
        old.unlink()
    for i, (d, res) in enumerate(zip(drives, results)):
        if not res["labels"] or n <= 0:
            continue
        tls = track_labels_by_drive.get(i, [])
        p, q, _ = d.frame_poses()
        for lab in pick_frames(res["labels"], n):
            f = lab["frame"]
            tl = next(t for t in tls if t.t[0] <= d.frame_times[f] <= t.t[-1])
            _, _, detail = label_one(tl, d.camera, d.frame_times[f], p[f], q[f], max_distance)
            win = detail["window"]
            if detail.get("used") is not None:
                win = np.union1d(win, detail["used"])
            uv, ok = d.camera.project_world(tl.p[win], p[f], q[f])
            img = draw_frame(d.image(f), uv[ok], tl.cls[win][ok], lab, d.truth[f] if d.truth else None)
            path = Path(out_dir) / f"{safe_name(res['name'])}_{f:06d}_{lab['direction']}.png"
            written.append(_atomic_save(path, lambda tmp: cv2.imwrite(tmp, img) or _raise(tmp)))
        break
    return written


def _raise(path):
    raise OSError(f"{path}: could not write the overlay image")
