"""How uncertain a board pose is, given the corner noise, and how that carries into camera-camera extrinsics.

A pose error is the 6-vector ``xi = (phi, rho)`` of a perturbed ``T' = (exp(phi) R, t + rho)``: a
rotation vector ``phi`` (rad) and a translation offset ``rho`` (m), both in the pose's *to* frame
(the camera's, for ``T_cam_board``). Its covariance is 6x6 in that order.

- :func:`board_pose_covariance`: the Gauss-Newton covariance of a board pose solved from ``N``
  corners, ``sigma^2 (J^T J)^-1`` with ``J`` the (2N, 6) Jacobian of the projected corners with
  respect to ``xi`` and ``sigma^2 = |r|^2 / (2N - 6)`` from the corners' reprojection residuals
  (Hartley & Zisserman 2004, Sec. 5.2.3; the same estimate OpenCV's ``calibrateCameraExtended``
  reports). The intrinsics are taken as exact.
- :func:`relative_pose_covariance`: first-order propagation through the seed-1 Eq. 2 chain
  ``T_a_b = T_a_board @ inv(T_b_board)`` of two independent poses.
- :func:`mean_pose_sd`: the standard deviation of the mean of ``n`` independent per-view
  ``T_a_b`` (covariance ``sum(Sigma_i) / n^2``), per axis.

Jacobians are central differences of the exact maps (step 1e-6 rad / m): the projection models
are OpenCV's own (``cv2.projectPoints``, ``cv2.fisheye.projectPoints``), so any model it has works
without a hand-derived derivative.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import CalibrationError

__all__ = ["perturb", "pose_error", "board_pose_covariance", "relative_pose_covariance", "mean_pose_sd"]

_STEP = 1e-6


def perturb(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """``T`` moved by the error ``xi = (phi, rho)``: ``R' = exp(phi) R``, ``t' = t + rho``."""
    out = np.array(T, dtype=float)
    out[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix() @ out[:3, :3]
    out[:3, 3] += xi[3:6]
    return out


def pose_error(T_estimate: np.ndarray, T_reference: np.ndarray) -> np.ndarray:
    """The ``xi`` that takes ``T_reference`` to ``T_estimate`` (the inverse of :func:`perturb`)."""
    phi = Rotation.from_matrix(T_estimate[:3, :3] @ T_reference[:3, :3].T).as_rotvec()
    return np.concatenate([phi, T_estimate[:3, 3] - T_reference[:3, 3]])


def _jacobian(f: Callable[[np.ndarray], np.ndarray], n: int) -> np.ndarray:
    columns = []
    for i in range(n):
        step = np.zeros(n)
        step[i] = _STEP
        columns.append((f(step) - f(-step)) / (2 * _STEP))
    return np.stack(columns, axis=1)


def _project(T_cam_board: np.ndarray, object_points: np.ndarray, K: np.ndarray, D: np.ndarray,
             model: str) -> np.ndarray:
    import cv2

    rvec = Rotation.from_matrix(T_cam_board[:3, :3]).as_rotvec()
    tvec = T_cam_board[:3, 3]
    if model == "kannala_brandt":
        p, _ = cv2.fisheye.projectPoints(object_points.reshape(-1, 1, 3), rvec, tvec, K, D[:4])
    else:
        p, _ = cv2.projectPoints(object_points, rvec, tvec, K, D)
    return p.reshape(-1)


def board_pose_covariance(T_cam_board: Any, object_points: Any, image_points: Any, K: Any, D: Any,
                          model: str = "plumb_bob") -> tuple[np.ndarray, float]:
    """``(6x6 covariance of T_cam_board, corner sigma px)`` from the corners it was solved from."""
    T = np.asarray(T_cam_board, dtype=float)
    obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(image_points, dtype=np.float64).reshape(-1)
    K, D = np.asarray(K, dtype=float).reshape(3, 3), np.asarray(D, dtype=float).reshape(-1)
    dof = img.size - 6
    if dof <= 0:
        raise CalibrationError(f"a board pose from {obj.shape[0]} corners has no redundancy: it needs 4 or more")
    residual = _project(T, obj, K, D, model) - img
    sigma2 = float(residual @ residual) / dof
    J = _jacobian(lambda xi: _project(perturb(T, xi), obj, K, D, model), 6)
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise CalibrationError("the board's corners do not fix its pose (they are collinear or at the camera's "
                               "centre): record views with the whole board in the image") from None
    return cov, float(np.sqrt(sigma2))


def relative_pose_covariance(T_a_board: Any, cov_a: Any, T_b_board: Any, cov_b: Any) -> np.ndarray:
    """Covariance of ``T_a_b = T_a_board @ inv(T_b_board)`` (in frame ``a``) for independent poses."""
    A, B = np.asarray(T_a_board, dtype=float), np.asarray(T_b_board, dtype=float)
    T_a_b = A @ np.linalg.inv(B)
    J = _jacobian(lambda x: pose_error(perturb(A, x[:6]) @ np.linalg.inv(perturb(B, x[6:])), T_a_b), 12)
    cov = np.zeros((12, 12))
    cov[:6, :6], cov[6:, 6:] = cov_a, cov_b
    return J @ cov @ J.T


def mean_pose_sd(covariances: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(rotation sd rad (3,), translation sd m (3,))`` of the mean of views with these covariances."""
    covs = np.asarray(covariances, dtype=float).reshape(-1, 6, 6)
    cov = covs.sum(axis=0) / covs.shape[0] ** 2
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return sd[:3], sd[3:]
