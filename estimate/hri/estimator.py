"""The HRI hierarchy as estimators.

``hri_features`` finds the facial features in a Kinect's colour frames with their registered depth
(:mod:`estimate.hri.detection`): ``/kinect/color`` + ``/kinect/depth`` -> ``/kinect/face`` (labelled landmarks,
pixels and depths) and ``/kinect/face_detection`` (the Haar face and its rough pose class), one each per colour
frame, paired with the depth frame nearest it within :data:`DEPTH_MATCH_NS` (a colour frame waits for the depth
frame after it, up to that long; so the outputs trail the colour by up to a frame). The depth must be registered to
the colour camera (the Kinect driver's ``registration: true``: both in one frame); a Haar face whose size at its
depth is not a head's (:data:`FACE_WIDTH_M`) is passed over, and a face of the last frame's size is searched for
about it first. Option: ``min_face_px``.

``hri_gaze`` runs the hierarchy on them: a Kinect's facial landmarks (``/kinect/face``), its intrinsics and a face
detector's rough pose (``/kinect/face_detection``, optional) -> ``/hri/gaze``, one
:class:`~acquire.messages.HriGaze` per landmark frame, in a replay or live.

A frame whose landmarks have no depth still gets an answer while there is a head-centred frame from an earlier one
(the prediction and the detector's class); before there is one, or when the MAP sellion lies on the supports'
edge (the features do not fit the head-centred box: a wrong ROI), the record is invalid and says why. Options:
``submodels`` (comma-separated, default all: mix only these), ``pixel_noise_px`` (the landmark detector's).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from functools import partial

import numpy as np

from acquire.errors import ConfigError, EstimatorError
from acquire.log_reader import LogMessage
from acquire.messages import CameraCalibration, CompressedImage, FaceDetection, HriGaze, Image, Keypoints, PixelEncoding
from acquire.replay import Estimator, Output
from drivers.sim.face import FACE_LANDMARK_NAMES
from estimate.hri.detection import Box, check_landmark_model, detect_face_rgbd, landmark_depths_m
from estimate.hri.features import face_frame
from estimate.hri.hierarchy import FaceFrame, GazeHierarchy
from estimate.hri.mixture import SUBMODELS
from estimate.options import number_option
from estimate.pupil import mono8

DETECTION_MATCH_NS = 50_000_000  # the latest detection within this of a landmark frame is its (1.5 frames at 30 Hz)
DEPTH_MATCH_NS = 50_000_000  # and the latest depth frame within this of a colour frame is its
_log = logging.getLogger(__name__)

FACE_WIDTH_M = (0.08, 0.35)  # a Haar face box's width at its depth: a child's face to a head with hair and margin
NEAR_FOR_NS = 500_000_000  # the last face is searched about first while it is this recent


class HriGazeEstimator(Estimator):
    """Facial landmarks -> the hierarchy's gaze (module docstring)."""

    name = "hri_gaze"
    description = "Kinect facial landmarks + a face detector's rough pose -> /hri/gaze (the Bayesian HRI hierarchy)"

    def __init__(self, face_topic: str = "/kinect/face", detection_topic: str = "/kinect/face_detection",
                 calibration_topic: str = "/kinect/calibration", out_topic: str = "/hri/gaze",
                 submodels: str = ",".join(SUBMODELS), pixel_noise_px: str = "1.0") -> None:
        use = tuple(s.strip() for s in submodels.split(",") if s.strip())
        unknown = sorted(set(use) - set(SUBMODELS))
        if not use or unknown:
            raise ConfigError(f"submodels={submodels!r}: some of {', '.join(SUBMODELS)}")
        self.pixel_noise_px = number_option("pixel_noise_px", pixel_noise_px, 0.01, 20.0, "px")
        self.face_topic, self.detection_topic, self.out_topic = face_topic, detection_topic, out_topic
        self.calibration_topic = calibration_topic
        self.topics = (face_topic, detection_topic, calibration_topic)
        self.hierarchy = GazeHierarchy(use=use)
        self._calibrations: dict[str, CameraCalibration] = {}
        self._detection: FaceDetection | None = None
        self._roi_mm: np.ndarray | None = None

    def process(self, msg: LogMessage) -> list[Output]:
        record = msg.record
        if isinstance(record, CameraCalibration) and msg.topic == self.calibration_topic:
            self._calibrations[record.frame_id] = record
        elif isinstance(record, FaceDetection) and msg.topic == self.detection_topic:
            self._detection = record
        elif isinstance(record, Keypoints) and msg.topic == self.face_topic:
            return [(self.out_topic, self._gaze(record))]
        return []

    def _rough_pose(self, t_ns: int) -> str | None:
        d = self._detection
        if d is None or not d.valid or not d.pose or abs(d.t_ns - t_ns) > DETECTION_MATCH_NS:
            return None
        return d.pose

    def _gaze(self, keypoints: Keypoints) -> HriGaze:
        calibration = self._calibrations.get(keypoints.frame_id)
        if calibration is None:
            raise EstimatorError(f"hri_gaze: {self.face_topic} (frame {keypoints.frame_id!r}) came before that "
                                 f"camera's intrinsics on {self.calibration_topic}: the landmarks cannot be placed "
                                 "in 3D")
        invalid = HriGaze(keypoints.t_ns, keypoints.frame_id)
        rough = self._rough_pose(keypoints.t_ns)
        frame = face_frame(keypoints, calibration, pixel_noise_px=self.pixel_noise_px, rough_pose=rough)
        if frame is None:
            if self._roi_mm is None:
                invalid.reason = "no facial landmark with depth yet: is the Kinect's registered depth recorded?"
                return invalid
            frame = FaceFrame(self._roi_mm, rough_pose=rough, distance_m=float(np.linalg.norm(self._roi_mm)) * 1e-3)
        self._roi_mm = frame.roi_centre_mm
        step = self.hierarchy.step(frame)
        e, s = step.estimate, self.hierarchy.supports
        on_edge = any(v <= axis[0] or v >= axis[-1] for v, axis in zip(e.se_mm, s.se_axes_mm))
        out = HriGaze(keypoints.t_ns, keypoints.frame_id, tuple(step.se_camera_mm * 1e-3), tuple(e.direction),
                      e.theta_deg, e.phi_deg, e.cone_deg, frame.distance_m, "/".join(step.context),
                      frame.head_features, ",".join(step.weights), True, "")
        if on_edge:
            out.valid = False
            out.reason = "the sellion lies on the supports' edge: the features do not fit the head box"
        return out


class HriFeaturesEstimator(Estimator):
    """Kinect colour + registered depth -> labelled facial landmarks and the rough pose (module docstring)."""

    name = "hri_features"
    description = ("Kinect colour + registered depth -> /kinect/face landmarks and /kinect/face_detection "
                   "(Haar cascades, dlib's 68-point model, dark-blob pupils)")

    def __init__(self, color_topic: str = "/kinect/color", depth_topic: str = "/kinect/depth",
                 calibration_topic: str = "/kinect/calibration", face_topic: str = "/kinect/face",
                 detection_topic: str = "/kinect/face_detection", min_face_px: str = "20") -> None:
        check_landmark_model()
        # the cascades' own windows are 20 (profile) and 24 (frontal) px: a smaller bound finds nothing more
        self.min_face_px = round(number_option("min_face_px", min_face_px, 20, 400, "px"))
        self.color_topic, self.depth_topic, self.calibration_topic = color_topic, depth_topic, calibration_topic
        self.face_topic, self.detection_topic = face_topic, detection_topic
        self.topics = (color_topic, depth_topic, calibration_topic)
        self._calibrations: dict[str, CameraCalibration] = {}
        self._depths: deque[Image] = deque(maxlen=2)  # the latest two: a colour frame takes the nearer
        self._waiting: list[tuple[object, np.ndarray]] = []  # colour frames newer than every depth frame yet
        self._last_face: tuple[int, Box, tuple[int, int]] | None = None  # t_ns, box, image shape
        self._frames = self._faces = 0

    def process(self, msg: LogMessage) -> list[Output]:
        record = msg.record
        if isinstance(record, CameraCalibration) and msg.topic == self.calibration_topic:
            self._calibrations[record.frame_id] = record
        elif isinstance(record, Image) and msg.topic == self.depth_topic and record.encoding is PixelEncoding.DEPTH16:
            self._depths.append(record)
            return self._ready(lambda color: color.t_ns <= record.t_ns)
        elif isinstance(record, (Image, CompressedImage)) and msg.topic == self.color_topic:
            self._waiting.append((record, self._gray(record)))
            # a colour frame waits for the depth frame after it, but no longer than DEPTH_MATCH_NS (no depth at all)
            newest = max((d.t_ns for d in self._depths), default=None)
            return self._ready(lambda color: (newest is not None and color.t_ns <= newest)
                               or record.t_ns - color.t_ns > DEPTH_MATCH_NS)
        return []

    def finish(self) -> list[Output]:
        outputs = self._ready(lambda color: True)
        if not self._frames:
            _log.warning("hri_features: no colour image on %s: a simulated hri_kinect session carries its landmarks "
                         "already (run hri_gaze alone); a real one needs the Kinect's color stream", self.color_topic)
        elif not self._faces:
            _log.warning("hri_features: no face in any of %d colour frames on %s", self._frames, self.color_topic)
        return outputs

    def _ready(self, due: Callable[[object], bool]) -> list[Output]:
        """The features of the waiting colour frames that ``due`` says are due, in their order."""
        outputs: list[Output] = []
        while self._waiting and due(self._waiting[0][0]):
            color, gray = self._waiting.pop(0)
            outputs += self._features(color, gray)
        return outputs

    def _gray(self, record) -> np.ndarray:
        """A colour or mono log image as mono8 (an undecodable one as an empty image: a frame with no face)."""
        gray = mono8(record)
        if gray is not None:
            return gray
        if isinstance(record, CompressedImage):
            return np.zeros((0, 0), np.uint8)
        raise EstimatorError(f"hri_features: {self.color_topic} holds {record.encoding.value} images; it reads "
                             "rgb8, mono8 or compressed colour images (is color_topic the Kinect's colour stream?)")

    def _paired_depth(self, color) -> Image | None:
        """The depth frame nearest ``color`` in time, within DEPTH_MATCH_NS."""
        near = [d for d in self._depths if abs(d.t_ns - color.t_ns) <= DEPTH_MATCH_NS]
        if not near:
            return None
        depth = min(near, key=lambda d: abs(d.t_ns - color.t_ns))
        if depth.frame_id != color.frame_id:
            raise EstimatorError(f"hri_features: the depth on {self.depth_topic} is in frame {depth.frame_id!r}, the "
                                 f"colour on {self.color_topic} in {color.frame_id!r}: the landmarks need depth "
                                 "registered to the colour camera (record with the Kinect's registration: true)")
        return depth

    @staticmethod
    def _plausible(box: Box, depth: Image, image_size: tuple[int, int], fx: float) -> bool:
        """Whether a Haar box is a head's size at its depth (true where there is no depth to judge by)."""
        x, y, w, h = box
        centre = np.array([[x + (w - 1) / 2, y + (h - 1) / 2]])  # the box's middle pixel
        z_m = landmark_depths_m(depth.pixels, depth.depth_scale_m, centre, image_size)[0]
        return not math.isfinite(z_m) or FACE_WIDTH_M[0] <= w * z_m / fx <= FACE_WIDTH_M[1]

    def _near(self, color, shape: tuple[int, int]) -> Box | None:
        """The last face's box while it is recent (:data:`NEAR_FOR_NS`) and the image the same size."""
        last = self._last_face
        if last is None or last[2] != shape or color.t_ns - last[0] > NEAR_FOR_NS:
            return None
        return last[1]

    def _features(self, color, gray: np.ndarray) -> list[Output]:
        t, ts, frame_id = color.t_ns, color.ts_device_ns, color.frame_id
        depth = self._paired_depth(color)
        calibration = self._calibrations.get(frame_id)
        fx = float(calibration.K[0]) if calibration is not None else 0.0
        size = (gray.shape[1], gray.shape[0])
        plausible = (partial(self._plausible, depth=depth, image_size=size, fx=fx)
                     if depth is not None and fx > 0 else None)
        self._frames += 1
        face = None
        if gray.size:
            face = detect_face_rgbd(gray, min_face_px=self.min_face_px, plausible=plausible,
                                    near=self._near(color, gray.shape))
        if face is None:
            detection, landmarks = FaceDetection(t, ts, frame_id), {}
        else:
            self._faces += 1
            self._last_face = (t, face.box_px, gray.shape)
            detection = FaceDetection(t, ts, frame_id, *(float(v) for v in face.box_px), face.pose, face.score, True)
            landmarks = face.landmarks_px
        uv = np.array(list(landmarks.values())).reshape(-1, 2)
        depth_m = (landmark_depths_m(depth.pixels, depth.depth_scale_m, uv, size) if depth is not None
                   else np.full(len(uv), np.nan))
        keypoints = Keypoints(t, ts, frame_id, [FACE_LANDMARK_NAMES.index(k) for k in landmarks], uv, depth_m,
                              labels=FACE_LANDMARK_NAMES)
        return [(self.detection_topic, detection), (self.face_topic, keypoints)]


