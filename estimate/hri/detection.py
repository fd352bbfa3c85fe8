"""Facial features in one RGB-D frame with offline models: the face, its rough pose class, the landmarks the
hierarchy reads (in :data:`drivers.sim.face.FACE_LANDMARK_NAMES`' labels) and their registered depths.

- **Face and rough pose** (pi1's class, §3.1): OpenCV's Haar cascades, frontal (``haarcascade_frontalface_default``)
  and profile (``haarcascade_profileface``, run on the image and on its mirror image). The profile cascade fires
  on a face whose nose points to the image's left: a subject facing an unmirrored camera who has turned to their
  right (checked on real photos of turned faces from Debian's opencv-doc: ``tests/estimate/hri/test_detection.py``);
  on the mirror image it finds those turned to their left. The largest hit is the face; the cascades that also fire
  on it give the class: frontal alone ``frontal``, a profile alone its side, both the side's half profile
  (``left_frontal``).
- **Landmarks**: dlib's 68-point shape predictor (the iBUG 300-W layout; the ``face-recognition-models`` package
  ships its weights) on the box dlib's HOG face detector finds about the Haar face, the neighbourhood brought to
  a face :data:`LANDMARK_FACE_PX` wide first (the HOG detector needs 80 px faces; a Kinect's at 3 m is ~30 px).
  A face the HOG detector does not confirm (a profile) gets no landmarks, as an off-the-shelf detector loses
  them (but its pupils: below). The 68 points name the image's left and right; for a subject facing the camera
  the image's left is the subject's right, so point 36 is ``eye_outer_right``.
- **Pupils**: the dark blob inside each eye's six-point contour: the centroid of its darkest quarter, weighted by
  how much darker than that quarter's bound each pixel is. An eye narrower than :data:`MIN_EYE_PX` has none.
  A face without landmarks still gets the pupils of the eyes OpenCV's Haar eye cascades find in it
  (:func:`estimate.face_detection.find_eyes`), each the dark blob of an eye-sized region about the hit
  (:data:`HAAR_EYE_REGION`): the pupils are head-pose features on their own.
- **Depth**: the median of the valid registered depth in a :data:`DEPTH_WINDOW_PX` window about each landmark
  (the Kinect leaves holes at edges), NaN with fewer than three valid pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from acquire.errors import ConfigError
from estimate.face_detection import cascade, find_eyes

__all__ = ["Box", "DetectedFace", "IBUG_68", "check_landmark_model", "detect_face_rgbd", "landmark_depths_m",
           "pupil_px", "rough_pose_face"]

INSTALL_HINT = "pip install 'gazerig[hri]' (dlib-bin and face-recognition-models, which ships dlib's weights)"
LANDMARK_FACE_PX = 160
MIN_EYE_PX = 4.0  # eye-corner distance in the frame: below it a pupil is a guess
DEPTH_WINDOW_PX = 5
_PUPIL_EYE_PX = 24.0  # an eye's corner distance in the patch its pupil is found in
_OVERLAP = 0.3  # intersection over union for two cascades' hits to be one face
NEAR_SIZES = (0.7, 1.45)  # a face searched about the last frame's: this share of its width, least and most
_HOG_THRESHOLD = -0.5  # dlib's detection score bound inside a Haar face's neighbourhood (its default is 0)

# iBUG 300-W points for the labels the hierarchy reads; the 68-point model has no ear points
# (31 and 35, the nostrils' outer bases, are the nearest the 68 points come to the alaria)
IBUG_68 = {"eye_outer_right": 36, "eye_inner_right": 39, "eye_inner_left": 42, "eye_outer_left": 45,
           "nasion": 27, "nose_tip": 30, "nose_wing_right": 31, "nose_wing_left": 35, "mouth_right": 48,
           "mouth_left": 54, "chin": 8}
_EYE_CONTOURS = {"right": slice(36, 42), "left": slice(42, 48)}
# an eye region about a Haar eye hit, as shares of the face box's width: half its width, half its height (an adult
# eye's fissure is ~30 x 10 mm on a ~180 mm box, widened for the hit's own error)
HAAR_EYE_REGION = (0.1, 0.045)
Box = tuple[int, int, int, int]  # x, y, width, height (pixels)


@dataclass(frozen=True)
class DetectedFace:
    box_px: Box  # the Haar hit
    pose: str  # a rough pose class of estimate.hri.submodels.ROUGH_POSE_CLASSES
    score: float  # the hit's neighbour count (detectMultiScale2)
    landmarks_px: dict[str, np.ndarray]  # label -> (2,) pixels; empty when dlib did not confirm the face


@cache
def _dlib_models():
    try:
        import dlib
        import face_recognition_models
    except ImportError as exc:
        raise ConfigError(f"facial landmarks need dlib and its 68-point model ({exc.name} is missing): "
                          f"{INSTALL_HINT}") from None
    predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    return dlib.get_frontal_face_detector(), predictor


def check_landmark_model() -> None:
    """A ConfigError with the install line when dlib or its weights are missing."""
    _dlib_models()


def _iou(a, b) -> float:
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    w = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    h = max(0, min(ay + ah, by + bh) - max(ay, by))
    inter = w * h
    return inter / (aw * ah + bw * bh - inter)


def _hits(name: str, gray: np.ndarray, min_face_px: int, max_face_px: int = 0) -> list[tuple[Box, float]]:
    boxes, neighbours = cascade(name).detectMultiScale2(gray, scaleFactor=1.1, minNeighbors=4,
                                                        minSize=(min_face_px, min_face_px),
                                                        maxSize=(max_face_px, max_face_px))
    return [(tuple(int(v) for v in b), float(n)) for b, n in zip(boxes, neighbours)]


def rough_pose_face(gray: np.ndarray, *, min_face_px: int = 20, max_face_px: int = 0,
                    plausible: Callable[[Box], bool] | None = None) -> tuple[Box, str, float] | None:
    """The largest Haar face from ``min_face_px`` to ``max_face_px`` wide (0: any) in the mono8 ``gray`` image,
    its rough pose class and its score (module docstring); None without a hit. ``plausible`` passes over hits
    it says are no face (a size that is no head's)."""
    import cv2

    width = gray.shape[1]
    sizes = (min_face_px, max_face_px)
    hits = {"frontal": _hits("haarcascade_frontalface_default.xml", gray, *sizes),
            "right": _hits("haarcascade_profileface.xml", gray, *sizes),
            "left": [((width - x - w, y, w, h), n) for (x, y, w, h), n in
                     _hits("haarcascade_profileface.xml", cv2.flip(gray, 1), *sizes)]}
    if plausible is not None:
        hits = {kind: [(box, n) for box, n in found if plausible(box)] for kind, found in hits.items()}
    every = [(box, n, kind) for kind, found in hits.items() for box, n in found]
    if not every:
        return None
    box, score, _ = max(every, key=lambda hit: hit[0][2] * hit[0][3])
    on_face = {kind: max((n for b, n in found if _iou(b, box) >= _OVERLAP), default=0.0)
               for kind, found in hits.items()}
    sides = [side for side in ("left", "right") if on_face[side]]
    if not sides or (len(sides) == 2 and on_face["frontal"]):  # both profiles' weak hits on a frontal face
        pose = "frontal"
    else:
        side = max(sides, key=on_face.get)  # both profiles and no frontal: the one that fires more surely
        pose = f"{side}_frontal" if on_face["frontal"] else side
    return box, pose, score


def _landmarks_68(gray: np.ndarray, box: Box) -> np.ndarray | None:
    """dlib's 68 points (pixels of ``gray``) for the face in ``box``, or None when its HOG detector finds no face
    there."""
    import cv2

    detector, predictor = _dlib_models()
    x, y, w, h = box
    margin = w // 2
    x0, y0 = max(0, x - margin), max(0, y - margin)
    crop = gray[y0:y + h + margin, x0:x + w + margin]
    scale = LANDMARK_FACE_PX / w
    up = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC if scale > 1 else cv2.INTER_AREA)
    rects, scores, _ = detector.run(up, 0, _HOG_THRESHOLD)
    centre = (np.array([x + w / 2, y + h / 2]) - (x0, y0)) * scale  # box edges, not pixel centres: both scale alike
    inside = [(s, r) for r, s in zip(rects, scores)
              if r.left() <= centre[0] <= r.right() and r.top() <= centre[1] <= r.bottom()]
    if not inside:
        return None
    shape = predictor(up, max(inside, key=lambda hit: hit[0])[1])
    points_up = np.array([(p.x, p.y) for p in shape.parts()], dtype=float)
    return (points_up + 0.5) / scale - 0.5 + (x0, y0)  # cv2.resize keeps pixel centres at (i + 0.5) / scale


def pupil_px(gray: np.ndarray, contour_px: np.ndarray) -> np.ndarray | None:
    """The pupil inside the eye contour ``contour_px`` (6, 2) of the mono8 ``gray`` image (module docstring); None
    for an eye narrower than :data:`MIN_EYE_PX`."""
    import cv2

    eye_px = float(np.linalg.norm(contour_px[3] - contour_px[0]))
    if eye_px < MIN_EYE_PX:
        return None
    scale = max(1.0, _PUPIL_EYE_PX / eye_px)  # a small eye enlarged: its blob's centroid falls between pixels
    lo = np.maximum(np.floor(contour_px.min(axis=0)).astype(int) - 1, 0)
    hi = np.ceil(contour_px.max(axis=0)).astype(int) + 2
    patch = gray[lo[1]:hi[1], lo[0]:hi[0]].astype(np.float32)
    if patch.size == 0:
        return None
    patch = cv2.resize(patch, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    mask = np.zeros(patch.shape, np.uint8)
    cv2.fillPoly(mask, [np.round((contour_px - lo + 0.5) * scale - 0.5).astype(np.int32)], 1)
    inside = mask > 0
    if inside.sum() < 6:
        return None
    bound = np.percentile(patch[inside], 25)
    weight = np.where(inside & (patch <= bound), bound - patch + 1.0, 0.0)
    rows, cols = np.indices(patch.shape)
    centroid = np.array([(weight * cols).sum(), (weight * rows).sum()]) / weight.sum()
    return (centroid + 0.5) / scale - 0.5 + lo  # pixel centres at integers, in the patch and the frame alike


def landmark_depths_m(depth: np.ndarray, depth_scale_m: float, uv_px: np.ndarray, image_size: tuple[int, int]
                      ) -> np.ndarray:
    """Each landmark's registered depth (m, module docstring); ``image_size`` (width, height) is the colour
    image's, whose pixels ``uv_px`` (N, 2) are in (a registered depth image may be smaller)."""
    h, w = depth.shape
    sx, sy = w / image_size[0], h / image_size[1]
    r = DEPTH_WINDOW_PX // 2
    out = np.full(len(uv_px), np.nan)
    for k, (u, v) in enumerate(uv_px):
        col, row = int(round((u + 0.5) * sx - 0.5)), int(round((v + 0.5) * sy - 0.5))
        if not (0 <= col < w and 0 <= row < h):  # a landmark dlib put outside the image has no depth
            continue
        window = depth[max(0, row - r):row + r + 1, max(0, col - r):col + r + 1]
        valid = window[window > 0]
        if len(valid) >= 3:
            out[k] = float(np.median(valid)) * depth_scale_m
    return out


def detect_face_rgbd(gray: np.ndarray, *, min_face_px: int = 20, plausible: Callable[[Box], bool] | None = None,
                     near: Box | None = None) -> DetectedFace | None:
    """The face in one frame: its Haar box, rough pose class and labelled landmarks with pupils (module
    docstring); None without a face. ``plausible``: as :func:`rough_pose_face`. ``near``, the last frame's face
    box, is searched first for a face of about its size (:data:`NEAR_SIZES`), in the box widened by its width and
    its height on each side (the cascades cost by the area and the scales they scan), the whole frame only when
    no face is found there; the landmarks are found in the whole frame either way."""
    found = None
    if near is not None:
        x, y, w, h = near
        x0, y0 = max(0, x - w), max(0, y - h)
        crop = gray[y0:y + 2 * h, x0:x + 2 * w]

        def shifted(box: Box) -> Box:
            return (box[0] + x0, box[1] + y0, box[2], box[3])

        inner = None if plausible is None else (lambda box: plausible(shifted(box)))
        found = rough_pose_face(crop, min_face_px=max(min_face_px, int(w * NEAR_SIZES[0])),
                                max_face_px=int(w * NEAR_SIZES[1]), plausible=inner)
        if found is not None:
            found = (shifted(found[0]), *found[1:])
    if found is None:
        found = rough_pose_face(gray, min_face_px=min_face_px, plausible=plausible)
    if found is None:
        return None
    box, pose, score = found
    points = _landmarks_68(gray, box)
    landmarks: dict[str, np.ndarray] = {}
    if points is not None:
        landmarks = {label: points[i] for label, i in IBUG_68.items()}
        contours = {side: points[part] for side, part in _EYE_CONTOURS.items()}
    else:
        contours = _haar_eye_regions(gray, box, pose)
    for side, contour in contours.items():
        pupil = pupil_px(gray, contour)
        if pupil is not None:
            landmarks[f"pupil_{side}"] = pupil
    return DetectedFace(box, pose, score, landmarks)


def _haar_eye_regions(gray: np.ndarray, box: Box, pose: str) -> dict[str, np.ndarray]:
    """Six-point eye regions (its image-left point first, its corners at 0 and 3, as dlib's contours) about the
    Haar eye cascades' hits in the face ``box``, by the subject's side. Facing the camera the image's left eye is
    the subject's right; in profile (``pose`` left or right) the box's halves say nothing of it, so the one eye
    found is the one turned to the camera (a subject turned to their right shows their left eye), and two are
    none (which is which cannot be told)."""
    half_w, half_h = (share * box[2] for share in HAAR_EYE_REGION)
    hexagon = np.array([[-1, 0], [-0.5, -1], [0.5, -1], [1, 0], [0.5, 1], [-0.5, 1]]) * (half_w, half_h)
    image_left, image_right = find_eyes(gray, box)
    if pose in ("left", "right"):
        found = [centre for centre in (image_left, image_right) if centre is not None]
        shown = "left" if pose == "right" else "right"
        return {shown: found[0] + hexagon} if len(found) == 1 else {}
    return {side: centre + hexagon for side, centre in (("right", image_left), ("left", image_right))
            if centre is not None}
