"""VINS-Mono's initialisation on a simulated moving rig: the gravity direction, velocity, scale and gyro bias it finds.

The rig (drivers.sim: a head trajectory swaying and turning, ``simulate_imu`` with the ZR300's
BMI055 noise and a gyro bias, world y up) carries a camera looking ahead at 200 landmarks 2-6 m away; features
are their normalised projections with 0.5 px of noise at a 450 px focal length. No truth goes in.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import EstimatorError
from acquire.frames import make_transform
from drivers.sim.imu import BMI055, simulate_imu
from drivers.sim.trajectory import HeadTrajectory, Sinusoids
from estimate.vio.imu import IMU_PRESETS
from estimate.vio.initialization import initialize, initialize_from_board
from estimate.vio.inputs import FeatureFrame

FOCAL_PX = 450.0
# the camera looks along the head's z, OpenCV axes (x right = head -x, y down = head -y), 5 cm ahead of the IMU
T_HEAD_IMU = np.eye(4)
T_IMU_CAM = make_transform(np.diag([-1.0, -1.0, 1.0]), [0.0, 0.02, 0.05])
BIAS = np.array([0.004, -0.006, 0.003])
SIM_NOISE = BMI055  # the ZR300's IMU as its datasheet gives it
NOISE = IMU_PRESETS["zr300"]  # the estimator's: twice that, with the simulated lab's gravity


def moving_rig(seed=0, amplitude_m=0.15):
    rng = np.random.default_rng(seed)
    trajectory = HeadTrajectory(np.array([0.0, 1.6, 0.0]), np.array([0.3, 0.1, 0.0]),
                                position=Sinusoids(amplitude_m * np.array([[1.0, 0.3, 0.5], [0.2, 0.5, -0.4]]),
                                                   [0.7, 1.1], [0.0, 1.0]),
                                angles=Sinusoids(np.radians([[12.0, 0, 0], [0, 8.0, 0], [0, 0, 5.0]]),
                                                 [0.5, 0.8, 1.3], [0.0, 0.5, 1.0]))
    t_imu = np.arange(0.0, 2.5, 1 / 200.0)
    imu = simulate_imu(trajectory, T_HEAD_IMU, t_imu, SIM_NOISE, rng, rate_hz=200.0, initial_gyro_bias=BIAS)
    landmarks = np.column_stack([rng.uniform(-3, 3, 200), rng.uniform(-1, 3, 200), rng.uniform(2, 6, 200)])
    frames = []
    for k, t in enumerate(np.arange(0.0, 2.5, 0.15)):
        T_world_cam = trajectory.transforms_world_head(np.array([t]))[0] @ T_HEAD_IMU @ T_IMU_CAM
        p_cam = (landmarks - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
        seen = (p_cam[:, 2] > 0.5) & (np.abs(p_cam[:, 0] / p_cam[:, 2]) < 0.7) & (np.abs(p_cam[:, 1] / p_cam[:, 2]) < 0.5)
        xy = p_cam[seen, :2] / p_cam[seen, 2:] + rng.normal(0, 0.5 / FOCAL_PX, (int(seen.sum()), 2))
        frames.append(FeatureFrame(int(round(t * 1e9)), np.flatnonzero(seen).astype(np.int64), xy))
    return trajectory, (np.round(t_imu * 1e9).astype(np.int64), imu.gyro_rad_s, imu.accel_m_s2), frames


def test_gravity_velocity_scale_and_gyro_bias_from_a_moving_window():
    trajectory, (t, gyro, accel), frames = moving_rig()
    init = initialize(frames[:12], t, gyro, accel, T_IMU_CAM, FOCAL_PX, noise=NOISE)
    # the visual rotations' error (0.5 px at 450 px over 1.65 s) dominates the gyro's: ~2.3 mrad/s at most here
    assert np.allclose(init.gyro_bias_rad_s, BIAS, atol=0.003)
    times = init.t_ns * 1e-9
    R_world_head = trajectory.rotation_world_head(times).as_matrix()
    up_true = np.einsum("nji,j->ni", R_world_head, [0.0, 1.0, 0.0])  # the sim's up in the IMU frame
    up_found = np.einsum("nji,j->ni", init.T_world_imu[:, :3, :3], [0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip((up_true * up_found).sum(axis=1), -1, 1))).max() < 1.0
    speed_true = np.linalg.norm(trajectory.position_world(times, 1), axis=1)
    speed_found = np.linalg.norm(init.velocity_world_m_s, axis=1)
    assert np.abs(speed_found - speed_true).max() < 0.03
    travelled_true = np.linalg.norm(trajectory.position_world(times[-1:])[0] - trajectory.position_world(times[:1])[0])
    travelled = np.linalg.norm(init.T_world_imu[-1, :3, 3] - init.T_world_imu[0, :3, 3])
    # the scale from 1.65 s of swaying: within 2 % (0.x % here), which the back end then refines
    assert travelled == pytest.approx(travelled_true, rel=0.02)
    assert init.gravity_norm_before_refinement_m_s2 == pytest.approx(9.81, abs=0.2)


def test_a_window_without_parallax_or_tracks_says_what_is_missing():
    _, (t, gyro, accel), frames = moving_rig()
    still = [FeatureFrame(f.t_ns, frames[0].ids, frames[0].xy_norm) for f in frames[:12]]
    with pytest.raises(EstimatorError, match="parallax"):
        initialize(still, t, gyro, accel, T_IMU_CAM, FOCAL_PX, noise=NOISE)
    few = [FeatureFrame(f.t_ns, f.ids[:5], f.xy_norm[:5]) for f in frames[:12]]
    with pytest.raises(EstimatorError, match="share"):
        initialize(few, t, gyro, accel, T_IMU_CAM, FOCAL_PX, noise=NOISE)
    with pytest.raises(EstimatorError, match="at least 4 keyframes"):
        initialize(frames[:2], t, gyro, accel, T_IMU_CAM, FOCAL_PX, noise=NOISE)


def test_a_board_start_fixes_the_scale_and_ties_the_world_to_the_board():
    """A rig that only sways by 2 cm while its camera sees a board (PnP poses with 1 mm and 0.05 deg of noise):
    the scale is the board's, so gravity, velocities and the board's place in the world come out regardless."""
    trajectory, (t, gyro, accel), _ = moving_rig(amplitude_m=0.02)
    rng = np.random.default_rng(3)
    T_sim_board = make_transform(np.diag([-1.0, -1.0, 1.0]), [0.2, 1.5, 1.5])  # facing the rig, 1.5 m ahead
    t_frames = np.arange(0.0, 1.5, 1 / 30.0)
    T_sim_imu = trajectory.transforms_world_head(t_frames) @ T_HEAD_IMU
    T_board_cam = np.linalg.inv(T_sim_board) @ T_sim_imu @ T_IMU_CAM
    for T in T_board_cam:  # the PnP's errors
        T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)).as_matrix()
        T[:3, 3] += rng.normal(0, 0.001, 3)
    init = initialize_from_board(np.round(t_frames * 1e9).astype(np.int64), T_board_cam, t, gyro, accel, T_IMU_CAM,
                                 noise=NOISE)
    assert init.scale == 1.0 and init.T_world_board is not None
    # 45 board poses with 0.05 deg errors each, 33 ms apart: 3.2 mrad/s at most here (the back end refines it)
    assert np.allclose(init.gyro_bias_rad_s, BIAS, atol=0.004)
    # the found world is the simulated one up to a rotation about gravity: its board ties them together
    T_world_sim = init.T_world_board @ np.linalg.inv(T_sim_board)
    up_sim_in_world = T_world_sim[:3, :3] @ [0.0, 1.0, 0.0]
    assert np.degrees(np.arccos(up_sim_in_world[2])) < 0.5  # gravity within half a degree
    T_expected = T_world_sim @ T_sim_imu
    position_error_m = np.linalg.norm(init.T_world_imu[:, :3, 3] - T_expected[:, :3, 3], axis=1)
    assert position_error_m.max() < 0.005
    speed_true = trajectory.position_world(t_frames, 1) @ T_world_sim[:3, :3].T
    assert np.abs(init.velocity_world_m_s - speed_true).max() < 0.03


def test_the_back_end_keeps_the_board_as_a_variable_its_views_pin():
    """The board start hands the back end a board 1 deg and 3 cm off (its gravity from a second of views):
    the views, one BetweenFactorPose3 per keyframe, bring the board back to within their own noise, and
    the board stays in the solver (never marginalised) however long the window."""
    from estimate.vio.backend import BackendSettings, VioBackend

    trajectory, (t_imu, gyro, accel), frames = moving_rig(amplitude_m=0.02)
    rng = np.random.default_rng(5)
    T_world_sim = make_transform(Rotation.from_euler("x", 90, degrees=True).as_matrix(), [0.0, 0.0, 0.0])  # y up -> z up
    T_world_board = T_world_sim @ make_transform(np.diag([-1.0, -1.0, 1.0]), [0.2, 1.5, 1.5])
    times_s = np.array([f.t_ns for f in frames]) * 1e-9
    T_world_imu = T_world_sim @ trajectory.transforms_world_head(times_s) @ T_HEAD_IMU
    views = []
    for frame, T in zip(frames, T_world_imu):
        T_cam_board = np.linalg.inv(T @ T_IMU_CAM) @ T_world_board
        T_cam_board[:3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)).as_matrix() @ T_cam_board[:3, :3]
        T_cam_board[:3, 3] += rng.normal(0, 0.001, 3)
        views.append((frame.t_ns, T_cam_board, np.diag(np.r_[np.full(3, np.radians(0.05) ** 2), np.full(3, 1e-6)])))
    backend = VioBackend(T_IMU_CAM, FOCAL_PX, noise=NOISE, settings=BackendSettings(window_s=0.5))
    with pytest.raises(EstimatorError, match="after start"):
        backend.add_board(T_world_board, views)
    velocity = T_world_sim[:3, :3] @ trajectory.position_world(times_s[:1], 1)[0]
    backend.start(frames[0].t_ns, T_world_imu[0, :3, :3], BIAS, position_m=T_world_imu[0, :3, 3], velocity_m_s=velocity)
    with pytest.raises(EstimatorError, match="first keyframe"):
        backend.add_board(T_world_board, views[1:])
    T_off = T_world_board @ make_transform(Rotation.from_euler("y", 1.0, degrees=True).as_matrix(), [0.03, 0.0, 0.0])
    backend.add_board(T_off, views)
    for sample in zip(t_imu, gyro, accel):
        backend.add_imu(*sample)
    states = [backend.add_frame(frame) for frame in frames[1:]]
    error = np.linalg.inv(T_world_board) @ backend.T_world_board
    # each view 0.05 deg and 1 mm off (1.3 mm more at the board's 1.5 m through its rotation): 0.04 deg, 1.1 mm here
    assert np.degrees(Rotation.from_matrix(error[:3, :3]).magnitude()) < 0.07 and np.linalg.norm(error[:3, 3]) < 0.002
    position_error_m = [np.linalg.norm(s.T_world_imu[:3, 3] - T[:3, 3]) for s, T in zip(states, T_world_imu[1:])]
    assert max(position_error_m) < 0.005
    assert backend.keyframes_in_solver < len(frames)  # the window marginalised keyframes, not the board
