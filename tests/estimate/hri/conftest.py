"""Real photographs put in Kinect-sized frames, for the RGB-D feature tests (test_detection.py, test_rgbd.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

KINECT_SIZE = (640, 480)  # width, height


def portrait_bgr() -> np.ndarray:
    """matplotlib's Grace Hopper portrait: a real frontal face looking into the lens."""
    import cv2
    import matplotlib

    return cv2.imread(str(Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"))


def on_kinect_frame(image: np.ndarray, k: float) -> tuple[np.ndarray, tuple[int, int]]:
    """``image`` (mono or colour) scaled by ``k`` and pasted at the middle of a 640 x 480 grey frame (cut where it
    overflows): the frame and the pasted image's offset (x, y)."""
    import cv2

    small = cv2.resize(image, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    width, height = KINECT_SIZE
    frame = np.full((height, width, *image.shape[2:]), 128, np.uint8)
    h, w = min(small.shape[0], height), min(small.shape[1], width)
    oy, ox = (height - h) // 2, (width - w) // 2
    frame[oy:oy + h, ox:ox + w] = small[:h, :w]
    return frame, (ox, oy)


def in_frame(p_px: np.ndarray, k: float, offset) -> np.ndarray:
    """A pixel of the photo in the frame it was scaled into (cv2.resize keeps pixel centres at (i + 0.5) k)."""
    return (p_px + 0.5) * k - 0.5 + offset
