"""An IMU rigidly mounted on the head: true rates and specific force, plus white noise and bias walk.

The true signals come from the trajectory's closed-form kinematics: the gyro measures the body
angular velocity in the IMU frame, the accelerometer the specific force
``f = R_world_imu^T (a_world - g_world)`` at the IMU's own position (lever arm included). Noise is
the usual continuous-time model (e.g. Kalibr's IMU noise model, Furgale et al. 2013): white noise
of density ``sigma`` and a bias driven by white noise of density ``sigma_b``; discretised at period
``dt`` as ``sigma / sqrt(dt)`` per sample and a bias step of ``sigma_b * sqrt(dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.frames import check_transform
from drivers.sim.trajectory import Trajectory

GRAVITY_WORLD_M_S2 = np.array([0.0, -9.80665, 0.0])  # world y is up


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities.

    Defaults are the VINS-Mono configuration for the RealSense ZR300's BMI055 IMU
    (``acc_n 0.08``, ``gyr_n 0.004``, ``acc_w 0.00004``, ``gyr_w 2.0e-6``; VINS-Mono
    ``config/realsense/realsense_fisheye_config.yaml``).
    """

    gyro_noise_rad_s_sqrt_hz: float = 0.004
    gyro_bias_walk_rad_s2_sqrt_hz: float = 2.0e-6
    accel_noise_m_s2_sqrt_hz: float = 0.08
    accel_bias_walk_m_s3_sqrt_hz: float = 4.0e-5

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"ImuNoise.{name} must be a finite value >= 0, got {value!r}")


# The RealSense ZR300's Bosch BMI055 as its datasheet gives it (BST-BMI055-DS000, "output noise"):
# accelerometer 150 ug/sqrt(Hz), gyroscope 0.014 deg/s/sqrt(Hz); the bias walks are VINS-Mono's.
# ImuNoise's defaults are VINS-Mono's tuning for the same IMU, inflated 50x (accelerometer) and
# 16x (gyroscope) over these to absorb what its estimator does not model.
BMI055 = ImuNoise(gyro_noise_rad_s_sqrt_hz=float(np.radians(0.014)), gyro_bias_walk_rad_s2_sqrt_hz=2.0e-6,
                  accel_noise_m_s2_sqrt_hz=150e-6 * 9.80665, accel_bias_walk_m_s3_sqrt_hz=4.0e-5)


@dataclass(frozen=True)
class ImuSamples:
    t_s: np.ndarray  # (N,)
    gyro_rad_s: np.ndarray  # (N, 3) measured
    accel_m_s2: np.ndarray  # (N, 3) measured
    gyro_true_rad_s: np.ndarray  # (N, 3)
    accel_true_m_s2: np.ndarray  # (N, 3)
    gyro_bias_rad_s: np.ndarray  # (N, 3)
    accel_bias_m_s2: np.ndarray  # (N, 3)


def true_imu(trajectory: Trajectory, T_head_imu: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gyro, specific force) an ideal IMU at ``T_head_imu`` measures at ``t_s``, each (N, 3).

    The IMU's acceleration is the head's plus the rigid-body terms of its lever arm ``r``:
    ``a_imu = a_head + alpha x r_w + w x (w x r_w)`` (``r_w = R_world_head r``); the angular
    acceleration ``alpha`` comes from a central difference of the closed-form rate (step 1e-4 s,
    error ~1e-8 of the signal for head motion below 10 Hz).
    """
    T_head_imu = check_transform(T_head_imu, "T_head_imu")
    t_s = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    R_head_imu = Rotation.from_matrix(T_head_imu[:3, :3])
    lever_head = T_head_imu[:3, 3]
    R_world_head = trajectory.rotation_world_head(t_s)
    w_head = trajectory.angular_velocity_head(t_s)
    h = 1e-4
    alpha_head = (trajectory.angular_velocity_head(t_s + h) - trajectory.angular_velocity_head(t_s - h)) / (2 * h)
    # rigid-body acceleration of the lever arm point, in the head frame, then in world
    lever_acc_head = np.cross(alpha_head, lever_head) + np.cross(w_head, np.cross(w_head, lever_head))
    a_imu_world = trajectory.position_world(t_s, 2) + R_world_head.apply(lever_acc_head)
    R_world_imu = R_world_head * R_head_imu
    specific_force = R_world_imu.inv().apply(a_imu_world - GRAVITY_WORLD_M_S2)
    gyro = R_head_imu.inv().apply(w_head)
    return gyro, specific_force


def simulate_imu(trajectory: Trajectory, T_head_imu: np.ndarray, t_s: np.ndarray, noise: ImuNoise,
                 rng: np.random.Generator, *, rate_hz: float | None = None, initial_gyro_bias=(0.0, 0.0, 0.0),
                 initial_accel_bias=(0.0, 0.0, 0.0)) -> ImuSamples:
    """Measured IMU samples at increasing times ``t_s``.

    The sample period comes from ``rate_hz`` when given (needed for a single sample), else from
    the spacing of ``t_s`` (which may be non-uniform).
    """
    t_s = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    if t_s.ndim != 1 or len(t_s) < (1 if rate_hz else 2) or np.any(np.diff(t_s) <= 0):
        raise ConfigError("IMU sample times must be a 1-D increasing array (of at least 2 times without rate_hz)")
    gyro_true, accel_true = true_imu(trajectory, T_head_imu, t_s)
    if rate_hz:
        dt = np.full((len(t_s), 1), 1.0 / rate_hz)
    else:
        dt = np.diff(t_s, prepend=t_s[0] - (t_s[1] - t_s[0]))[:, None]
    gyro_bias = np.asarray(initial_gyro_bias, dtype=np.float64) + np.cumsum(
        noise.gyro_bias_walk_rad_s2_sqrt_hz * np.sqrt(dt) * rng.standard_normal(gyro_true.shape), axis=0)
    accel_bias = np.asarray(initial_accel_bias, dtype=np.float64) + np.cumsum(
        noise.accel_bias_walk_m_s3_sqrt_hz * np.sqrt(dt) * rng.standard_normal(accel_true.shape), axis=0)
    gyro = gyro_true + gyro_bias + noise.gyro_noise_rad_s_sqrt_hz / np.sqrt(dt) * rng.standard_normal(gyro_true.shape)
    accel = accel_true + accel_bias + noise.accel_noise_m_s2_sqrt_hz / np.sqrt(dt) * rng.standard_normal(accel_true.shape)
    return ImuSamples(t_s, gyro, accel, gyro_true, accel_true, gyro_bias, accel_bias)
