"""IMU noise, GTSAM's combined preintegration parameters, and the static start that anchors the estimate.

World frame: gravity along ``-z`` (GTSAM's ``MakeSharedU``), yaw set by the start (VIO cannot
observe it), origin at the IMU's first position. The anchoring to the room (the Kinect's frame,
through the chessboard seen at the start) is applied to these poses afterwards.

Static start: while the rig rests, the accelerometer measures ``R_imu_world (0, 0, +g)`` plus its
bias and noise, and the gyro measures its bias: the mean specific force gives the IMU's tilt
(``R_world_imu`` rotates it onto ``+z``) and the mean rate the gyro bias (OpenVINS's static
initialiser does the same). A window is still when its means over ``chunk_s`` pieces (a rig's
vibration averages out within one: EuRoC's hovering-ready MAV shakes its gyro by 0.08 rad/s sample
to sample, its 0.1 s means by 0.005) scatter less than ``max_gyro_sd_rad_s`` and, for the specific
force's norm, ``max_accel_sd_m_s2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError, EstimatorError

__all__ = ["ImuNoise", "IMU_PRESETS", "imu_noise", "StaticStart", "preintegration_params", "static_start"]


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities; defaults: EuRoC's ADIS16448 (its ``imu0/sensor.yaml``)."""

    gyro_noise_rad_s_sqrt_hz: float = 1.6968e-4
    gyro_bias_walk_rad_s2_sqrt_hz: float = 1.9393e-5
    accel_noise_m_s2_sqrt_hz: float = 2.0e-3
    accel_bias_walk_m_s3_sqrt_hz: float = 3.0e-3
    gravity_m_s2: float = 9.81


MIN_GYRO_WALK, MIN_ACCEL_WALK = 1e-5, 1e-3  # rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz)


def preintegration_params(noise: ImuNoise):
    """``gtsam.PreintegrationCombinedParams`` for ``noise`` (z-up world)."""
    import gtsam

    p = gtsam.PreintegrationCombinedParams.MakeSharedU(noise.gravity_m_s2)
    eye = np.eye(3)
    p.setGyroscopeCovariance(noise.gyro_noise_rad_s_sqrt_hz ** 2 * eye)
    p.setAccelerometerCovariance(noise.accel_noise_m_s2_sqrt_hz ** 2 * eye)
    p.setIntegrationCovariance(1e-8 * eye)  # the integration's own (Euler) error, as GTSAM's examples set it
    # the biases' walk, floored: a datasheet's few 1e-6 make the bias blocks of a keyframe's information
    # some 1e12 times stiffer than the rest, which GTSAM's Cholesky then calls indeterminate
    p.setBiasOmegaCovariance(max(noise.gyro_bias_walk_rad_s2_sqrt_hz, MIN_GYRO_WALK) ** 2 * eye)
    p.setBiasAccCovariance(max(noise.accel_bias_walk_m_s3_sqrt_hz, MIN_ACCEL_WALK) ** 2 * eye)
    return p


#: Noise densities by IMU: EuRoC's ADIS16448 (its imu0/sensor.yaml); the RealSense ZR300's BMI055 at twice
#: its datasheet's densities (150 ug/sqrt(Hz), 0.014 deg/s/sqrt(Hz): the usual margin for what a datasheet
#: leaves out, mounting vibration and temperature), with VINS-Mono's bias walks; and the same IMU as
#: VINS-Mono configures it (config/realsense/realsense_fisheye_config.yaml, 16-50x the datasheet's).
IMU_PRESETS: dict[str, ImuNoise] = {
    "adis16448": ImuNoise(),
    "zr300": ImuNoise(2 * float(np.radians(0.014)), 2.0e-6, 2 * 150e-6 * 9.80665, 4.0e-5, 9.80665),
    "zr300-vins-mono": ImuNoise(0.004, 2.0e-6, 0.08, 4.0e-5, 9.80665),
}


def imu_noise(preset: str) -> ImuNoise:
    if preset not in IMU_PRESETS:
        raise ConfigError(f"IMU {preset!r}: the VIO knows the noise of {', '.join(sorted(IMU_PRESETS))}")
    return IMU_PRESETS[preset]


@dataclass(frozen=True)
class StaticStart:
    t_ns: int  # the end of the still window: the estimate starts here
    R_world_imu: np.ndarray  # (3, 3), yaw zero
    gyro_bias_rad_s: np.ndarray  # (3,)
    accel_norm_m_s2: float  # the mean specific force's norm (gravity plus the accelerometer's bias along it)
    samples: int


def static_start(t_ns, gyro_rad_s, accel_m_s2, *, window_s: float = 2.0, chunk_s: float = 0.1,
                 max_gyro_sd_rad_s: float = 0.01, max_accel_sd_m_s2: float = 0.1) -> StaticStart:
    """The still start of a recording (module docstring); refuses a recording that starts moving."""
    t = np.asarray(t_ns, np.int64)
    k = t < t[0] + int(window_s * 1e9)
    chunks = ((t[k] - t[0]) // int(chunk_s * 1e9)).astype(np.int64)
    if k.sum() < 10 or len(np.unique(chunks)) < 5:
        raise EstimatorError(f"static start: {int(k.sum())} IMU samples in the first {window_s} s; the IMU stream "
                             f"needs at least 10, over 5 or more {chunk_s} s pieces")
    gyro, accel = np.asarray(gyro_rad_s, float)[k], np.asarray(accel_m_s2, float)[k]
    pieces = [chunks == c for c in np.unique(chunks)]
    gyro_means = np.array([gyro[p].mean(axis=0) for p in pieces])
    norm_means = np.array([np.linalg.norm(accel[p], axis=1).mean() for p in pieces])
    gyro_sd, accel_sd = float(gyro_means.std(axis=0).max()), float(norm_means.std())
    if gyro_sd > max_gyro_sd_rad_s or accel_sd > max_accel_sd_m_s2:
        raise EstimatorError(f"the recording does not start still (over its first {window_s} s the {chunk_s} s means "
                             f"of the rates scatter {gyro_sd:.4f} rad/s and of the specific force {accel_sd:.3f} "
                             f"m/s^2, above {max_gyro_sd_rad_s} and {max_accel_sd_m_s2}): hold the rig still for "
                             f"{window_s:g} s before moving")
    up_imu = accel.mean(axis=0)
    R, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up_imu / np.linalg.norm(up_imu)])
    return StaticStart(int(t[k][-1]), R.as_matrix(), gyro.mean(axis=0), float(np.linalg.norm(up_imu)), int(k.sum()))
