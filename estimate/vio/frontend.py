"""The VIO's visual front end: grey images from one camera in, feature tracks out.

:class:`FeatureTracker` turns a stream of mono8 images into :class:`TrackedFrame` records: per
feature its track id (unique and increasing over the tracker's life), its pixel position, its
undistorted normalised coordinates ``(x / z, y / z)`` (what :class:`estimate.vio.inputs.FeatureFrame`
and the back end eat, :meth:`TrackedFrame.as_feature_frame`) and how many frames it has been
tracked; and whether the frame is a keyframe. :meth:`TrackedFrame.as_keypoints` gives the
``Keypoints`` record the SLAM rig logs on ``/slam/features``.

It follows the feature tracker of VINS-Mono (T. Qin, P. Li, S. Shen, "VINS-Mono: A Robust and
Versatile Monocular Visual-Inertial State Estimator", IEEE T-RO 34(4), 2018, Sec. IV-A; its
``feature_tracker`` node), per frame:

1. **KLT** -- the last frame's features are tracked into the new image with pyramidal Lucas-Kanade
   (``cv2.calcOpticalFlowPyrLK``, a 21 px window on 3 pyramid levels, VINS-Mono's values);
2. **forward-backward check** -- each track is followed back into the last image and dropped when
   the round trip misses its start by more than ``fb_max_px`` (Kalal et al. 2010's
   forward-backward error; VINS-Fusion's ``FLOW_BACK`` uses 0.5 px);
3. **corner refinement** -- KLT aligns a translated window, so a track slides off its corner as the
   patch around it turns and shears across a fisheye image: on 20 s of the simulated room's
   images its tracks ended a median 2.1 px (p90 5.9 px) from the corner they began on. So each
   tracked point moves ``refine_gain`` of the way to the corner ``cv2.cornerSubPix`` (Foerstner's
   estimator) finds in its ``2 refine_window_px + 1`` neighbourhood, when that lies within
   ``max_refine_shift_px``; each new detection moves all the way (``goodFeaturesToTrack`` gives
   whole pixels, a pixel or so inside the corner). The partial step is a low-pass filter: a full
   one holds the drift as well but puts the refinement's own noise (0.2-0.3 px on these
   unsmoothed renders) into every frame, where frame-to-frame KLT is good to 0.08 px, and the
   epipolar RANSAC then drops a tenth of the tracks a frame. On the 12-frame sequence of the
   front end's tests, 0.3 keeps KLT's 0.1 px frame to frame and 97 % of tracks a frame; on the
   2-minute simulated session the VIO's mean error in the room (15 keyframes a second, no loop
   closure) fell from 1.06 deg / 6.5 cm to 0.18 deg / 1.6 cm (full steps in a 7 px window: 0.32
   deg / 4.7 cm). ``refine_window_px = 0`` turns it off (VINS-Mono has none);
4. **border and field of view** -- tracks within ``border_px`` of the image edge are dropped (VINS-Mono's
   ``inBorder``), and so are rays more than ``max_ray_angle_deg`` off the optical axis: a fisheye's
   normalised coordinates grow as ``tan(theta)`` and blow up towards 90 deg (VINS-Mono masks a
   fisheye's rim for the same reason);
5. **RANSAC** -- outliers between consecutive frames are rejected with an epipolar RANSAC on the
   undistorted normalised coordinates (VINS-Mono's ``rejectWithF``: a fundamental matrix on a
   virtual pinhole at 1 px; here ``cv2.findEssentialMat`` with focal 1 and the threshold
   ``ransac_px / focal_px``, the calibration being known). OpenCV's ``USAC_ACCURATE`` flavour of
   RANSAC refits the best sample's model on its inliers (local optimisation): plain ``RANSAC``
   keeps a five-point sample's noisy model, and on the simulated fisheye it dropped 2-7 % of
   clean tracks per frame, all 50-75 deg off the axis where the normalised plane stretches
   (true epipolar errors below 0.2 px); the refit drops about 1 %;
6. **thinning** -- the surviving tracks, longest tracked first, each claim a disc of
   ``min_distance_px`` in a mask; a track within a disc already claimed is dropped (VINS-Mono's
   ``setMask``, which sorts by track count so that long tracks win);
7. **detection** -- ``cv2.goodFeaturesToTrack`` (Shi-Tomasi, ``quality_level``, ``min_distance_px``)
   tops the tracks up to ``max_features`` on the area the mask leaves free, each new corner a new id.

Keyframes follow VINS-Mono's parallax rule (``FeatureManager::addFeatureCheckParallax``): a frame is
a keyframe when the tracks it shares with the last keyframe moved by ``min_keyframe_parallax_px``
on average (``parallax_px``, in the image's pixels, without rotation compensation as VINS-Mono
runs), when fewer than half of the last keyframe's tracks survive, or when
``max_frames_between_keyframes`` frames passed since it (so a still camera still gives keyframes,
which the back end's zero-velocity updates need). The first frame is a keyframe.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from acquire.errors import ConfigError
from acquire.messages import CameraCalibration, Keypoints
from estimate.vio.inputs import FeatureFrame

__all__ = [
    "CAMERA_MODELS",
    "FrontendSettings",
    "TrackedFrame",
    "FeatureTracker",
    "undistort_points",
    "ray_angles_deg",
    "track_forward_backward",
    "refine_corners",
    "epipolar_inliers",
]

#: The distortion models the front end undistorts (the VIO estimator's two).
CAMERA_MODELS = ("plumb_bob", "kannala_brandt")

#: VINS-Mono's ``rejectWithF`` needs 8 points (the fundamental matrix's linear solution); fewer are kept.
_MIN_RANSAC_POINTS = 8
_RANSAC_CONFIDENCE = 0.99  # VINS-Mono's



@dataclass(frozen=True)
class FrontendSettings:
    """The tracker's parameters; the defaults are VINS-Mono's (its ``config/*.yaml`` and ``parameters.h``)."""

    max_features: int = 150  # max_cnt
    min_distance_px: int = 20  # min_dist: between detections, and the thinning mask's disc radius
    quality_level: float = 0.01  # goodFeaturesToTrack's, relative to the image's strongest corner
    klt_window_px: int = 21
    klt_levels: int = 3  # calcOpticalFlowPyrLK's maxLevel (levels above the full image)
    fb_max_px: float = 0.5  # forward-backward round trip allowed (VINS-Fusion's flow_back)
    ransac_px: float = 1.0  # F_THRESHOLD, the epipolar RANSAC's threshold in pixels at the focal length
    max_ray_angle_deg: float = 75.0  # rays further off the axis are neither tracked nor output
    border_px: int = 2
    refine_window_px: int = 5  # cornerSubPix's half window; 0: no refinement
    max_refine_shift_px: float = 1.5  # a refinement that moves a tracked point further is not taken
    refine_gain: float = 0.3  # the share of a refinement a tracked point moves by (detections: all of it)
    min_keyframe_parallax_px: float = 10.0  # MIN_PARALLAX
    max_frames_between_keyframes: int = 4

    def __post_init__(self) -> None:
        for name in ("max_features", "min_distance_px", "klt_window_px", "max_frames_between_keyframes"):
            _check_int(name, getattr(self, name), minimum=1)
        _check_int("klt_levels", self.klt_levels, minimum=0)
        _check_int("border_px", self.border_px, minimum=0)
        _check_int("refine_window_px", self.refine_window_px, minimum=0)
        for name in ("quality_level", "fb_max_px", "ransac_px", "min_keyframe_parallax_px", "max_refine_shift_px",
                     "refine_gain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < np.inf):
                raise ConfigError(f"FrontendSettings.{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.max_ray_angle_deg, (int, float)) and 0 < self.max_ray_angle_deg < 90):
            raise ConfigError(f"FrontendSettings.max_ray_angle_deg must lie in (0, 90), got {self.max_ray_angle_deg!r}")


def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"FrontendSettings.{name} must be an integer >= {minimum}, got {value!r}")


@dataclass(frozen=True)
class TrackedFrame:
    """One image's feature tracks. Arrays are read-only, one row per feature, ids increasing."""

    t_ns: int
    ids: np.ndarray  # (N,) int64 track ids
    uv_px: np.ndarray  # (N, 2) pixels (pixel centres at integers, as OpenCV)
    xy_norm: np.ndarray  # (N, 2) undistorted normalised coordinates (x / z, y / z)
    track_lengths: np.ndarray  # (N,) frames each feature has been seen in, this one included
    is_keyframe: bool
    parallax_px: float  # mean displacement of the tracks shared with the last keyframe

    def as_feature_frame(self) -> FeatureFrame:
        """What the VIO back end eats (on the camera's clock: the caller applies the time offset)."""
        return FeatureFrame(self.t_ns, self.ids, self.xy_norm, self.uv_px)

    def as_keypoints(self, frame_id: str) -> Keypoints:
        """The ``Keypoints`` record of the tracks, in pixels, stamped ``t_ns`` on both clocks."""
        return Keypoints(self.t_ns, self.t_ns, frame_id, self.ids, self.uv_px)


# --------------------------------------------------------------------------------------------
# the steps, as functions of arrays


def _check_calibration(calibration: CameraCalibration) -> None:
    if not isinstance(calibration, CameraCalibration):
        raise ConfigError(f"the front end needs an acquire.messages.CameraCalibration, "
                          f"got {type(calibration).__name__}")
    name = f"camera {calibration.frame_id!r}"
    if calibration.distortion_model not in CAMERA_MODELS:
        raise ConfigError(f"{name}: distortion model {calibration.distortion_model!r}; the front end undistorts "
                          f"{' and '.join(CAMERA_MODELS)}")
    if calibration.width <= 0 or calibration.height <= 0:
        raise ConfigError(f"{name}: image size {calibration.width} x {calibration.height} must be positive")
    K = np.asarray(calibration.K, float).reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.isfinite(K).all()):
        raise ConfigError(f"{name}: K needs finite focal lengths > 0, got {calibration.K}")
    n_d = len(calibration.D)
    if calibration.distortion_model == "kannala_brandt" and n_d < 4:
        raise ConfigError(f"{name}: kannala_brandt needs 4 coefficients k1..k4 in D, got {n_d}")
    if calibration.distortion_model == "plumb_bob" and n_d not in (0, 4, 5, 8, 12, 14):
        raise ConfigError(f"{name}: plumb_bob takes 4, 5, 8, 12 or 14 coefficients in D (OpenCV's), got {n_d}")


def undistort_points(uv_px: np.ndarray, calibration: CameraCalibration) -> np.ndarray:
    """Pixels (N, 2) to undistorted normalised coordinates ``(x / z, y / z)`` through the camera's
    model: ``cv2.fisheye.undistortPoints`` for ``kannala_brandt``, ``cv2.undistortPoints`` for
    ``plumb_bob`` (as :func:`estimate.vio.estimator.normalised_coordinates`)."""
    _check_calibration(calibration)
    points = np.asarray(uv_px, np.float64).reshape(-1, 1, 2)
    if len(points) == 0:
        return np.zeros((0, 2))
    K = np.asarray(calibration.K, float).reshape(3, 3)
    D = np.asarray(calibration.D, float)
    if calibration.distortion_model == "kannala_brandt":
        return cv2.fisheye.undistortPoints(points, K, D[:4]).reshape(-1, 2)
    return cv2.undistortPoints(points, K, D).reshape(-1, 2)


def ray_angles_deg(xy_norm: np.ndarray) -> np.ndarray:
    """Each normalised point's ray angle from the optical axis, ``atan(|(x, y)|)``, in degrees;
    90 for non-finite points (``cv2.fisheye.undistortPoints`` marks rays it cannot invert)."""
    xy = np.asarray(xy_norm, float).reshape(-1, 2)
    angle = np.degrees(np.arctan(np.hypot(xy[:, 0], xy[:, 1])))
    return np.where(np.isfinite(angle), angle, 90.0)


def track_forward_backward(previous: np.ndarray, image: np.ndarray, uv_px: np.ndarray, *, window_px: int = 21,
                           levels: int = 3, fb_max_px: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """``(uv (N, 2), ok (N,) bool)``: ``uv_px`` in ``previous`` tracked into ``image`` by pyramidal
    KLT, then back; ok where both directions converged and the round trip ends within
    ``fb_max_px`` of the start (Kalal, Mikolajczyk, Matas 2010, "Forward-Backward Error")."""
    start = np.asarray(uv_px, np.float32).reshape(-1, 1, 2)
    if len(start) == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    lk = dict(winSize=(window_px, window_px), maxLevel=levels)
    forward, ok_forward, _ = cv2.calcOpticalFlowPyrLK(previous, image, start, None, **lk)
    # back from where the forward pass landed, not from the start: a guess at the answer would
    # let a wrong forward track converge back and pass
    backward, ok_backward, _ = cv2.calcOpticalFlowPyrLK(image, previous, forward, None, **lk)
    round_trip = np.linalg.norm((backward - start).reshape(-1, 2), axis=1)
    ok = (ok_forward.ravel() == 1) & (ok_backward.ravel() == 1) & (round_trip <= fb_max_px)
    uv = forward.reshape(-1, 2).astype(np.float64)
    return uv, ok & np.isfinite(uv).all(axis=1)


def refine_corners(image: np.ndarray, uv_px: np.ndarray, *, window_px: int = 3, max_shift_px: float = 1.5,
                   gain: float = 1.0) -> np.ndarray:
    """``uv_px`` (N, 2) each moved to the corner ``cv2.cornerSubPix`` finds in its ``2 window_px + 1``
    neighbourhood, where that is within ``max_shift_px`` (module docstring, step 3); points too near
    the edge for the window stay where they are."""
    uv = np.array(uv_px, np.float64).reshape(-1, 2)
    if window_px == 0 or len(uv) == 0:
        return uv
    h, w = image.shape[:2]
    margin = window_px + 2
    inside = ((uv[:, 0] >= margin) & (uv[:, 1] >= margin) & (uv[:, 0] < w - margin - 1) & (uv[:, 1] < h - margin - 1)
              & np.isfinite(uv).all(axis=1))
    if not inside.any():
        return uv
    start = uv[inside].astype(np.float32).reshape(-1, 1, 2)
    refined = cv2.cornerSubPix(image, start.copy(), (window_px, window_px), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 0.01)).reshape(-1, 2)
    near = np.linalg.norm(refined - start.reshape(-1, 2), axis=1) <= max_shift_px
    moved = uv[inside]
    moved[near] += gain * (refined[near] - moved[near])
    uv[inside] = moved
    return uv


def epipolar_inliers(xy0: np.ndarray, xy1: np.ndarray, threshold: float) -> np.ndarray:
    """(N,) bool: the point pairs consistent with one relative camera motion, by an essential-matrix
    RANSAC on normalised coordinates (``cv2.findEssentialMat``, focal 1, principal point 0, its
    ``USAC_ACCURATE`` RANSAC with local optimisation, module docstring) with ``threshold`` in
    normalised units. Fewer than 8 pairs, or no model found (a camera at rest gives none): all
    are kept, there being nothing to judge them by (VINS-Mono's ``rejectWithF`` likewise)."""
    xy0, xy1 = np.asarray(xy0, np.float64).reshape(-1, 2), np.asarray(xy1, np.float64).reshape(-1, 2)
    keep = np.ones(len(xy0), bool)
    if len(xy0) < _MIN_RANSAC_POINTS:
        return keep
    E, mask = cv2.findEssentialMat(xy0, xy1, focal=1.0, pp=(0.0, 0.0), method=cv2.USAC_ACCURATE,
                                   prob=_RANSAC_CONFIDENCE, threshold=threshold)
    if E is None or mask is None:
        return keep
    return mask.ravel() == 1


def _inside(uv_px: np.ndarray, width: int, height: int, border_px: int) -> np.ndarray:
    """VINS-Mono's ``inBorder``: the rounded position at least ``border_px`` inside the image."""
    u, v = np.round(uv_px[:, 0]), np.round(uv_px[:, 1])
    return (u >= border_px) & (u < width - border_px) & (v >= border_px) & (v < height - border_px)


def _field_mask(calibration: CameraCalibration, settings: FrontendSettings) -> np.ndarray:
    """(H, W) uint8, 255 where a feature may be: inside the border and within the ray angle."""
    h, w = calibration.height, calibration.width
    v, u = np.mgrid[0:h, 0:w]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    usable = _inside(uv, w, h, settings.border_px)
    usable &= ray_angles_deg(undistort_points(uv, calibration)) <= settings.max_ray_angle_deg
    return np.where(usable, 255, 0).astype(np.uint8).reshape(h, w)


def _thin(uv_px: np.ndarray, track_lengths: np.ndarray, field: np.ndarray,
          min_distance_px: int) -> tuple[np.ndarray, np.ndarray]:
    """``(keep (N,) bool, mask)``: VINS-Mono's ``setMask``. Longest tracks first (ties: older, i.e.
    earlier rows), a track is kept unless it comes closer than ``min_distance_px`` to one kept
    before it, and then blanks a disc of that radius in ``mask``, which is what is left free for
    new detections. The distance is tested exactly rather than on the mask (as VINS-Mono does):
    a disc's rim holds the pixels at exactly ``min_distance_px``, where ``goodFeaturesToTrack``
    places corners, and testing the mask dropped ~3 % of each batch of new corners a frame later."""
    mask = field.copy()
    keep = np.zeros(len(uv_px), bool)
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    close = np.linalg.norm(uv[:, None] - uv[None], axis=2) < min_distance_px  # (N, N), once
    pixels = np.round(uv).astype(int)
    in_field = field[pixels[:, 1], pixels[:, 0]] == 255 if len(uv) else np.zeros(0, bool)
    for i in np.argsort(-track_lengths, kind="stable"):
        if in_field[i] and not (close[i] & keep).any():
            keep[i] = True
            cv2.circle(mask, (int(pixels[i, 0]), int(pixels[i, 1])), min_distance_px, 0, -1)
    return keep, mask


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# the tracker


class FeatureTracker:
    """Feed :meth:`track` one camera's images in time order (module docstring for the steps)."""

    def __init__(self, calibration: CameraCalibration, settings: FrontendSettings = FrontendSettings()) -> None:
        _check_calibration(calibration)
        if not isinstance(settings, FrontendSettings):
            raise ConfigError(f"settings must be a FrontendSettings, got {type(settings).__name__}")
        self.calibration, self.settings = calibration, settings
        K = np.asarray(calibration.K, float).reshape(3, 3)
        self.focal_px = float(K[0, 0] + K[1, 1]) / 2  # turns pixel thresholds into normalised ones
        self._field = _field_mask(calibration, settings)
        self._image: np.ndarray | None = None
        self._last: TrackedFrame | None = None
        self._keyframe: TrackedFrame | None = None
        self._frames_since_keyframe = 0
        self._next_id = 0

    @property
    def field_mask(self) -> np.ndarray:
        """(H, W) uint8: 255 where features are detected and kept (border and ray angle)."""
        return self._field

    def track(self, t_ns: int, image: np.ndarray) -> TrackedFrame:
        """Track the last frame's features into ``image`` (H, W uint8), top them up, decide the keyframe."""
        self._check_time(t_ns)
        image = self._check_image(image)
        ids, uv, xy, lengths = self._follow(image)
        keep, mask = _thin(uv, lengths, self._field, self.settings.min_distance_px)
        ids, uv, xy, lengths = ids[keep], uv[keep], xy[keep], lengths[keep]
        new_uv = self._detect(image, mask, self.settings.max_features - len(ids), uv)
        new_ids = np.arange(self._next_id, self._next_id + len(new_uv), dtype=np.int64)
        self._next_id += len(new_uv)
        ids, uv = np.concatenate([ids, new_ids]), np.concatenate([uv, new_uv])
        xy = np.concatenate([xy, undistort_points(new_uv, self.calibration)])
        lengths = np.concatenate([lengths, np.ones(len(new_uv), np.int64)])
        is_keyframe, parallax = self._keyframe_rule(ids, uv)
        frame = TrackedFrame(int(t_ns), _read_only(ids), _read_only(uv), _read_only(xy), _read_only(lengths),
                             is_keyframe, parallax)
        if is_keyframe:
            self._keyframe, self._frames_since_keyframe = frame, 0
        self._image, self._last = image.copy(), frame
        return frame

    # --- checks ------------------------------------------------------------------------------

    def _check_time(self, t_ns) -> None:
        if isinstance(t_ns, bool) or not isinstance(t_ns, (int, np.integer)):
            raise ConfigError(f"t_ns must be integer nanoseconds, got {t_ns!r}")
        if self._last is not None and t_ns <= self._last.t_ns:
            raise ConfigError(f"frame at {t_ns} ns is not after the last one ({self._last.t_ns} ns): "
                              f"images must come in time order")

    def _check_image(self, image) -> np.ndarray:
        cal = self.calibration
        if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
            is_array = isinstance(image, np.ndarray)
            what = f"{image.dtype} array of shape {image.shape}" if is_array else type(image).__name__
            raise ConfigError(f"camera {cal.frame_id!r}: the front end takes 2-D uint8 grey images, got a {what}")
        if image.shape != (cal.height, cal.width):
            raise ConfigError(f"camera {cal.frame_id!r}: image is {image.shape[1]} x {image.shape[0]} px, the "
                              f"calibration's {cal.width} x {cal.height} (width x height) expected")
        return np.ascontiguousarray(image)

    # --- the steps ---------------------------------------------------------------------------

    def _follow(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ids, uv, xy_norm, track_lengths)`` of the last frame's tracks that survive into ``image``:
        KLT forward and back, the corner refinement, the border, the ray angle, then the epipolar RANSAC."""
        last = self._last
        if last is None or len(last.ids) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)
        s, cal = self.settings, self.calibration
        uv, ok = track_forward_backward(self._image, image, last.uv_px, window_px=s.klt_window_px,
                                        levels=s.klt_levels, fb_max_px=s.fb_max_px)
        uv[ok] = refine_corners(image, uv[ok], window_px=s.refine_window_px, max_shift_px=s.max_refine_shift_px,
                                gain=s.refine_gain)
        ok &= _inside(uv, cal.width, cal.height, s.border_px)
        xy = np.zeros_like(uv)
        xy[ok] = undistort_points(uv[ok], cal)
        ok[ok] = ray_angles_deg(xy[ok]) <= s.max_ray_angle_deg
        ok[ok] = epipolar_inliers(last.xy_norm[ok], xy[ok], s.ransac_px / self.focal_px)
        return last.ids[ok], uv[ok], xy[ok], last.track_lengths[ok] + 1

    def _detect(self, image: np.ndarray, mask: np.ndarray, n: int, tracked_uv: np.ndarray) -> np.ndarray:
        """Up to ``n`` new Shi-Tomasi corners (N, 2) where ``mask`` is free, refined to sub-pixel; a corner
        the refinement moved within ``min_distance_px`` of a track or of a stronger new corner is left
        out (the next frame's thinning would drop it)."""
        if n <= 0:
            return np.zeros((0, 2))
        s = self.settings
        corners = cv2.goodFeaturesToTrack(image, maxCorners=n, qualityLevel=s.quality_level,
                                          minDistance=s.min_distance_px, mask=mask)
        if corners is None:
            return np.zeros((0, 2))
        refined = refine_corners(image, corners.reshape(-1, 2), window_px=s.refine_window_px,
                                 max_shift_px=s.max_refine_shift_px)
        pixels = np.round(refined).astype(int)
        keep = self._field[pixels[:, 1], pixels[:, 0]] == 255
        keep &= ~(np.linalg.norm(refined[:, None] - np.asarray(tracked_uv).reshape(1, -1, 2), axis=2)
                  < s.min_distance_px).any(axis=1)
        close = np.linalg.norm(refined[:, None] - refined[None], axis=2) < s.min_distance_px
        for i in range(len(refined)):  # strongest first, as goodFeaturesToTrack orders them
            if keep[i]:
                keep[i + 1:] &= ~close[i, i + 1:]
        return refined[keep]

    def _keyframe_rule(self, ids: np.ndarray, uv: np.ndarray) -> tuple[bool, float]:
        """``(is_keyframe, parallax_px)`` by VINS-Mono's rule (module docstring)."""
        keyframe = self._keyframe
        if keyframe is None:
            return True, 0.0
        self._frames_since_keyframe += 1
        _, a, b = np.intersect1d(keyframe.ids, ids, assume_unique=True, return_indices=True)
        parallax = float(np.mean(np.linalg.norm(uv[b] - keyframe.uv_px[a], axis=1))) if len(a) else 0.0
        s = self.settings
        is_keyframe = (parallax >= s.min_keyframe_parallax_px or len(a) < 0.5 * len(keyframe.ids)
                       or self._frames_since_keyframe >= s.max_frames_between_keyframes)
        return bool(is_keyframe), parallax
