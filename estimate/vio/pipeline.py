"""IMU samples and feature frames in, head poses out: the VIO's start, then its back end.

How it starts, without ground truth:

0. **board** -- when the camera saw a board of known size (``add_board_view``: its PnP poses, the
   SLAM 3D gaze protocol's chessboard at the session's start), from ``board_views`` of them
   (:func:`estimate.vio.initialization.initialize_from_board`: the scale is the board's, and the
   world is tied to the board, :attr:`VioPipeline.T_world_board`, hence to the room, and the back
   end keeps the board as a variable tied to the keyframes that saw it); while the board is in
   view the other starts wait for it;
1. **still** -- when the IMU's first ``static_window_s`` rest (:func:`estimate.vio.imu.static_start`),
   the back end starts there at rest;
2. **moving** -- otherwise (a head-mounted rig is never still: the head sways), each new frame
   tries VINS-Mono's initialisation (:func:`estimate.vio.initialization.initialize`) on the last
   ``init_keyframes`` frames taken every ``init_stride``-th; the back end starts at the window's
   last frame with its state. Each failed try's reason is kept in :attr:`VioPipeline.events` (once
   per distinct reason in a row), so a log says why the estimate began when it did.

A frame before the start gives no pose. After it, a frame becomes a keyframe of the back end (and
gives a pose) when it is at least ``min_keyframe_gap_s`` after the last keyframe and moved enough
from it: VINS-Mono's rule, a mean parallax of ``keyframe_parallax_px`` over the tracks both see, or
fewer than ``keyframe_track_ratio`` of the last keyframe's tracks left, or ``max_keyframe_gap_s``
since it. Other frames only pass; the IMU carries the pose between keyframes
(:meth:`estimate.vio.backend.VioBackend.predict_at`). When the keyframes see fewer than
``lost_features`` features for ``lost_after_s`` (the camera covered, a blank wall), tracking is
lost: the back end is dropped, the event logged, and the start above runs again on what follows
(in a new world frame: VIO cannot tie it to the old one without the room's anchor). A shorter
blackout the IMU bridges (2 s on EuRoC: 0.15 m of drift at most, then the tracks take over).
A start that finds the camera's rotations disagreeing with the gyro's
(:class:`estimate.vio.initialization.CalibrationMismatch`) ``max_calibration_mismatches`` times
in a row raises ConfigError: a wrong camera-IMU calibration is an error, not a wait for motion.
The still start sees no rotation, so after it the pipeline keeps checking windows of the frames
that follow (:func:`estimate.vio.initialization.check_rotations`, as the window moves on) until
one agrees, logged; ``max_calibration_mismatches`` windows in a row that disagree raise the same
ConfigError, instead of a drift as silent as it is wrong.

The defaults keep every frame of a 20 Hz
camera and every other of a 30 Hz one: on EuRoC's excerpt a 10 px parallax rule (VINS-Mono's)
costs a third more error (0.030 against 0.020 m RMS ATE) for a fifth of the time.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass

import numpy as np

from acquire.errors import ConfigError, EstimatorError
from estimate.vio.backend import BackendSettings, VioBackend, VioState
from estimate.vio.imu import ImuNoise, static_start
from estimate.vio.initialization import (CalibrationMismatch, InitSettings, check_rotations, initialize,
                                        initialize_from_board)
from estimate.vio.inputs import FeatureFrame

__all__ = ["PipelineSettings", "VioPipeline"]


@dataclass(frozen=True)
class PipelineSettings:
    static_window_s: float = 2.0
    init_keyframes: int = 12
    init_stride: int = 3
    init_rotation_sd_rad: float = 0.03  # the dynamic start's tilt is good to about a degree
    init_velocity_sd_m_s: float = 0.15  # and its velocity to the scale's ~20 %
    board_views: int = 40  # a board start waits for this many views (1.3 s of a 30 Hz camera) ...
    max_board_views: int = 60  # ... and uses at most the first this many
    board_wait_s: float = 0.5  # the other starts wait while the board was seen this recently
    board_rotation_sd_rad: float = 0.005  # a board start's tilt: good to a few tenths of a degree
    board_velocity_sd_m_s: float = 0.05
    keep_imu_s: float = 10.0  # IMU history kept for the start
    min_keyframe_gap_s: float = 0.045  # keyframes at most ~22 Hz: every other frame of a 30 Hz camera
    keyframe_parallax_px: float = 0.0  # VINS-Mono's MIN_PARALLAX is 10; here every frame past the gap counts
    keyframe_track_ratio: float = 0.5
    max_keyframe_gap_s: float = 0.1
    max_calibration_mismatches: int = 10  # starts in a row that find the camera-IMU calibration wrong: an error
    lost_features: int = 8  # a keyframe with fewer tracked features than this has lost the view ...
    lost_after_s: float = 3.0  # ... and after this long of it the estimate starts again (shorter: the IMU bridges)


class VioPipeline:
    """Feed :meth:`add_imu` and :meth:`add_frame` in time order; :meth:`add_frame` returns a pose once started."""

    def __init__(self, T_imu_cam: np.ndarray, focal_px: float, *, noise: ImuNoise = ImuNoise(),
                 backend: BackendSettings = BackendSettings(), init: InitSettings = InitSettings(),
                 settings: PipelineSettings = PipelineSettings(), fisheye: tuple | None = None) -> None:
        self.T_imu_cam, self.focal_px, self.noise = np.asarray(T_imu_cam, float), float(focal_px), noise
        self.settings, self.init_settings = settings, init
        self._new_backend = lambda: VioBackend(self.T_imu_cam, self.focal_px, noise=noise, settings=backend,
                                               fisheye=fisheye)
        self.backend = self._new_backend()
        self.restarts = 0  # times tracking was lost and the estimate started again
        self.events: list[tuple[int, str]] = []  # (t_ns, what happened) about the start
        self.start_kind = ""  # board | still | moving, once started
        self._board_views: list[tuple] = []  # (t_ns, T_cam_board, covariance or None) before the start
        self._board_given_up = False  # a board start failed on every view it could take
        self._board_views_tried = 0  # views the last failed board start had: it tries again only with more
        self._mismatches = 0  # starts in a row that found the camera and the IMU disagreeing
        self._imu: deque = deque()
        self._frames: deque = deque(maxlen=settings.init_keyframes * settings.init_stride)
        self._static_tried = False
        self._keyframe: FeatureFrame | None = None  # the back end's last keyframe
        self._lost_since: int | None = None  # the first keyframe of a run with too few features
        self._checking = False  # after a still start: the calibration's rotations still to be checked
        self._next_check_ns = 0  # ... on the window that ends at or after this

    @property
    def started(self) -> bool:
        return self.backend.started

    @property
    def T_world_board(self) -> np.ndarray | None:
        """A board start's board in the world frame, as the back end now estimates it (None for the other
        starts: their world is not tied to the board)."""
        return self.backend.T_world_board if self.start_kind == "board" else None

    def add_imu(self, t_ns: int, gyro_rad_s, accel_m_s2) -> None:
        sample = (int(t_ns), np.asarray(gyro_rad_s, float), np.asarray(accel_m_s2, float))
        if self.started:
            self.backend.add_imu(*sample)
            if not self._checking:
                return
        self._imu.append(sample)
        while self._imu and sample[0] - self._imu[0][0] > self.settings.keep_imu_s * 1e9:
            self._imu.popleft()

    def add_board_view(self, t_ns: int, T_cam_board: np.ndarray, covariance: np.ndarray | None = None) -> None:
        """A view of the anchoring board (its PnP pose in the camera, and that pose's covariance as
        :class:`estimate.vio.anchor.BoardView`'s) at ``t_ns`` on the IMU's time line; views after the
        start are not needed."""
        if self.wants_board_views:
            self._board_views.append((int(t_ns), np.asarray(T_cam_board, float), covariance))

    @property
    def wants_board_views(self) -> bool:
        return not (self.started or self._board_given_up) and len(self._board_views) < self.settings.max_board_views

    def add_frame(self, frame: FeatureFrame) -> VioState | None:
        if self.started:
            if not self._is_keyframe(frame):
                return None
            if self._lost(frame):
                return None
            state = self.backend.add_frame(frame)
            self._keyframe = frame
            if self._checking:
                self._check_calibration(frame)
            return state
        self._frames.append(frame)
        if len(self._board_views) >= max(self.settings.board_views, self._board_views_tried + 1) \
                and self._start_on_board():
            return None
        if self._board_in_view(frame.t_ns):
            return None  # the board start is coming: the others would not tie the world to the board
        if not self._static_tried and self._imu and frame.t_ns - self._imu[0][0] >= self.settings.static_window_s * 1e9:
            self._static_tried = True
            if self._start_still():
                return None
        self._start_moving()
        return None

    def _lost(self, frame: FeatureFrame) -> bool:
        """Too few features for ``lost_after_s``: the estimate is dropped and starts again (module docstring)."""
        s = self.settings
        if len(frame.ids) >= s.lost_features:
            self._lost_since = None
            return False
        self._lost_since = self._lost_since or frame.t_ns
        if (frame.t_ns - self._lost_since) * 1e-9 < s.lost_after_s:
            return False
        self._event(frame.t_ns, f"tracking lost: under {s.lost_features} features for {s.lost_after_s:g} s; the "
                                f"estimate starts again (its world frame is a new one)")
        self.backend, self.restarts = self._new_backend(), self.restarts + 1
        self._keyframe = self._lost_since = None
        self._frames.clear()
        self._static_tried = self._checking = False
        self.start_kind = ""  # the new world is not tied to the board
        return True

    def _is_keyframe(self, frame: FeatureFrame) -> bool:
        last, s = self._keyframe, self.settings
        if last is None:
            return True
        gap_s = (frame.t_ns - last.t_ns) * 1e-9
        if gap_s < s.min_keyframe_gap_s:
            return False
        if gap_s >= s.max_keyframe_gap_s:
            return True
        _, ia, ib = np.intersect1d(last.ids, frame.ids, return_indices=True)
        if len(ia) < s.keyframe_track_ratio * len(last.ids) or len(ia) == 0:
            return True
        parallax_px = float(np.linalg.norm(frame.xy_norm[ib] - last.xy_norm[ia], axis=1).mean()) * self.focal_px
        return parallax_px >= s.keyframe_parallax_px

    # --- the two starts -------------------------------------------------------------------------

    def _imu_arrays(self):
        t = np.array([s[0] for s in self._imu], np.int64)
        return t, np.array([s[1] for s in self._imu]), np.array([s[2] for s in self._imu])

    def _start_still(self) -> bool:
        t, gyro, accel = self._imu_arrays()
        try:
            start = static_start(t, gyro, accel, window_s=self.settings.static_window_s)
        except EstimatorError as exc:
            self._event(int(t[-1]), f"no static start: {exc}")
            return False
        self.backend.start(start.t_ns, start.R_world_imu, start.gyro_bias_rad_s)
        self._hand_over(start.t_ns)
        self.start_kind = "still"
        self._event(start.t_ns, f"started still: gyro bias {np.round(start.gyro_bias_rad_s, 4).tolist()} rad/s")
        self._catch_up(start.t_ns)
        self._checking, self._next_check_ns = True, start.t_ns
        self._frames.clear()
        return True

    def _check_calibration(self, keyframe: FeatureFrame) -> None:
        """After a still start: a rotation check each time the window of keyframes moved by one (module docstring)."""
        s = self.settings
        self._frames.append(keyframe)
        window = list(self._frames)[::-1][::s.init_stride][::-1]
        if len(window) < s.init_keyframes or keyframe.t_ns < self._next_check_ns:
            return
        self._next_check_ns = keyframe.t_ns + (window[-1].t_ns - window[-2].t_ns)  # the window moved by one
        t, gyro, accel = self._imu_arrays()
        try:
            check_rotations(window, t, gyro, accel, self.T_imu_cam, self.focal_px, noise=self.noise,
                            settings=self.init_settings)
        except CalibrationMismatch as exc:
            self._event(keyframe.t_ns, f"calibration check: {exc}")
            self._failed_start(exc)
            return
        except EstimatorError:
            return  # this window cannot tell (no parallax): a later one will
        self._checking, self._mismatches = False, 0
        self._frames.clear()
        self._imu.clear()
        self._event(keyframe.t_ns, "calibration checked: the camera's rotations agree with the gyroscope's")

    def _start_on_board(self) -> bool:
        s = self.settings
        t_views = np.array([t for t, _, _ in self._board_views], np.int64)
        T_board_cam = np.linalg.inv(np.stack([T for _, T, _ in self._board_views]))
        t, gyro, accel = self._imu_arrays()
        try:
            init = initialize_from_board(t_views, T_board_cam, t, gyro, accel, self.T_imu_cam, noise=self.noise,
                                         settings=self.init_settings)
        except EstimatorError as exc:
            self._board_views_tried = len(t_views)
            self._failed_start(exc)
            self._event(int(t_views[-1]), f"no board start: {exc}")
            if len(t_views) >= s.max_board_views:  # every view it will get: the other starts then
                self._board_views, self._board_given_up = [], True
            return False
        R, p, v = init.T_world_imu[0, :3, :3], init.T_world_imu[0, :3, 3], init.velocity_world_m_s[0]
        t0_ns = int(t_views[0])
        self.backend.start(t0_ns, R, init.gyro_bias_rad_s, position_m=p, velocity_m_s=v,
                           rotation_sd_rad=s.board_rotation_sd_rad, velocity_sd_m_s=s.board_velocity_sd_m_s)
        self.backend.add_board(init.T_world_board, self._board_views)
        self._hand_over(t0_ns)
        self.start_kind = "board"
        self._keyframe = None
        self._event(int(t_views[-1]), f"started on the board: {len(t_views)} views over "
                                      f"{(t_views[-1] - t_views[0]) * 1e-9:.2f} s, gyro bias "
                                      f"{np.round(init.gyro_bias_rad_s, 4).tolist()} rad/s")
        self._catch_up(t0_ns)
        return True

    def _board_in_view(self, t_ns: int) -> bool:
        """Board views are still arriving (the last under ``board_wait_s`` ago) for a board start to come."""
        return (self.wants_board_views and bool(self._board_views)
                and (t_ns - self._board_views[-1][0]) * 1e-9 < self.settings.board_wait_s)

    def _failed_start(self, exc: EstimatorError) -> None:
        """A start that failed for a wrong calibration, again and again, is an error, not a wait for motion."""
        self._mismatches = self._mismatches + 1 if isinstance(exc, CalibrationMismatch) else 0
        if self._mismatches >= self.settings.max_calibration_mismatches:
            raise ConfigError(f"the VIO {'stops' if self.started else 'cannot start'}: {self._mismatches} tries in a "
                              f"row found that {exc}")

    def _catch_up(self, t_ns: int) -> None:
        """The frames already here after the start become keyframes by the usual rule (their poses were
        not asked for when they came)."""
        for frame in [f for f in self._frames if f.t_ns > t_ns]:
            if self._is_keyframe(frame):
                self.backend.add_frame(frame)
                self._keyframe = frame

    def _start_moving(self) -> None:
        s = self.settings
        window = list(self._frames)[::-1][::s.init_stride][::-1]
        if len(window) < s.init_keyframes:
            return
        t, gyro, accel = self._imu_arrays()
        try:
            init = initialize(window, t, gyro, accel, self.T_imu_cam, self.focal_px, noise=self.noise,
                              settings=self.init_settings)
        except EstimatorError as exc:
            self._failed_start(exc)
            self._event(window[-1].t_ns, str(exc))
            return
        # the back end starts at the window's first frame and takes the window's frames again as its
        # keyframes, so their tracks and IMU factors refine the start's scale and velocities
        R, p, v = init.T_world_imu[0, :3, :3], init.T_world_imu[0, :3, 3], init.velocity_world_m_s[0]
        t0_ns = int(init.t_ns[0])
        self.backend.start(t0_ns, R, init.gyro_bias_rad_s, position_m=p, velocity_m_s=v,
                           rotation_sd_rad=s.init_rotation_sd_rad, velocity_sd_m_s=s.init_velocity_sd_m_s)
        self._hand_over(t0_ns)
        self._keyframe = window[0]
        self.start_kind = "moving"
        self._event(int(init.t_ns[-1]), f"started moving: scale {init.scale:.3f} m per SfM unit, gravity "
                                        f"{init.gravity_norm_before_refinement_m_s2:.2f} m/s^2 before refinement")
        self._catch_up(t0_ns)

    def _hand_over(self, t_ns: int) -> None:
        """The buffered IMU samples from the start on go to the back end."""
        for sample in self._imu:
            if sample[0] >= t_ns - 20_000_000:  # the one before the start too: the back end holds it
                self.backend.add_imu(*sample)
        self._imu.clear()

    def _event(self, t_ns: int, what: str) -> None:
        """Keep ``what`` unless the last event said the same but for its numbers."""
        if not self.events or _words(self.events[-1][1]) != _words(what):
            self.events.append((t_ns, what))


def _words(text: str) -> str:
    return re.sub(r"[-+]?\d[\d.e+-]*", "#", text)
