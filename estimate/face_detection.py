"""The face and both eyes in a webcam image, with OpenCV's Haar cascades (they ship in opencv-python-headless < 5).

The face is the largest frontal-face detection; the eyes are searched in its upper part, brought to one size,
and in each half of the face the eye-cascade hit nearest where an eye sits is kept (the cascades find eyebrows
and nostrils too). An image gives no :class:`FaceObservation` unless both eyes are
found: a gaze model needs both crops.

Image coordinates are OpenCV's (x right, y down, pixels). ``eye_image_left`` is the eye on the image's left,
the person's right eye on a webcam that is not mirrored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

__all__ = ["FaceObservation", "cascade", "detect_face", "find_eyes"]

# the eyes lie in this top share of a frontal-face box, about these points of it (x, y as shares of its width,
# height: the image-left eye, then the image-right)
_EYE_BAND = 0.6
_EYE_AT = ((0.3, 0.4), (0.7, 0.4))
_FACE_WIDTH_PX = 220
_EYE_CASCADES = ("haarcascade_eye.xml", "haarcascade_eye_tree_eyeglasses.xml")


@dataclass(frozen=True)
class FaceObservation:
    box_px: tuple[int, int, int, int]  # x, y, width, height of the face
    eye_image_left_px: np.ndarray  # (2,) centre of the eye on the image's left
    eye_image_right_px: np.ndarray  # (2,)

    @property
    def eyes_midpoint_px(self) -> np.ndarray:
        return (self.eye_image_left_px + self.eye_image_right_px) / 2

    @property
    def eye_distance_px(self) -> float:
        return float(np.linalg.norm(self.eye_image_right_px - self.eye_image_left_px))

    @property
    def roll_deg(self) -> float:
        """The eye line's tilt in the image, clockwise positive (the image-right eye lower: y is down)."""
        dx, dy = self.eye_image_right_px - self.eye_image_left_px
        return math.degrees(math.atan2(dy, dx))


@cache
def cascade(name: str):
    import cv2

    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + name)
    if cascade.empty():
        raise RuntimeError(f"OpenCV's {name} is missing from {cv2.data.haarcascades}: reinstall "
                           "opencv-python-headless < 5 (5.x dropped the Haar cascades)")
    return cascade


def _largest(boxes) -> tuple[int, int, int, int] | None:
    boxes = [tuple(int(v) for v in b) for b in boxes]
    return max(boxes, key=lambda b: b[2] * b[3]) if boxes else None


def find_eyes(gray: np.ndarray, face: tuple[int, int, int, int]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The centres (pixels of ``gray``) of the eyes in the face box ``face``: the one on the image's left, then the
    one on its right (module docstring), None where the eye cascades find none."""
    import cv2

    x, y, w, h = face
    # the eye cascade is trained on 20 px eyes: a face brought to one size finds them at any distance
    k = _FACE_WIDTH_PX / w
    band = cv2.resize(gray[y:y + int(h * _EYE_BAND), x:x + w], None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    # two cascades, their hits pooled: each misses an eye the other finds (and the second one sees through glasses)
    boxes = [box for name in _EYE_CASCADES for box in cascade(name).detectMultiScale(
        band, scaleFactor=1.05, minNeighbors=3, minSize=(18, 18), maxSize=(_FACE_WIDTH_PX // 3,) * 2)]
    # each box's middle, from the enlarged band back to pixel centres of gray (cv2.resize: (i + 0.5) / k - 0.5)
    centres = np.array([(bx + bw / 2, by + bh / 2) for bx, by, bw, bh in boxes]).reshape(-1, 2) / k - 0.5
    # an eyebrow or a nostril passes the cascade too: in each half the candidate nearest where an eye sits
    eyes: list[np.ndarray | None] = []
    for expected in _EYE_AT:
        side = centres[(centres[:, 0] < w / 2) == (expected[0] < 0.5)]
        eyes.append(side[np.argmin(np.linalg.norm(side - np.array(expected) * (w, h), axis=1))] + (x, y)
                    if len(side) else None)
    return eyes[0], eyes[1]


def detect_face(gray: np.ndarray, *, min_face_px: int = 60) -> FaceObservation | None:
    """The largest face in the mono8 ``gray`` image with both its eyes, or None."""
    face = _largest(cascade("haarcascade_frontalface_default.xml").detectMultiScale(
        gray, scaleFactor=1.1, minNeighbors=5, minSize=(min_face_px, min_face_px)))
    if face is None:
        return None
    image_left, image_right = find_eyes(gray, face)
    if image_left is None or image_right is None:
        return None
    return FaceObservation(face, image_left, image_right)
