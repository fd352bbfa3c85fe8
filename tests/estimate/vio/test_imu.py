"""The static start: tilt and gyro bias from a still IMU (vibrating or not), and a refusal when it moves."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import EstimatorError
from estimate.vio.imu import ImuNoise, preintegration_params, static_start

RATE_HZ = 200.0


def still_imu(R_world_imu, bias, seconds=3.0, vibration=0.0, seed=0):
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    t = np.arange(n, dtype=np.int64) * int(1e9 / RATE_HZ) + 1_000_000_000
    up_imu = R_world_imu.T @ [0.0, 0.0, 9.81]
    wobble = vibration * np.sin(2 * np.pi * 37.0 * t[:, None] * 1e-9 + np.arange(3))  # a motor's 37 Hz shake
    gyro = bias + 1e-3 * rng.standard_normal((n, 3)) + wobble
    accel = up_imu + 0.02 * rng.standard_normal((n, 3)) + 4 * wobble
    return t, gyro, accel


@pytest.mark.parametrize("vibration", [0.0, 0.08])
def test_tilt_and_gyro_bias_from_a_still_start(vibration):
    R = Rotation.from_euler("xy", [20, -35], degrees=True).as_matrix()
    bias = np.array([0.002, -0.02, 0.08])
    t, gyro, accel = still_imu(R, bias, vibration=vibration)
    start = static_start(t, gyro, accel)
    assert np.allclose(start.gyro_bias_rad_s, bias, atol=1e-3)
    up = start.R_world_imu @ R.T @ [0.0, 0.0, 1.0]  # the true up, through the estimated tilt
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 0.2
    assert start.accel_norm_m_s2 == pytest.approx(9.81, abs=0.02)
    assert start.t_ns < t[0] + 2_000_000_000


def test_a_moving_start_is_refused_with_what_to_do():
    t, gyro, accel = still_imu(np.eye(3), np.zeros(3))
    gyro[:, 2] += 0.5 * np.sin(2 * np.pi * 0.7 * (t - t[0]) * 1e-9)  # a slow turn: not averaged away
    with pytest.raises(EstimatorError, match="does not start still.*hold the rig still"):
        static_start(t, gyro, accel)
    with pytest.raises(EstimatorError, match="needs at least 10"):
        static_start(t[:5], gyro[:5], accel[:5])


def test_preintegration_params_carry_the_noise():
    noise = ImuNoise()
    p = preintegration_params(noise)
    assert np.allclose(p.getGyroscopeCovariance(), noise.gyro_noise_rad_s_sqrt_hz ** 2 * np.eye(3))
    assert np.allclose(p.n_gravity, [0.0, 0.0, -9.81])
