"""The corner-noise covariances of calibrate.pose_uncertainty against Monte Carlo runs of what they model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import CalibrationError
from acquire.frames import make_transform
from calibrate.pose_uncertainty import (board_pose_covariance, mean_pose_sd, perturb, pose_error,
                                        relative_pose_covariance)

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
D = {"plumb_bob": np.array([-0.2, 0.05, 0.001, -0.001, 0.0]), "kannala_brandt": np.array([0.05, -0.01, 0.002, 0.0])}
BOARD = np.array([[j * 0.03, i * 0.03, 0.0] for i in range(6) for j in range(9)])


def random_pose(rng) -> np.ndarray:
    return make_transform(Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3))


def test_pose_error_inverts_perturb():
    rng = np.random.default_rng(1)
    T, xi = random_pose(rng), rng.normal(scale=0.1, size=6)
    assert np.allclose(pose_error(perturb(T, xi), T), xi)


def test_the_chain_covariance_matches_monte_carlo():
    rng = np.random.default_rng(2)
    A, B = random_pose(rng), random_pose(rng)
    La, Lb = rng.normal(scale=0.01, size=(6, 6)), rng.normal(scale=0.01, size=(6, 6))
    cov_a, cov_b = La @ La.T, Lb @ Lb.T
    predicted = relative_pose_covariance(A, cov_a, B, cov_b)
    T_a_b = A @ np.linalg.inv(B)
    errors = np.array([pose_error(perturb(A, La @ rng.standard_normal(6)) @ np.linalg.inv(
        perturb(B, Lb @ rng.standard_normal(6))), T_a_b) for _ in range(4000)])
    sampled = np.cov(errors.T)
    assert np.abs(sampled - predicted).max() < 0.1 * np.abs(predicted).max()


def _project(model, T):
    rvec, tvec = Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]
    if model == "kannala_brandt":
        return cv2.fisheye.projectPoints(BOARD.reshape(-1, 1, 3), rvec, tvec, K, D[model])[0].reshape(-1, 2)
    return cv2.projectPoints(BOARD, rvec, tvec, K, D[model])[0].reshape(-1, 2)


def _solve(model, image_points):
    img = image_points.reshape(-1, 1, 2)
    if model == "kannala_brandt":
        img, Kp, Dp = cv2.fisheye.undistortPoints(img, K, D[model]), np.eye(3), np.zeros(5)
    else:
        Kp, Dp = K, D[model]
    _, rvec, tvec = cv2.solvePnP(BOARD, img, Kp, Dp, flags=cv2.SOLVEPNP_ITERATIVE)
    return make_transform(Rotation.from_rotvec(rvec.ravel()).as_matrix(), tvec.ravel())


@pytest.mark.parametrize("model", ["plumb_bob", "kannala_brandt"])
def test_the_board_pose_covariance_matches_noisy_corners(model):
    rng = np.random.default_rng(3)
    T_true = make_transform(Rotation.from_euler("xy", [20, -15], degrees=True).as_matrix(), [-0.1, -0.05, 0.7])
    clean, sigma_px = _project(model, T_true), 0.3
    noisy = clean + rng.normal(scale=sigma_px, size=clean.shape)
    T_one = _solve(model, noisy)
    predicted, sigma_est = board_pose_covariance(T_one, BOARD, noisy, K, D[model], model)
    assert sigma_est == pytest.approx(sigma_px, rel=0.2)  # 108 residuals, 102 degrees of freedom
    errors = np.array([pose_error(_solve(model, clean + rng.normal(scale=sigma_px, size=clean.shape)), T_true)
                       for _ in range(400)])
    # per axis the sampled sd is within ~7% of the truth (400 samples), the prediction carries sigma_est's ~7%
    ratio = errors.std(axis=0) / np.sqrt(np.diag(predicted)) * (sigma_est / sigma_px)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


def test_too_few_corners_and_the_mean_of_views():
    with pytest.raises(CalibrationError, match="4 or more"):
        board_pose_covariance(np.eye(4), BOARD[:3], np.zeros((3, 2)), K, np.zeros(5))
    cov = np.diag([1e-6, 4e-6, 9e-6, 1e-4, 4e-4, 9e-4])
    rot, trans = mean_pose_sd([cov] * 4)
    assert np.allclose(rot, np.array([1e-3, 2e-3, 3e-3]) / 2) and np.allclose(trans, np.array([1e-2, 2e-2, 3e-2]) / 2)
