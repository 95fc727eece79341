"""Draw road affordances on frames: truth, labels or predictions (no torch; OpenCV only).

Colours (BGR) follow the paper's figures: straight green, left blue, right red.  Each item is
a dict with "direction", and where it is visible "u", "v" (attention centre, pixels) and
"distance_m".  `style` picks the marker: "truth" filled squares, "label" hollow squares,
"prediction" hollow squares with a cross, so two kinds can share one picture.
"""
from __future__ import annotations

import cv2
import numpy as np

COLORS = {"straight": (0, 200, 0), "left": (255, 0, 0), "right": (0, 0, 255)}
STYLES = ("truth", "label", "prediction")
SQUARE = 8   # half side of the attention-centre square, pixels


def draw_affordances(img_bgr: np.ndarray, items, style: str = "truth", header: bool = True,
                     scale: float = 1.0, row: int = 0) -> np.ndarray:
    """Draw items on img_bgr in place and return it.

    header writes a line such as "truth: S 15.0m  L 8.1m" at the top (row selects the line, so
    truth and predictions can be listed one under the other); scale multiplies u, v (for an
    image drawn at another size than the one the items were made for).
    """
    if style not in STYLES:
        raise ValueError(f"unknown overlay style '{style}' (expected one of {', '.join(STYLES)})")
    text = []
    for it in items:
        d = it.get("direction")
        if d not in COLORS:
            raise ValueError(f"unknown direction '{d}' (expected straight, left or right)")
        color = COLORS[d]
        dist = it.get("distance_m")
        text.append((f"{d[0].upper()} {dist:.1f}m" if dist is not None else d[0].upper(), color))
        if it.get("visible", True) is False or it.get("u") is None or it.get("v") is None:
            continue
        u, v = float(it["u"]) * scale, float(it["v"]) * scale
        p0 = (int(round(u - SQUARE)), int(round(v - SQUARE)))
        p1 = (int(round(u + SQUARE)), int(round(v + SQUARE)))
        if style == "truth":
            cv2.rectangle(img_bgr, p0, p1, (255, 255, 255), -1)
            cv2.rectangle(img_bgr, (p0[0] + 2, p0[1] + 2), (p1[0] - 2, p1[1] - 2), color, -1)
        else:
            cv2.rectangle(img_bgr, p0, p1, color, 2)
            if style == "prediction":
                cv2.line(img_bgr, p0, p1, color, 1)
                cv2.line(img_bgr, (p0[0], p1[1]), (p1[0], p0[1]), color, 1)
        if dist is not None:
            put_text(img_bgr, f"{dist:.1f}", (p1[0] + 3, p0[1] + 10), color)
    if header:
        x = 6
        y = 16 + 18 * row
        x = put_text(img_bgr, f"{style}:", (x, y), (255, 255, 255))
        for t, color in text or [("none", (200, 200, 200))]:
            x = put_text(img_bgr, t, (x + 8, y), color)
    return img_bgr


def put_text(img, s, org, color, size: float = 0.45) -> int:
    """Text with a black outline (readable on any background); returns the x just after it.

    The outline is the same thin text shifted by a pixel each way: a thicker stroke would be
    laid out wider than the text it outlines."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    x, y = org
    for dx, dy in ((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
        cv2.putText(img, s, (x + dx, y + dy), font, size, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, s, (x, y), font, size, color, 1, cv2.LINE_AA)
    (w, _), _ = cv2.getTextSize(s, font, size, 1)
    return x + w


