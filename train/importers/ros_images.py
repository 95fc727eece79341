"""sensor_msgs/Image and sensor_msgs/CompressedImage -> 8-bit, 3-channel BGR frames.

Encodings follow sensor_msgs/image_encodings.hpp; Bayer patterns map to OpenCV's codes the way
cv_bridge maps them (OpenCV names a pattern by its second row, so ROS rggb = OpenCV "BG").
"""
from __future__ import annotations

import sys
from functools import lru_cache

import numpy as np

from .common import ImporterError

@lru_cache(maxsize=1)
def _layouts():
    """encoding (lower case) -> (channels, numpy dtype, OpenCV conversion to BGR or None)."""
    import cv2

    return {
        "bgr8": (3, np.uint8, None),
        "8uc3": (3, np.uint8, None),  # cv_bridge reads an untyped 3-channel image as BGR
        "rgb8": (3, np.uint8, cv2.COLOR_RGB2BGR),
        "bgra8": (4, np.uint8, cv2.COLOR_BGRA2BGR),
        "rgba8": (4, np.uint8, cv2.COLOR_RGBA2BGR),
        "mono8": (1, np.uint8, cv2.COLOR_GRAY2BGR),
        "8uc1": (1, np.uint8, cv2.COLOR_GRAY2BGR),
        "mono16": (1, np.uint16, cv2.COLOR_GRAY2BGR),
        "bgr16": (3, np.uint16, None),
        "rgb16": (3, np.uint16, cv2.COLOR_RGB2BGR),
        "yuv422": (2, np.uint8, cv2.COLOR_YUV2BGR_UYVY),  # ROS "yuv422" is UYVY
        "uyvy": (2, np.uint8, cv2.COLOR_YUV2BGR_UYVY),
        "yuv422_yuy2": (2, np.uint8, cv2.COLOR_YUV2BGR_YUYV),
        "yuyv": (2, np.uint8, cv2.COLOR_YUV2BGR_YUYV),
        "bayer_rggb8": (1, np.uint8, cv2.COLOR_BayerBG2BGR),
        "bayer_bggr8": (1, np.uint8, cv2.COLOR_BayerRG2BGR),
        "bayer_gbrg8": (1, np.uint8, cv2.COLOR_BayerGR2BGR),
        "bayer_grbg8": (1, np.uint8, cv2.COLOR_BayerGB2BGR),
    }


SUPPORTED_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "rgb16", "bgr16", "8UC1", "8UC3",
                       "yuv422", "yuv422_yuy2", "uyvy", "yuyv",
                       "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8")


def check_encoding(encoding: str, where: str) -> None:
    if encoding.lower() not in _layouts():
        raise ImporterError(f"{where}: unsupported image encoding '{encoding}' "
                            f"(supported: {', '.join(SUPPORTED_ENCODINGS)})")


def image_to_bgr(msg, where: str) -> np.ndarray:
    """A deserialized sensor_msgs/Image -> (H, W, 3) uint8 BGR."""
    import cv2

    check_encoding(msg.encoding, where)
    channels, dtype, code = _layouts()[msg.encoding.lower()]
    h, w = int(msg.height), int(msg.width)
    row = w * channels * np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or msg.step < row or data.size < msg.step * h:
        raise ImporterError(f"{where}: {msg.encoding} image {w}x{h} with step {msg.step} needs "
                            f"{max(msg.step, row) * h} bytes, message has {data.size}")
    rows = data[: msg.step * h].reshape(h, msg.step)[:, :row]  # drop row padding
    img = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)
    if dtype == np.uint16:
        if bool(msg.is_bigendian) != (sys.byteorder == "big"):
            img = img.byteswap()
        img = (img >> 8).astype(np.uint8)  # keep the top 8 bits: drive logs are 8-bit
    if channels == 1:
        img = img[:, :, 0]
    return img if code is None else cv2.cvtColor(img, code)


def compressed_to_frame(msg, where: str):
    """A deserialized sensor_msgs/CompressedImage -> (bytes to store as-is or None, ext, BGR image).

    JPEG and PNG frames that already are 8-bit, 3-channel BGR are kept byte for byte (no second
    lossy encoding); anything else is converted and re-encoded by the caller.
    """
    import cv2

    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise ImporterError(f"{where}: '{fmt}' is a depth image, not a camera image")
    raw = np.asarray(msg.data, dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImporterError(f"{where}: compressed image (format '{fmt}') does not decode")
    # image_transport writes "<source encoding>; <codec> compressed <stored encoding>"
    stored = fmt.rsplit("compressed", 1)[-1].strip().lower() if "compressed" in fmt else ""
    converted = False
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
        converted = True
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        converted = True
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        converted = True
    if stored.startswith("rgb"):  # a publisher that stored RGB order in the file
        img = img[:, :, ::-1].copy()
        converted = True
    head = raw[:8].tobytes()
    ext = "jpg" if head[:3] == b"\xff\xd8\xff" else "png" if head == b"\x89PNG\r\n\x1a\n" else None
    keep = None if converted or ext is None else raw.tobytes()
    return keep, ext, img
