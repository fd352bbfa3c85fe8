"""Starting the VIO without ground truth while the rig moves: visual structure from motion, then its alignment to the IMU.

VINS-Mono's initialisation (Qin, Li & Shen 2018, "VINS-Mono", Sec. V), over a window of
keyframes:

1. **Visual SfM, up to scale** (Sec. V-A): the first keyframe ``c0`` with enough parallax to the
   last gives their relative pose (the five-point essential matrix in RANSAC,
   ``cv2.findEssentialMat`` on normalised coordinates, then ``cv2.recoverPose``); the tracks both
   see are triangulated, every other keyframe's pose comes from them by PnP, and the tracks the
   window's first and last keyframes do not share are triangulated from the keyframes that saw
   them. Poses ``T_c0_ck`` with the translation's scale unknown, refined together by a bundle
   adjustment on the tracks seen three or more times (GTSAM smart factors, the gauge fixed by
   ``c0`` and the first-to-last distance).
2. **Gyroscope bias** (Sec. V-B-1, Eq. 15): the bias that makes the preintegrated rotations agree
   with the visual ones between consecutive keyframes, ``min sum |Log(dR_k(b_g)^T R_bk_bk+1)|^2``,
   by Gauss-Newton (two steps; the Jacobian by re-integration with the bias nudged).
3. **Velocities, gravity and metric scale** (Sec. V-B-2, Eqs. 16-18), linear: with the IMU's
   positions ``p_bk = s p_ck - R_c0_bk t_bc`` (``t_bc`` the camera's position on the IMU) and
   GTSAM's preintegrated ``dP_k``, ``dV_k`` (no gravity in them), each consecutive pair gives
   ``s (p_ck+1 - p_ck) - v_k dt - g dt^2 / 2 = R_c0_bk dP_k + (R_c0_bk+1 - R_c0_bk) t_bc`` and
   ``v_k+1 - v_k - g dt = R_c0_bk dV_k``, least squares in the velocities ``v_k`` and gravity ``g``
   (both in ``c0``) and ``s``.
4. **Gravity refined on its sphere** (Sec. V-B-3): ``g = |g0| g_hat + B w`` with ``B`` a basis of
   the tangent plane at ``g_hat``, re-solved for ``w`` four times with ``|g|`` held at its known
   norm.

The result is rotated so gravity points along the world's ``-z`` (yaw zero, as the static start
does) and moved so the first keyframe's IMU is at the origin.

:func:`initialize_from_board` is the same with step 1 replaced by the camera's metric poses on a
board of known size (PnP): steps 2-4 with the scale known, so a rig that only sways starts, and
the world is tied to the board (``T_world_board``). Each check that fails says what the
recording lacks (parallax, tracks, excitation); the caller tries again on a later window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import EstimatorError
from estimate.vio.imu import ImuNoise
from estimate.vio.inputs import FeatureFrame

__all__ = ["InitSettings", "CalibrationMismatch", "Initialization", "initialize", "initialize_from_board",
           "check_rotations"]


@dataclass(frozen=True)
class InitSettings:
    min_parallax_px: float = 20.0  # mean track displacement between c0 and the last keyframe (VINS-Mono: 30)
    min_tracks: int = 15
    ransac_px: float = 1.0
    min_accel_sd_m_s2: float = 0.05  # excitation: the specific force must vary, or scale is unobservable
    max_gravity_error_m_s2: float = 1.0  # the linear solve's |g| against the nominal, before refinement
    # the camera's rotations between keyframes against the gyro's, after the best bias: 0.1 deg RMS on
    # EuRoC, 3 deg there with T_imu_cam's rotation inverted
    max_rotation_disagreement_deg: float = 1.0


class CalibrationMismatch(EstimatorError):
    """The camera's motion and the IMU's disagree beyond noise: the camera-IMU calibration is wrong."""


@dataclass(frozen=True)
class Initialization:
    t_ns: np.ndarray  # (N,) the window's keyframe times
    T_world_imu: np.ndarray  # (N, 4, 4)
    velocity_world_m_s: np.ndarray  # (N, 3)
    gyro_bias_rad_s: np.ndarray  # (3,)
    scale: float  # metres per SfM unit (1 for a board start)
    gravity_norm_before_refinement_m_s2: float
    T_world_board: np.ndarray | None = None  # (4, 4) a board start's board in the world frame


def initialize(frames: list[FeatureFrame], t_imu_ns, gyro_rad_s, accel_m_s2, T_imu_cam: np.ndarray,
               focal_px: float, *, noise: ImuNoise = ImuNoise(), settings: InitSettings = InitSettings()
               ) -> Initialization:
    """The window's states from ``frames`` (normalised coordinates) and the IMU samples over them."""
    if len(frames) < 4:
        raise EstimatorError(f"initialisation needs a window of at least 4 keyframes, got {len(frames)}")
    t_imu = np.asarray(t_imu_ns, np.int64)
    gyro, accel = np.asarray(gyro_rad_s, float), np.asarray(accel_m_s2, float)
    inside = (t_imu >= frames[0].t_ns) & (t_imu <= frames[-1].t_ns)
    if inside.sum() < 10:
        raise EstimatorError("initialisation: too few IMU samples over the window")
    # excitation from the frame intervals' mean specific force: per sample, the scatter would be the
    # accelerometer's noise as much as the motion
    force_norms = [np.linalg.norm(accel[(t_imu >= a.t_ns) & (t_imu < b.t_ns)], axis=1).mean()
                   for a, b in zip(frames, frames[1:]) if np.any((t_imu >= a.t_ns) & (t_imu < b.t_ns))]
    if float(np.std(force_norms)) < settings.min_accel_sd_m_s2:
        raise EstimatorError(f"initialisation: the rig hardly accelerated over the window (the frame intervals' "
                             f"mean specific force scatters {np.std(force_norms):.3f} m/s^2, under "
                             f"{settings.min_accel_sd_m_s2}: metric scale is not observable); move it, not only "
                             f"turn it")
    t_bc = T_imu_cam[:3, 3]
    pieces, T_c0_c, R_c0_b, bias = _visual_rotations(frames, t_imu, gyro, accel, T_imu_cam, focal_px, noise, settings)
    deltas = [_preintegrate(piece, bias, noise) for piece in pieces]
    v, g, s, g_norm0 = _align(T_c0_c[:, :3, 3], R_c0_b, t_bc, deltas, noise.gravity_m_s2, settings)
    return _in_world([f.t_ns for f in frames], R_c0_b, s * T_c0_c[:, :3, 3] - R_c0_b @ t_bc, v, g, bias, s, g_norm0,
                     c0_is_board=False)


def check_rotations(frames: list[FeatureFrame], t_imu_ns, gyro_rad_s, accel_m_s2, T_imu_cam: np.ndarray,
                    focal_px: float, *, noise: ImuNoise = ImuNoise(), settings: InitSettings = InitSettings()) -> None:
    """The camera-IMU calibration checked on a window of ``frames``: step 1's rotations against the gyro's
    (steps 1-2 of :func:`initialize`, without its need of acceleration).

    Raises :class:`CalibrationMismatch` when they disagree, EstimatorError when the window cannot tell
    (too little parallax or too few tracks: try a later one)."""
    if len(frames) < 4:
        raise EstimatorError(f"a rotation check needs a window of at least 4 keyframes, got {len(frames)}")
    t_imu = np.asarray(t_imu_ns, np.int64)
    gyro, accel = np.asarray(gyro_rad_s, float), np.asarray(accel_m_s2, float)
    _visual_rotations(frames, t_imu, gyro, accel, T_imu_cam, focal_px, noise, settings)


def _visual_rotations(frames, t_imu, gyro, accel, T_imu_cam: np.ndarray, focal_px: float, noise: ImuNoise,
                      settings: InitSettings):
    """Steps 1-2: ``(IMU pieces per interval, T_c0_c (N, 4, 4) up to scale, R_c0_b (N, 3, 3), gyro bias)``
    with the camera's rotations checked against the gyro's (module docstring)."""
    R_bc = T_imu_cam[:3, :3]
    pieces = [_imu_between(t_imu, gyro, accel, a.t_ns, b.t_ns) for a, b in zip(frames, frames[1:])]
    _check_translation_parallax(frames, pieces, R_bc, focal_px, noise, settings)
    T_c0_c = _visual_sfm(frames, focal_px, settings)
    R_c0_b = T_c0_c[:, :3, :3] @ R_bc.T
    bias = _gyro_bias(pieces, R_c0_b, noise)
    _check_rotations(pieces, R_c0_b, bias, noise, settings)
    return pieces, T_c0_c, R_c0_b, bias


def initialize_from_board(t_ns, T_board_cam: np.ndarray, t_imu_ns, gyro_rad_s, accel_m_s2, T_imu_cam: np.ndarray,
                          *, noise: ImuNoise = ImuNoise(), settings: InitSettings = InitSettings()) -> Initialization:
    """The window's states from the camera's metric poses on a board of known size (``T_board_cam``
    (N, 4, 4) by PnP at the times ``t_ns``) and the IMU samples over them.

    The board's poses take the place of step 1's structure from motion, in metres: steps 2-4 run
    with the scale known (``s = 1``), so a rig that only sways while it looks at the board starts
    as well as one that walks. The world is the usual one (gravity along ``-z``, the first IMU
    pose at the origin) and ``T_world_board`` ties it to the board, hence to the room.
    """
    t_ns = np.asarray(t_ns, np.int64)
    T_board_cam = np.asarray(T_board_cam, float)
    if len(t_ns) < 4 or T_board_cam.shape != (len(t_ns), 4, 4) or np.any(np.diff(t_ns) <= 0):
        raise EstimatorError(f"a board start needs 4 or more board poses at increasing times, got {len(t_ns)}")
    t_imu = np.asarray(t_imu_ns, np.int64)
    gyro, accel = np.asarray(gyro_rad_s, float), np.asarray(accel_m_s2, float)
    if ((t_imu >= t_ns[0]) & (t_imu <= t_ns[-1])).sum() < 10:
        raise EstimatorError("a board start: too few IMU samples over the board's views")
    R_bc, t_bc = T_imu_cam[:3, :3], T_imu_cam[:3, 3]
    pieces = [_imu_between(t_imu, gyro, accel, a, b) for a, b in zip(t_ns, t_ns[1:])]
    R_c0_b = T_board_cam[:, :3, :3] @ R_bc.T  # "c0" is the board here
    bias = _gyro_bias(pieces, R_c0_b, noise)
    _check_rotations(pieces, R_c0_b, bias, noise, settings)
    deltas = [_preintegrate(piece, bias, noise) for piece in pieces]
    p_c = T_board_cam[:, :3, 3]
    v, g, _, g_norm0 = _align(p_c, R_c0_b, t_bc, deltas, noise.gravity_m_s2, settings, scale=1.0)
    return _in_world(t_ns, R_c0_b, p_c - R_c0_b @ t_bc, v, g, bias, 1.0, g_norm0, c0_is_board=True)


def _in_world(t_ns, R_c0_b, p_b, v, g, bias, scale: float, g_norm0: float, *, c0_is_board: bool) -> Initialization:
    """The window in the world frame: ``c0`` rotated so gravity points along ``-z``, the first IMU at the origin
    (and, when ``c0`` is a board's frame, the board's pose in that world)."""
    R_w_c0, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [g / np.linalg.norm(g)])
    R_w = R_w_c0.as_matrix()
    T = np.tile(np.eye(4), (len(t_ns), 1, 1))
    T[:, :3, :3] = R_w @ R_c0_b
    T[:, :3, 3] = (p_b - p_b[0]) @ R_w.T
    T_world_board = None
    if c0_is_board:
        T_world_board = np.eye(4)
        T_world_board[:3, :3], T_world_board[:3, 3] = R_w, -R_w @ p_b[0]
    return Initialization(np.asarray(t_ns, np.int64), T, v @ R_w.T, bias, scale, g_norm0, T_world_board)


# --- 1. visual structure from motion ----------------------------------------------------------


def _check_translation_parallax(frames, pieces, R_bc: np.ndarray, focal_px: float, noise: ImuNoise,
                                settings: InitSettings) -> None:
    """The window must translate, not only turn: the parallax left once the gyro's rotation is taken out.

    A head turning on the spot moves every feature, but gives the five-point solver no baseline
    and the alignment no scale; the rotation from the first to the last keyframe, integrated from
    the gyro (bias zero: a few mrad/s over a second or two are a fraction of a degree), maps the
    first keyframe's features to where pure rotation would put them.
    """
    R_b = np.eye(3)
    for piece in pieces:
        R_b = R_b @ _preintegrate(piece, np.zeros(3), noise).deltaRij().matrix()
    R_cN_c0 = (R_bc.T @ R_b @ R_bc).T
    ids, x0, x1 = _common(frames[0], frames[-1])
    if len(ids) < settings.min_tracks:
        raise EstimatorError(f"initialisation: the window's first and last keyframes share {len(ids)} tracks, "
                             f"fewer than {settings.min_tracks}")
    rays = np.column_stack([x0, np.ones(len(x0))]) @ R_cN_c0.T
    ahead = rays[:, 2] > 1e-6
    derotated = rays[ahead, :2] / rays[ahead, 2:]
    parallax_px = float(np.median(np.linalg.norm(derotated - x1[ahead], axis=1))) * focal_px if ahead.any() else 0.0
    if parallax_px < settings.min_parallax_px / 2:
        raise EstimatorError(f"initialisation: the rig turned but hardly moved over the window ({parallax_px:.1f} px "
                             f"of parallax without the rotation); walk or move it sideways")



def _common(a: FeatureFrame, b: FeatureFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ids, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    return ids, a.xy_norm[ia], b.xy_norm[ib]


def _triangulate(T_c0_a: np.ndarray, T_c0_b: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Points (c0 frame) from two views' normalised coordinates (DLT, ``cv2.triangulatePoints``)."""
    import cv2

    P = [np.linalg.inv(T)[:3] for T in (T_c0_a, T_c0_b)]
    X = cv2.triangulatePoints(P[0], P[1], xa.T.astype(np.float64), xb.T.astype(np.float64))
    return (X[:3] / X[3]).T


def _in_front(T_c0_c: np.ndarray, points: np.ndarray) -> np.ndarray:
    return (points - T_c0_c[:3, 3]) @ T_c0_c[:3, 2] > 0


def _visual_sfm(frames: list[FeatureFrame], focal_px: float, settings: InitSettings) -> np.ndarray:
    """``T_c0_ck`` (N, 4, 4) up to scale, ``c0`` the first keyframe (module docstring, step 1)."""
    import cv2

    first, last = frames[0], frames[-1]
    ids, x0, x1 = _common(first, last)
    if len(ids) < settings.min_tracks:
        raise EstimatorError(f"initialisation: the window's first and last keyframes share {len(ids)} tracks, "
                             f"fewer than {settings.min_tracks}")
    parallax_px = float(np.linalg.norm(x1 - x0, axis=1).mean()) * focal_px
    if parallax_px < settings.min_parallax_px:
        raise EstimatorError(f"initialisation: {parallax_px:.1f} px of parallax over the window, under "
                             f"{settings.min_parallax_px} px; move the rig further")
    E, inliers = cv2.findEssentialMat(x0, x1, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC, prob=0.999,
                                      threshold=settings.ransac_px / focal_px)
    if E is None or E.shape != (3, 3):
        raise EstimatorError("initialisation: no essential matrix between the window's ends")
    _, R, t, mask = cv2.recoverPose(E, x0, x1, focal=1.0, pp=(0.0, 0.0), mask=inliers)
    good = mask.ravel() > 0
    if good.sum() < settings.min_tracks:
        raise EstimatorError(f"initialisation: {int(good.sum())} tracks agree with the relative pose, fewer than "
                             f"{settings.min_tracks}")
    T_last_c0 = np.eye(4)
    T_last_c0[:3, :3], T_last_c0[:3, 3] = R, t.ravel()
    poses = {0: np.eye(4), len(frames) - 1: np.linalg.inv(T_last_c0)}
    points = dict(zip(ids[good].tolist(), _triangulate(poses[0], poses[len(frames) - 1], x0[good], x1[good])))
    points = {i: p for i, p in points.items() if _in_front(poses[0], p[None])[0]}
    for k in range(1, len(frames) - 1):
        poses[k] = _pnp(frames[k], points, settings)
    return _bundle_adjust(frames, np.stack([poses[k] for k in range(len(frames))]), focal_px)


def _bundle_adjust(frames: list[FeatureFrame], T_c0_c: np.ndarray, focal_px: float) -> np.ndarray:
    """The window's camera poses refined on every track seen 3+ times (GTSAM smart factors, Levenberg-Marquardt),
    the gauge held by ``c0``'s pose and the first-to-last distance (1: the SfM's unit)."""
    import gtsam

    X = [gtsam.symbol("c", k) for k in range(len(frames))]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    # the gauge held firmly, not rigidly: sigmas of 1e-6 make the system so stiff that Levenberg-Marquardt
    # takes no step at all (the window's rotations stayed 0.7 deg off; with 1e-3, 0.08 deg)
    gauge = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)
    graph.add(gtsam.PriorFactorPose3(X[0], gtsam.Pose3(T_c0_c[0]), gauge))
    graph.add(gtsam.RangeFactorPose3(X[0], X[-1], float(np.linalg.norm(T_c0_c[-1, :3, 3] - T_c0_c[0, :3, 3])),
                                     gtsam.noiseModel.Isotropic.Sigma(1, 1e-3)))
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 1.0 / focal_px)
    K = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)
    params = gtsam.SmartProjectionParams(gtsam.LinearizationMode.HESSIAN, gtsam.DegeneracyMode.ZERO_ON_DEGENERACY)
    params.setRankTolerance(1.0 / focal_px)
    params.setDynamicOutlierRejectionThreshold(5.0 / focal_px)
    seen: dict[int, list[tuple[int, np.ndarray]]] = {}
    for k, frame in enumerate(frames):
        for track, xy in zip(frame.ids.tolist(), frame.xy_norm):
            seen.setdefault(track, []).append((k, xy))
    for observations in seen.values():
        if len(observations) >= 3:
            factor = gtsam.SmartProjectionPoseFactorCal3_S2(noise, K, params)
            for k, xy in observations:
                factor.add(np.asarray(xy, float), X[k])
            graph.add(factor)
    for k, T in enumerate(T_c0_c):
        values.insert(X[k], gtsam.Pose3(T))
    try:
        result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    except RuntimeError:
        return T_c0_c  # an ill-posed window keeps the PnP poses; the alignment's checks judge them
    return np.stack([result.atPose3(x).matrix() for x in X])


def _pnp(frame: FeatureFrame, points: dict[int, np.ndarray], settings: InitSettings) -> np.ndarray:
    import cv2

    known = [(p, xy) for i, xy in zip(frame.ids.tolist(), frame.xy_norm) if (p := points.get(i)) is not None]
    if len(known) < 6:
        raise EstimatorError(f"initialisation: a keyframe sees {len(known)} triangulated tracks, too few for its pose")
    obj = np.array([p for p, _ in known], np.float64)
    img = np.array([xy for _, xy in known], np.float64)
    ok, rvec, tvec, _ = cv2.solvePnPRansac(obj, img, np.eye(3), None, reprojectionError=0.01,
                                           flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise EstimatorError("initialisation: PnP found no pose for a keyframe of the window")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return np.linalg.inv(T)  # T_c0_ck


# --- 2. the gyroscope bias ---------------------------------------------------------------------


def _imu_between(t_imu, gyro, accel, a_ns: int, b_ns: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """``(dt_s, gyro, accel)`` steps covering ``[a_ns, b_ns]``, each sample held until the next."""
    k0 = max(int(np.searchsorted(t_imu, a_ns, side="right")) - 1, 0)
    k1 = int(np.searchsorted(t_imu, b_ns, side="left"))
    times = np.concatenate([[a_ns], t_imu[k0 + 1:k1], [b_ns]])
    return [(float(dt) * 1e-9, gyro[k0 + i], accel[k0 + i]) for i, dt in enumerate(np.diff(times)) if dt > 0]


def _preintegrate(piece, gyro_bias: np.ndarray, noise: ImuNoise):
    import gtsam

    params = gtsam.PreintegrationParams.MakeSharedU(noise.gravity_m_s2)
    eye = np.eye(3)
    params.setGyroscopeCovariance(noise.gyro_noise_rad_s_sqrt_hz ** 2 * eye)
    params.setAccelerometerCovariance(noise.accel_noise_m_s2_sqrt_hz ** 2 * eye)
    params.setIntegrationCovariance(1e-8 * eye)
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias(np.zeros(3), gyro_bias))
    for dt, g, a in piece:
        pim.integrateMeasurement(a, g, dt)
    return pim


def _rotation_residuals(pieces, R_c0_b: np.ndarray, bias: np.ndarray, noise: ImuNoise) -> np.ndarray:
    out = []
    for k, piece in enumerate(pieces):
        dR = _preintegrate(piece, bias, noise).deltaRij().matrix()
        R_visual = R_c0_b[k].T @ R_c0_b[k + 1]
        out.append(Rotation.from_matrix(dR.T @ R_visual).as_rotvec())
    return np.concatenate(out)


def _gyro_bias(pieces, R_c0_b: np.ndarray, noise: ImuNoise) -> np.ndarray:
    bias, step = np.zeros(3), 1e-4
    for _ in range(2):
        r = _rotation_residuals(pieces, R_c0_b, bias, noise)
        J = np.column_stack([(_rotation_residuals(pieces, R_c0_b, bias + step * e, noise) - r) / step
                             for e in np.eye(3)])
        bias = bias - np.linalg.lstsq(J, r, rcond=None)[0]
    return bias


def _check_rotations(pieces, R_c0_b: np.ndarray, bias: np.ndarray, noise: ImuNoise, settings: InitSettings) -> None:
    """The camera's rotations must agree with the gyro's once the bias is out, or the calibration is wrong."""
    r = _rotation_residuals(pieces, R_c0_b, bias, noise).reshape(-1, 3)
    rms_deg = float(np.degrees(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))))
    if rms_deg > settings.max_rotation_disagreement_deg:
        raise CalibrationMismatch(
            f"the camera's rotations between keyframes disagree with the gyroscope's by {rms_deg:.1f} deg RMS even "
            f"with the best gyro bias ({np.linalg.norm(bias):.3f} rad/s): the camera-IMU calibration is wrong; check "
            f"T_imu_cam's direction (T_<imu>_<cam>, the camera's pose in the IMU frame) and axes, and the time offset")


# --- 3-4. velocities, gravity, scale -----------------------------------------------------------


def _align(p_c: np.ndarray, R_c0_b: np.ndarray, t_bc: np.ndarray, deltas, g_nominal: float,
           settings: InitSettings, scale: float | None = None):
    """``(v (N, 3), g (3,), s, |g| before refinement)`` in ``c0`` (module docstring, steps 3-4); with
    ``scale`` the positions' scale is known (a board's) and only velocities and gravity are solved for."""
    n = len(p_c)
    x = _solve_alignment(p_c, R_c0_b, t_bc, deltas, n, None, scale)
    g = x[3 * n:3 * n + 3]
    g_norm0 = float(np.linalg.norm(g))
    if abs(g_norm0 - g_nominal) > settings.max_gravity_error_m_s2 or x[-1] <= 0:
        raise EstimatorError(f"initialisation: the visual-inertial alignment gives gravity {g_norm0:.2f} m/s^2 and "
                             f"scale {x[-1]:.3f}; the window's motion does not fix them (move with more "
                             f"acceleration, or check T_imu_cam and the time offset)")
    g_hat = g / g_norm0
    for _ in range(4):
        B = _tangent_basis(g_hat)
        x = _solve_alignment(p_c, R_c0_b, t_bc, deltas, n, (g_nominal * g_hat, B), scale)
        g = g_nominal * g_hat + B @ x[3 * n:3 * n + 2]
        g_hat = g / np.linalg.norm(g)
    if x[-1] <= 0:
        raise EstimatorError("initialisation: the refined scale is not positive; record more motion")
    return x[:3 * n].reshape(n, 3), g_nominal * g_hat, float(x[-1]), g_norm0


def _tangent_basis(g_hat: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(g_hat[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    b1 = np.cross(g_hat, helper)
    b1 /= np.linalg.norm(b1)
    return np.column_stack([b1, np.cross(g_hat, b1)])


def _solve_alignment(p_c, R_c0_b, t_bc, deltas, n: int, gravity, scale: float | None = None) -> np.ndarray:
    """Least squares in ``[v_0 .. v_n-1, g (3) or w (2), s]``; ``gravity = (g0, B)`` fixes ``g = g0 + B w``,
    and a known ``scale`` is ``s`` (then not solved for, but returned in its place)."""
    n_g = 3 if gravity is None else 2
    A = np.zeros((6 * (n - 1), 3 * n + n_g + 1))
    b = np.zeros(6 * (n - 1))
    for k, pim in enumerate(deltas):
        dt = pim.deltaTij()
        rows = slice(6 * k, 6 * k + 3)
        G_p, G_v = -0.5 * dt * dt * np.eye(3), -dt * np.eye(3)  # the gravity term of each equation
        A[rows, 3 * k:3 * k + 3] = -dt * np.eye(3)
        A[rows, -1] = p_c[k + 1] - p_c[k]
        b[rows] = R_c0_b[k] @ pim.deltaPij() + (R_c0_b[k + 1] - R_c0_b[k]) @ t_bc
        rows_v = slice(6 * k + 3, 6 * k + 6)
        A[rows_v, 3 * k:3 * k + 3] = -np.eye(3)
        A[rows_v, 3 * k + 3:3 * k + 6] = np.eye(3)
        b[rows_v] = R_c0_b[k] @ pim.deltaVij()
        if gravity is None:
            A[rows, 3 * n:3 * n + 3], A[rows_v, 3 * n:3 * n + 3] = G_p, G_v
        else:
            g0, B = gravity
            A[rows, 3 * n:3 * n + 2], A[rows_v, 3 * n:3 * n + 2] = G_p @ B, G_v @ B
            b[rows] -= G_p @ g0
            b[rows_v] -= G_v @ g0
    if scale is None:
        return np.linalg.lstsq(A, b, rcond=None)[0]
    x = np.linalg.lstsq(A[:, :-1], b - A[:, -1] * scale, rcond=None)[0]
    return np.append(x, scale)
