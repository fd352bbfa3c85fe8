"""The VIO smoother on GTSAM: IMU preintegration between keyframes, smart projection factors on the features.

State per keyframe ``k``: the IMU's pose ``x_k = T_world_imu`` (``gtsam.Pose3``), its velocity in
the world ``v_k`` and the IMU biases ``b_k``. Factors:

- the start's priors: the static start's tilt and gyro bias (:func:`estimate.vio.imu.static_start`),
  position zero, velocity zero; or a dynamic start's pose, velocity and gyro bias
  (:mod:`estimate.vio.initialization`) with looser sigmas;
- one ``CombinedImuFactor`` between consecutive keyframes (Forster et al. 2017 preintegration, the
  biases' random walk inside the factor), from ``PreintegratedCombinedMeasurements``;
- a zero-velocity prior on a keyframe when the rig was still since the last: the features did not
  move (median displacement under ``still_disparity_px``) and the IMU interval's mean rate and
  specific force are those of rest (the IMU alone cannot tell rest from a steady hover or walk);
- while the anchoring board is in view (a board start: :meth:`VioBackend.add_board`), one
  ``BetweenFactorPose3`` per keyframe with a view, from the keyframe's pose to the board's pose in
  the world ``B = T_world_board``, measured ``T_imu_board = T_imu_cam @ T_cam_board`` with the
  view's PnP covariance. ``B`` is a variable the window never marginalises (its timestamp is
  renewed with every keyframe), so the smoother keeps refining where the board is as it learns the
  biases, and the board's views pin the start's poses to the millimetre;
- per feature track one smart projection factor on the keyframes that saw it, with
  ``body_P_sensor = T_imu_cam``: for a fisheye camera (``fisheye=(K, D)``, Kannala-Brandt) a
  ``SmartProjectionPoseFactorCal3Fisheye`` fed the pixels themselves with isotropic noise
  ``pixel_sd_px`` (a pixel's error is the same anywhere in a fisheye image, while its normalised
  coordinates stretch by ``1 / cos^2`` of the ray's angle); otherwise a
  ``SmartProjectionPoseFactorCal3_S2`` with a unit calibration fed the undistorted normalised
  coordinates with noise ``pixel_sd_px / focal_px``; degenerate tracks (no parallax yet)
  zeroed, reprojections beyond ``outlier_px`` rejected by GTSAM's dynamic outlier threshold. A
  track seen again gets a new factor with all its observations that *replaces* the old one in
  the solver (``removeFactorIndices``), never a modified factor already in it (GTSAM caches
  linearisations per factor).

The solver is ISAM2 (Kaess et al. 2012), inside GTSAM's ``IncrementalFixedLagSmoother`` when
``window_s`` is set: keyframes older than the window are marginalised (their information stays as
a linear prior on the rest), so the cost per keyframe stays bounded however long the recording.
Each keyframe is one update. A track enters once it has ``min_observations`` keyframes and its
rays, turned into the world by the keyframes' rotations, part by ``min_parallax_deg``; its
factor spans at most ``max_track_keyframes`` keyframes and half the window, then stays in the
solver as it is while the track goes on in a new factor (no observation in both, so none counts
twice). A factor that is replaced therefore never touches a marginalised keyframe. When GTSAM
still fails an update (an "indeterminate" system: on the simulated head it comes while the head
barely moves, near the newest keyframes, with plain ISAM2 as well), the same factors go into a
new solver at the old one's linearisation point, whose fresh elimination usually takes them
(``rebuilds``); when Cholesky fails that too, a QR elimination (GTSAM's ``ISAM2Params``
factorization, slower and more robust to an ill-conditioned system) is tried, which runs for a
window before the factors go back to a Cholesky solver; only when QR fails as well does a new
solver start from the IMU's prediction for that keyframe with looser priors and new tracks
(``failures``).
"""

from __future__ import annotations

import bisect
import re
from collections import deque
from dataclasses import dataclass

import numpy as np

from acquire.errors import EstimatorError
from estimate.vio.imu import ImuNoise, preintegration_params
from estimate.vio.inputs import FeatureFrame

__all__ = ["BackendSettings", "VioState", "VioBackend"]


@dataclass(frozen=True)
class BackendSettings:
    pixel_sd_px: float = 1.0
    outlier_px: float = 6.0
    min_observations: int = 3
    # a track's factor waits until its rays (rotation taken out) part by this much: with the head only
    # turning, a track's triangulation is noise that pulls the translation (from a true start on the
    # simulated head's first 4 s: 9 cm off without the wait, 2.6 cm with it; 1 deg starves the window)
    min_parallax_deg: float = 0.5
    max_features: int = 150  # per keyframe: the tracks already in the solver first, then the longest
    max_track_keyframes: int = 40  # a track's factor spans at most this many keyframes, then a new one starts
    landmark_distance_threshold_m: float = 30.0
    prior_position_sd_m: float = 1e-3
    prior_rotation_sd_rad: float = 1e-3
    prior_velocity_sd_m_s: float = 1e-2
    prior_gyro_bias_sd_rad_s: float = 5e-3
    prior_accel_bias_sd_m_s2: float = 0.1
    zero_velocity_sd_m_s: float = 5e-3
    still_disparity_px: float = 0.3
    still_gyro_rad_s: float = 0.02  # the interval's mean bias-corrected rate
    still_accel_m_s2: float = 0.15  # the interval's mean specific force's norm from gravity
    relinearize_threshold: float = 0.05
    # the fixed-lag smoother's window; None keeps every keyframe (plain ISAM2). Longer windows drift less
    # and cost more (a track's factor spans up to half of it): on the simulated 2-minute slam3d session
    # 4 s drifts to 0.38 deg / 3.4 cm mean in the room at 28 ms a keyframe, 5 s 0.17 deg / 2.2 cm at
    # 38 ms, 6 s 0.10 deg / 1.4 cm at 67 ms (only just real time at 15 keyframes a second); EuRoC's 30 s
    # do not notice
    window_s: float | None = 5.0
    extra_iterations: int = 1  # solver updates without new factors after each keyframe's
    # the marginal covariances cost about half a solver update (the smart factors make the Bayes
    # tree's root clique dense), so a keyframe carries them at most this often; 0: every keyframe
    covariance_interval_s: float = 1.0
    board_match_ns: int = 2_000_000  # a view belongs to the keyframe within this of its time


@dataclass(frozen=True)
class VioState:
    t_ns: int
    T_world_imu: np.ndarray  # (4, 4)
    velocity_world_m_s: np.ndarray  # (3,)
    gyro_bias_rad_s: np.ndarray  # (3,)
    accel_bias_m_s2: np.ndarray  # (3,)
    tracks: int  # feature tracks with a factor in the solver
    still: bool  # the interval before this keyframe was still (a zero-velocity prior went in)
    # the solver's marginal covariances (acquire.messages.NavState's orders), None between the
    # keyframes that carry them (BackendSettings.covariance_interval_s) or where the solver had none
    pose_covariance: np.ndarray | None = None  # (6, 6) over (x, y, z, rx, ry, rz) in the IMU frame
    velocity_covariance: np.ndarray | None = None  # (3, 3) in the world frame
    bias_covariance: np.ndarray | None = None  # (6, 6) over (gyro xyz, accel xyz)


def _first_sentence(message: str) -> str:
    """A GTSAM exception's first sentence on one line (its variable named: ``... near variable x47.``)."""
    text = " ".join(message.split())
    return re.sub(r"\d{6,} \(Symbol: (\w+)\)", r"\1", text.split(". ")[0]).rstrip(".")


def _midpoint(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The mean of two ``(gyro, accel)`` samples: the rate over the interval between them."""
    return (a[0] + b[0]) / 2, (a[1] + b[1]) / 2


def _rays(xy_norm: np.ndarray) -> np.ndarray:
    """Unit rays ``(x, y, 1) / |(x, y, 1)|`` of normalised image coordinates (N, 2)."""
    rays = np.column_stack([np.asarray(xy_norm, float).reshape(-1, 2), np.ones(len(xy_norm))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _keys(k: int) -> tuple[int, int, int]:
    import gtsam

    return gtsam.symbol("x", k), gtsam.symbol("v", k), gtsam.symbol("b", k)


def _board_key() -> int:
    import gtsam

    return gtsam.symbol("B", 0)


def _right_covariance(R_cam_board: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """A board pose's covariance moved from calibrate.pose_uncertainty's errors (rotation vector and
    offset in the camera frame: ``(exp(phi) R, t + rho)``) to GTSAM's Pose3 tangent (``T Exp(omega, v)``,
    both in the board frame): to first order ``omega = R^T phi`` and ``v = R^T rho``."""
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = np.asarray(R_cam_board, float).T
    return A @ np.asarray(covariance, float) @ A.T


class VioBackend:
    """Feed ``add_imu`` with every IMU sample in time order and ``add_frame`` with each feature frame."""

    def __init__(self, T_imu_cam: np.ndarray, focal_px: float, *, noise: ImuNoise = ImuNoise(),
                 settings: BackendSettings = BackendSettings(), fisheye: tuple | None = None) -> None:
        import gtsam

        self.settings, self.noise = settings, noise
        self._gtsam = gtsam
        self._T_imu_cam = gtsam.Pose3(np.asarray(T_imu_cam, dtype=float))
        # measurements in pixels (a fisheye's own model) or in normalised coordinates (units of 1 / focal)
        unit = 1.0 if fisheye is not None else 1.0 / focal_px
        if fisheye is not None:
            K, D = np.asarray(fisheye[0], float).reshape(3, 3), np.asarray(fisheye[1], float).reshape(-1)
            self._K = gtsam.Cal3Fisheye(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], *D[:4])
            self._factor = gtsam.SmartProjectionPoseFactorCal3Fisheye
        else:
            self._K = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
            self._factor = gtsam.SmartProjectionPoseFactorCal3_S2
        self._pixel_noise = gtsam.noiseModel.Isotropic.Sigma(2, settings.pixel_sd_px * unit)
        self._smart_params = gtsam.SmartProjectionParams(gtsam.LinearizationMode.HESSIAN,
                                                         gtsam.DegeneracyMode.ZERO_ON_DEGENERACY)
        # GTSAM's triangulation calls a track degenerate below this DLT singular value; its default 1 is
        # for pixel measurements, and normalised ones are 1 / focal smaller
        self._smart_params.setRankTolerance(unit)
        self._smart_params.setLandmarkDistanceThreshold(settings.landmark_distance_threshold_m)
        self._smart_params.setDynamicOutlierRejectionThreshold(settings.outlier_px * unit)
        self._pixels = fisheye is not None
        self._isam = self._new_solver()
        self.failures: list[tuple[int, str]] = []  # (t_ns, why) of each solver failure it restarted after
        self.rebuilds: list[tuple[int, str]] = []  # (t_ns, why) of each failed update a rebuilt solver took
        self._factor_slots = 0  # the solver's factor slots after its last successful update
        self._poses: dict[int, np.ndarray] = {}  # every keyframe's latest estimate (kept once marginalised)
        self._pim_params = preintegration_params(noise)
        self._pim = None
        self._imu: deque = deque()
        self._hold: tuple[np.ndarray, np.ndarray] | None = None
        self._t_integrated = 0
        self._interval = []  # (gyro, accel) of the samples integrated since the last keyframe
        self._previous: dict[int, np.ndarray] = {}  # the last frame's features, by track id
        self._focal_px = float(focal_px)
        self._k = -1
        self._t_key = 0
        self._key_times: list[int] = []
        self._tracks: dict[int, list[tuple[int, np.ndarray]]] = {}
        self._first_rays: dict[int, np.ndarray] = {}  # each track segment's first ray, in the world
        self._cos_min_parallax = float(np.cos(np.radians(settings.min_parallax_deg)))
        self._slots: dict[int, int] = {}  # track id -> its smart factor's index in the solver
        self._pose_keys: dict[int, int] = {}  # keyframe index -> its pose's key
        self._factors: dict[int, object] = {}  # track id -> that smart factor (its triangulated point)
        self._state = None  # (NavState, bias) of the last keyframe
        self._t_covariance = -(1 << 62)  # the last keyframe given its covariances
        self._board_views: dict[int, tuple] = {}  # t_ns -> (T_imu_board Pose3, noise) of views to come
        self._board_in_solver = False  # the board's pose B is a variable of the solver
        self._qr_until_ns = 0  # after a QR rebuild: when the factors go back to a Cholesky solver
        self.T_world_board: np.ndarray | None = None  # the board's latest estimate (kept after a restart)

    # --- the start -------------------------------------------------------------------------

    def _new_solver(self, factorization: str = "CHOLESKY"):
        gtsam, s = self._gtsam, self.settings
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(s.relinearize_threshold)
        params.relinearizeSkip = 1
        params.setFactorization(factorization)
        if s.window_s is None:
            return gtsam.ISAM2(params)
        return gtsam.IncrementalFixedLagSmoother(s.window_s, params)

    def start(self, t_ns: int, R_world_imu: np.ndarray, gyro_bias_rad_s, *, position_m=(0.0, 0.0, 0.0),
              velocity_m_s=(0.0, 0.0, 0.0), rotation_sd_rad: float | None = None,
              velocity_sd_m_s: float | None = None) -> None:
        """Anchor keyframe 0 at ``t_ns``: by default at the origin and at rest (the static start), tilted by
        ``R_world_imu``; a dynamic start gives its position, velocity and their looser sigmas."""
        gtsam, s = self._gtsam, self.settings
        pose = gtsam.Pose3(gtsam.Rot3(np.asarray(R_world_imu, float)), np.asarray(position_m, float))
        bias = gtsam.imuBias.ConstantBias(np.zeros(3), np.asarray(gyro_bias_rad_s, float))
        self._k = 0
        self._key_times = [int(t_ns)]
        self._t_integrated = int(t_ns)
        self._anchor(int(t_ns), pose, np.asarray(velocity_m_s, float), bias, rotation_sd_rad or s.prior_rotation_sd_rad,
                     velocity_sd_m_s or s.prior_velocity_sd_m_s)

    def _anchor(self, t_ns: int, pose, velocity: np.ndarray, bias, rotation_sd_rad: float, velocity_sd_m_s: float):
        """Priors on keyframe ``self._k``'s state: the start, or the restart after a solver failure."""
        gtsam, s = self._gtsam, self.settings
        x, v, b = _keys(self._k)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.PriorFactorPose3(x, pose, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[np.full(3, rotation_sd_rad), np.full(3, s.prior_position_sd_m)])))
        graph.add(gtsam.PriorFactorVector(v, velocity, gtsam.noiseModel.Isotropic.Sigma(3, velocity_sd_m_s)))
        graph.add(gtsam.PriorFactorConstantBias(b, bias, gtsam.noiseModel.Diagonal.Sigmas(
            np.r_[np.full(3, s.prior_accel_bias_sd_m_s2), np.full(3, s.prior_gyro_bias_sd_rad_s)])))
        values.insert(x, pose)
        values.insert(v, velocity)
        values.insert(b, bias)
        self._solve(graph, values, [], {x: t_ns, v: t_ns, b: t_ns})
        self._t_key = t_ns
        self._poses[self._k] = pose.matrix()
        self._state = (gtsam.NavState(pose, velocity), bias)
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._pim_params, bias)
        self._interval = []

    def add_board(self, T_world_board: np.ndarray, views) -> None:
        """The anchoring board as a variable (module docstring), at ``T_world_board`` (the board start's),
        with its ``views``: ``(t_ns, T_cam_board, covariance)`` on the camera's frames (covariance 6x6 as
        :class:`estimate.vio.anchor.BoardView`'s, or None for a tenth of a degree and a millimetre). A view
        goes in with the keyframe at its time, now for those already in the solver."""
        gtsam = self._gtsam
        if self._state is None:
            raise EstimatorError("the VIO back end has not started: add the board after start()")
        self._board_views = {}
        for t_ns, T_cam_board, covariance in views:
            T_cam_board = np.asarray(T_cam_board, float)
            if covariance is None:
                covariance = np.diag(np.r_[np.full(3, np.radians(0.1) ** 2), np.full(3, 1e-3 ** 2)])
            noise = gtsam.noiseModel.Gaussian.Covariance(_right_covariance(T_cam_board[:3, :3], covariance))
            self._board_views[int(t_ns)] = (self._T_imu_cam.compose(gtsam.Pose3(T_cam_board)), noise)
        B = _board_key()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        values.insert(B, gtsam.Pose3(np.asarray(T_world_board, float)))
        for k, t_key in enumerate(self._key_times):
            self._add_board_view(graph, k, t_key)
        if graph.size() == 0:
            raise EstimatorError("a board's views must include the back end's first keyframe (its start)")
        self._solve(graph, values, [], {B: self._t_key})
        self._board_in_solver = True
        self.T_world_board = self._isam.calculateEstimate().atPose3(B).matrix()

    def _add_board_view(self, graph, k: int, t_ns: int) -> None:
        """Keyframe ``k``'s board view (the one within ``board_match_ns`` of ``t_ns``), if it had one."""
        if not self._board_views:
            return
        match_ns = self.settings.board_match_ns
        times = np.fromiter(self._board_views, np.int64)
        nearest = int(times[np.argmin(np.abs(times - t_ns))])
        if abs(nearest - t_ns) <= match_ns:
            T_imu_board, noise = self._board_views.pop(nearest)
            graph.add(self._gtsam.BetweenFactorPose3(_keys(k)[0], _board_key(), T_imu_board, noise))
        for t in times[times < t_ns - match_ns]:  # views of frames that were no keyframe: none will come
            self._board_views.pop(int(t), None)

    # --- IMU -------------------------------------------------------------------------------

    def add_imu(self, t_ns: int, gyro_rad_s, accel_m_s2) -> None:
        self._imu.append((int(t_ns), np.asarray(gyro_rad_s, float), np.asarray(accel_m_s2, float)))

    def _integrate_to(self, t_end_ns: int) -> None:
        """Preintegrate the buffered samples up to ``t_end_ns``: between two samples their mean (midpoint
        integration, as VINS-Mono's: holding the first would lag a turning head's rotation by half a sample
        period, 0.1 deg per keyframe at 50 deg/s^2), after the last one it held until ``t_end_ns``."""
        bias = self._state[1]
        while self._imu and self._imu[0][0] <= t_end_ns:
            t, gyro, accel = self._imu.popleft()
            if t <= self._t_integrated:
                self._hold = (gyro, accel)  # before the start, or a repeat: it only sets the held value
                continue
            if self._hold is not None:
                self._step(_midpoint(self._hold, (gyro, accel)), (t - self._t_integrated) * 1e-9, bias)
            self._hold, self._t_integrated = (gyro, accel), t
        if self._hold is not None and t_end_ns > self._t_integrated:
            self._step(self._hold, (t_end_ns - self._t_integrated) * 1e-9, bias)
            self._t_integrated = t_end_ns

    def predict_at(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``(T_world_imu, velocity)`` at ``t_ns`` (after the last keyframe): its state carried on by the IMU
        samples given since, integrated as :meth:`_integrate_to` does (the IMU-rate pose between keyframes)."""
        if self._state is None:
            raise EstimatorError("the VIO back end has not started")
        nav, bias = self._state
        pim = self._gtsam.PreintegratedCombinedMeasurements(self._pim_params, bias)
        t_last, hold = self._t_integrated, self._hold
        for t, gyro, accel in self._imu:
            if t > t_ns:
                break
            if t > t_last and hold is not None:
                gyro_mid, accel_mid = _midpoint(hold, (gyro, accel))
                pim.integrateMeasurement(accel_mid, gyro_mid, (t - t_last) * 1e-9)
                t_last = t
            hold = (gyro, accel)
            t_last = max(t_last, t)
        if hold is not None and t_ns > t_last:
            pim.integrateMeasurement(hold[1], hold[0], (t_ns - t_last) * 1e-9)
        predicted = pim.predict(nav, bias)
        return predicted.pose().matrix(), np.asarray(predicted.velocity(), float)

    def _step(self, sample, dt_s: float, bias) -> None:
        gyro, accel = sample
        self._pim.integrateMeasurement(accel, gyro, dt_s)
        self._interval.append(sample)

    def _still(self, frame: FeatureFrame) -> bool:
        """The rig rested since the last keyframe: neither the features nor the IMU moved (module docstring)."""
        s, bias = self.settings, self._state[1]
        common = [(self._previous[i], xy) for i, xy in zip(frame.ids.tolist(), frame.xy_norm) if i in self._previous]
        if len(common) < 5 or not self._interval:
            return False
        disparity_px = float(np.median([np.linalg.norm(a - b) for a, b in common])) * self._focal_px
        gyro = np.mean([g for g, _ in self._interval], axis=0) - bias.gyroscope()
        accel = np.linalg.norm(np.mean([a for _, a in self._interval], axis=0))
        return (disparity_px < s.still_disparity_px and np.linalg.norm(gyro) < s.still_gyro_rad_s
                and abs(accel - self.noise.gravity_m_s2) < s.still_accel_m_s2)

    # --- keyframes ---------------------------------------------------------------------------

    def add_frame(self, frame: FeatureFrame) -> VioState:
        """Make ``frame`` a keyframe: its IMU factor, its features' smart factors, one solver update."""
        gtsam, s = self._gtsam, self.settings
        if self._state is None:
            raise EstimatorError("the VIO back end has not started: call start() first (the static start)")
        if frame.t_ns <= self._t_key:
            raise EstimatorError(f"feature frame at {frame.t_ns} ns is not after the last keyframe ({self._t_key} ns)")
        self._integrate_to(frame.t_ns)
        k = self._k + 1
        x0, v0, b0 = _keys(k - 1)
        x1, v1, b1 = _keys(k)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.CombinedImuFactor(x0, v0, x1, v1, b0, b1, self._pim))
        nav, bias = self._state
        predicted = self._pim.predict(nav, bias)
        values.insert(x1, predicted.pose())
        values.insert(v1, predicted.velocity())
        values.insert(b1, bias)
        still = bool(self._still(frame))
        if still:
            graph.add(gtsam.PriorFactorVector(v1, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(
                3, s.zero_velocity_sd_m_s)))
        R_world_cam = predicted.pose().rotation().matrix() @ self._T_imu_cam.rotation().matrix()
        replaced, added = self._feature_factors(frame, k, graph, R_world_cam)
        times = {x1: frame.t_ns, v1: frame.t_ns, b1: frame.t_ns}
        if self._board_in_solver:
            self._add_board_view(graph, k, frame.t_ns)
            times[_board_key()] = frame.t_ns  # renewed: the window never marginalises the board
        try:
            if self._qr_until_ns and frame.t_ns >= self._qr_until_ns:  # a window in QR: Cholesky again
                new_slots, _ = self._rebuild_cholesky_or_qr(graph, values, replaced, times, frame.t_ns)
            else:
                new_slots = self._solve(graph, values, replaced, times)
        except RuntimeError as exc:  # GTSAM's IndeterminantLinearSystemException, among others
            why = _first_sentence(str(exc))
            if s.window_s is None:
                return self._restart(frame, predicted, bias, still, why)
            try:
                new_slots, qr = self._rebuild_cholesky_or_qr(graph, values, replaced, times, frame.t_ns)
            except RuntimeError:
                return self._restart(frame, predicted, bias, still, why)
            self.rebuilds.append((int(frame.t_ns), why + (" (solved by QR)" if qr else "")))
        for (track, factor), slot in zip(added, new_slots[graph.size() - len(added):]):
            self._slots[track], self._factors[track] = slot, factor
        estimate = self._isam.calculateEstimate()
        pose, velocity, bias = estimate.atPose3(x1), estimate.atVector(v1), estimate.atConstantBias(b1)
        for key_index in range(max(0, k - self._window_keys()), k + 1):
            x = _keys(key_index)[0]
            if estimate.exists(x):
                self._poses[key_index] = estimate.atPose3(x).matrix()
        if self._board_in_solver:
            self.T_world_board = estimate.atPose3(_board_key()).matrix()
        self._state = (gtsam.NavState(pose, velocity), bias)
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._pim_params, bias)
        self._k, self._t_key, self._interval = k, frame.t_ns, []
        self._key_times.append(int(frame.t_ns))
        self._previous = dict(zip(frame.ids.tolist(), frame.xy_norm))
        covariances = (None, None, None)
        if (frame.t_ns - self._t_covariance) * 1e-9 >= s.covariance_interval_s:
            covariances, self._t_covariance = self._covariances(k), frame.t_ns
        return VioState(frame.t_ns, pose.matrix(), np.asarray(velocity, float), bias.gyroscope(),
                        bias.accelerometer(), len(self._slots), still, *covariances)

    def _covariances(self, k: int) -> tuple[np.ndarray | None, ...]:
        """Keyframe ``k``'s marginal covariances: pose, velocity, biases (VioState's orders).

        GTSAM orders a Pose3's tangent (rotation, translation) and a bias's (accel, gyro), both in
        the body frame; VioState's are swapped to translation first and gyro first."""
        gtsam = self._gtsam
        x, v, b = _keys(k)
        swap = np.r_[3:6, 0:3]
        # the Bayes tree's own marginals (the newest keyframe sits at its root: cheap); the fixed-lag
        # smoother's marginalCovariance would build them from the whole graph
        isam = self._isam if self.settings.window_s is None else self._isam.getISAM2()
        try:
            joint = isam.jointMarginalCovariance(gtsam.KeyVector([x, v, b]))
            pose = joint.at(x, x)[np.ix_(swap, swap)]
            velocity = joint.at(v, v)
            bias = joint.at(b, b)[np.ix_(swap, swap)]
        except RuntimeError:  # an indeterminate system: the estimate stands, its covariance is unknown
            return None, None, None
        return pose, velocity, bias

    def _solve(self, graph, values, replaced: list[int], times: dict[int, int]) -> list[int]:
        """One solver update; the slots of the new factors, in ``graph``'s order."""
        if self.settings.window_s is None:
            slots = list(self._isam.update(graph, values, replaced).getNewFactorsIndices())
        else:
            self._isam.update(graph, values, {key: t * 1e-9 for key, t in times.items()}, replaced)
            slots = list(self._isam.getISAM2Result().getNewFactorsIndices())
        for _ in range(self.settings.extra_iterations):
            self._isam.update()
        if self.settings.window_s is not None:  # (what a rebuild keeps: plain ISAM2 is never rebuilt)
            self._factor_slots = self._isam.getFactors().size()
        return slots

    def _rebuild_cholesky_or_qr(self, graph, values, replaced: list[int], times: dict[int, int],
                                t_ns: int) -> tuple[list[int], bool]:
        """:meth:`_rebuild` with Cholesky, else with QR (slower, but it takes a system Cholesky calls
        indeterminate), which then runs for a window before the factors go back to a Cholesky solver;
        ``(slots, whether QR took it)``. Raises RuntimeError when both fail."""
        try:
            slots = self._rebuild(graph, values, replaced, times)
            self._qr_until_ns = 0
            return slots, False
        except RuntimeError:
            slots = self._rebuild(graph, values, replaced, times, "QR")
            self._qr_until_ns = t_ns + int(self.settings.window_s * 1e9)
            return slots, True

    def _rebuild(self, graph, values, replaced: list[int], times: dict[int, int],
                 factorization: str = "CHOLESKY") -> list[int]:
        """After a failed update: a new smoother from the old one's factors (its marginals included) at
        its linearisation point, with this keyframe's factors, eliminated by ``factorization``
        (``CHOLESKY`` or ``QR``); the slots of ``graph``'s factors. The old solver stays if this fails.

        An incremental update can call a system indeterminate that a fresh elimination (a new
        ordering of the same factors) solves: on the simulated head-mounted rig ten updates of eleven
        that fail are taken so, keeping what the window knew. Raises RuntimeError when even that
        fails (then :meth:`_restart`)."""
        gtsam = self._gtsam
        old = self._isam
        factors, point, stamps = old.getFactors(), gtsam.Values(old.getLinearizationPoint()), old.timestamps()
        kept, slot_of = gtsam.NonlinearFactorGraph(), {}
        skip = set(replaced)
        for i in range(min(factors.size(), self._factor_slots)):  # the failed update's own factors left out
            factor = factors.at(i)
            if factor is not None and i not in skip:
                slot_of[i] = kept.size()
                kept.add(factor)
        first_new = kept.size()
        kept.push_back(graph)
        for key in values.keys():
            if point.exists(key):
                point.erase(key)
        point.insert(values)
        solver = self._new_solver(factorization)
        stamps.update({key: t * 1e-9 for key, t in times.items()})
        solver.update(kept, point, stamps)
        slots = list(solver.getISAM2Result().getNewFactorsIndices())
        for _ in range(self.settings.extra_iterations):
            solver.update()
        self._isam = solver
        self._slots = {track: slots[slot_of[slot]] for track, slot in self._slots.items() if slot in slot_of}
        self._factors = {track: self._factors[track] for track in self._slots}
        self._factor_slots = self._isam.getFactors().size()
        return slots[first_new:first_new + graph.size()]

    def _window_keys(self) -> int:
        """How many of the latest keyframes may still be in the solver (all, without a window)."""
        if self.settings.window_s is None or len(self._key_times) < 2:
            return len(self._key_times) + 1
        t = np.asarray(self._key_times[-50:], np.int64)
        period_s = float(np.median(np.diff(t))) * 1e-9 if len(t) > 1 else self.settings.window_s
        return int(self.settings.window_s / max(period_s, 1e-3)) + 2

    @property
    def started(self) -> bool:
        return self._state is not None

    @property
    def keyframes_in_solver(self) -> int:
        """How many keyframes the solver holds now (bounded by the window, when there is one)."""
        estimate = self._isam.calculateEstimate()
        return sum(estimate.exists(_keys(k)[0]) for k in range(len(self._key_times)))

    def _too_old(self, key_index: int, t_ns: int) -> bool:
        """A factor on this keyframe must not be replaced any more: it nears the window's edge."""
        window = self.settings.window_s
        return window is not None and (t_ns - self._key_times[key_index]) * 1e-9 > window / 2

    def _restart(self, frame: FeatureFrame, predicted, bias, still: bool, why: str) -> VioState:
        """After a solver failure: a new solver anchored on the IMU's prediction for this frame, tracks anew.

        What the old solver knew is lost except this state (a looser prior than the start's), so
        the failure is kept in :attr:`failures` for the estimate's log.
        """
        self.failures.append((int(frame.t_ns), why))
        self._isam, self._qr_until_ns = self._new_solver(), 0
        self._board_in_solver, self._board_views = False, {}  # the board stays where it was last estimated
        self._tracks.clear()
        self._first_rays.clear()
        self._slots.clear()
        self._factors.clear()
        self._k += 1
        self._key_times.append(int(frame.t_ns))
        self._anchor(int(frame.t_ns), predicted.pose(), predicted.velocity(), bias, 0.02, 0.2)
        self._previous = dict(zip(frame.ids.tolist(), frame.xy_norm))
        pose, velocity = predicted.pose(), predicted.velocity()
        return VioState(frame.t_ns, pose.matrix(), np.asarray(velocity, float), bias.gyroscope(),
                        bias.accelerometer(), 0, still)

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_ns (K,), T_world_imu (K, 4, 4))`` of every keyframe: as the solver now estimates those in its
        window, as it last did those marginalised before."""
        estimate = self._isam.calculateEstimate()
        for k in range(len(self._key_times)):
            x = _keys(k)[0]
            if estimate.exists(x):
                self._poses[k] = estimate.atPose3(x).matrix()
        return np.asarray(self._key_times, np.int64), np.stack([self._poses[k] for k in range(len(self._key_times))])

    def _pose_key(self, k: int) -> int:
        """``x_k``'s key, cached (a track's factor is made again with all its keys at every keyframe)."""
        key = self._pose_keys.get(k)
        if key is None:
            key = self._pose_keys[k] = _keys(k)[0]
        return key

    def keyframe_pose(self, t_ns: int) -> np.ndarray | None:
        """``T_world_imu`` of the keyframe at ``t_ns``, as the solver last estimated it; None if no keyframe
        was at that time."""
        k = bisect.bisect_left(self._key_times, int(t_ns))
        if k == len(self._key_times) or self._key_times[k] != int(t_ns):
            return None
        return self._poses.get(k)

    def landmarks(self, track_ids) -> dict[int, np.ndarray]:
        """The world points (m) of those tracks whose smart factor is in the solver and triangulates now
        (a valid triangulation at the solver's estimate: not degenerate, behind the camera, too far or
        an outlier)."""
        estimate = self._isam.calculateEstimate()
        points = {}
        for track in track_ids:
            factor = self._factors.get(int(track))
            if factor is None or not all(estimate.exists(key) for key in factor.keys()):
                continue
            result = factor.point(estimate)
            if result.valid():
                points[int(track)] = np.asarray(result.get(), float)
        return points

    def _budget(self, frame: FeatureFrame) -> list[tuple[int, np.ndarray]]:
        """At most ``max_features`` of the frame's tracks (those with a factor first, then the longer-seen), each
        with its measurement in the factors' space (pixels for a fisheye, else normalised coordinates)."""
        if self._pixels and frame.uv_px is None:
            raise EstimatorError("a fisheye back end needs each feature frame's pixels (FeatureFrame.uv_px)")
        features = list(zip(frame.ids.tolist(), frame.uv_px if self._pixels else frame.xy_norm))
        if len(features) <= self.settings.max_features:
            return features
        rank = {t: (t not in self._slots, -len(self._tracks.get(t, ()))) for t, _ in features}
        return sorted(features, key=lambda f: rank[f[0]])[:self.settings.max_features]

    def _feature_factors(self, frame: FeatureFrame, k: int, graph, R_world_cam: np.ndarray
                         ) -> tuple[list[int], list[int]]:
        """Add each grown track's new smart factor to ``graph``; the solver slots they replace, and their
        ``(track id, factor)``.

        ``R_world_cam`` is the keyframe's predicted camera rotation: it turns the frame's rays into the
        world, where a track's parallax is the angle between its first ray and this one."""
        replaced, added = [], []
        rays_world = _rays(frame.xy_norm) @ R_world_cam.T
        ray_of = dict(zip(frame.ids.tolist(), rays_world))
        for track, xy in self._budget(frame):
            observations = self._tracks.setdefault(track, [])
            if len(observations) == self.settings.max_track_keyframes or (
                    observations and self._too_old(observations[0][0], frame.t_ns)):
                # the full segment's factor stays in the solver as it is; the track goes on in a new one
                # (no observation in both: none counts twice)
                self._slots.pop(track, None)
                self._factors.pop(track, None)
                observations.clear()
            if not observations:
                self._first_rays[track] = ray_of[track]
            observations.append((k, xy))
            if len(observations) < self.settings.min_observations:
                continue
            if track not in self._slots and float(ray_of[track] @ self._first_rays[track]) > self._cos_min_parallax:
                continue  # rays nearly parallel: its triangulation would be noise, pulling the poses
            factor = self._factor(self._pixel_noise, self._K, self._T_imu_cam, self._smart_params)
            for key_index, point in observations:
                factor.add(point, self._pose_key(key_index))
            graph.add(factor)
            added.append((track, factor))
            if track in self._slots:
                replaced.append(self._slots.pop(track))
        return replaced, added
