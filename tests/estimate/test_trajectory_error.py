"""ATE after Umeyama alignment: exact recovery of a known transform, and the error of a perturbed trajectory."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import EstimatorError
from estimate.trajectory_error import absolute_trajectory_error, umeyama


def test_umeyama_recovers_a_rigid_and_a_similarity_transform():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3))
    R, t = Rotation.random(random_state=rng).as_matrix(), np.array([1.0, -2.0, 0.5])
    rigid = umeyama(points, points @ R.T + t)
    assert np.allclose(rigid.R, R) and np.allclose(rigid.t, t) and rigid.scale == 1.0
    similar = umeyama(points, 2.5 * points @ R.T + t, with_scale=True)
    assert similar.scale == pytest.approx(2.5) and np.allclose(similar.R, R) and np.allclose(similar.t, t)


def test_ate_of_a_moved_noisy_copy_is_its_noise():
    rng = np.random.default_rng(1)
    t_gt = np.arange(0, 10_000_000_000, 50_000_000, dtype=np.int64)
    p_gt = np.column_stack([np.sin(t_gt * 1e-9), np.cos(t_gt * 1e-9), 0.1 * t_gt * 1e-9])
    noise = 0.01 * rng.standard_normal(p_gt.shape)
    R = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    p_est = (p_gt + noise) @ R.T + [3.0, 1.0, 0.0]
    ate = absolute_trajectory_error(t_gt, p_est, t_gt, p_gt)
    # the alignment absorbs a little of the noise: the RMSE is just under its 3D RMS
    assert ate.rmse_m == pytest.approx(np.sqrt(3) * 0.01, rel=0.1)
    assert np.allclose(ate.alignment.R, R.T, atol=1e-2)
    later = absolute_trajectory_error(t_gt[::3] + 60_000_000, p_est[::3], t_gt, p_gt)  # interpolated ground truth
    assert later.rmse_m < 0.05 and len(later.t_ns) == len(t_gt[::3]) - 1  # the last one falls past the truth


def test_too_few_common_times_raise():
    t = np.arange(3, dtype=np.int64)
    with pytest.raises(EstimatorError, match="inside the ground truth's span"):
        absolute_trajectory_error(t + 100, np.zeros((3, 3)), t, np.zeros((3, 3)))


def test_pose_errors_compare_each_pose_with_the_reference_at_its_time_without_alignment():
    from scipy.spatial.transform import Rotation

    from estimate.trajectory_error import pose_errors

    t_ref = np.arange(0, 1_000_000_000, 10_000_000)
    T_ref = np.tile(np.eye(4), (len(t_ref), 1, 1))
    T_ref[:, 0, 3] = t_ref * 1e-9  # 1 m/s along x ...
    T_ref[:, :3, :3] = Rotation.from_euler("z", t_ref[:, None] * 1e-9 * 10.0, degrees=True).as_matrix()  # ... turning 10 deg/s
    t_est = np.array([104_000_000, 506_000_000, 2_000_000_000])  # between reference poses; the last after them
    T_est = np.tile(np.eye(4), (3, 1, 1))
    T_est[:, :3, 3] = [[0.104, 0.02, 0.0], [0.506, 0.0, 0.0], [0.99, 0.0, 0.0]]
    T_est[:, :3, :3] = Rotation.from_euler("z", [[1.04], [5.06 + 2.0], [9.9]], degrees=True).as_matrix()
    position_m, angle_deg = pose_errors(t_est, T_est, t_ref, T_ref)
    np.testing.assert_allclose(position_m, [0.02, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(angle_deg, [0.0, 2.0, 0.0], atol=1e-6)
