"""Trajectory error against ground truth: absolute trajectory error after a rigid (or similarity) alignment.

The ATE of Sturm et al. 2012 (TUM RGB-D benchmark) as evo computes it: the estimate's positions are
aligned to the ground truth's at the same times by the least-squares rigid transform (Umeyama
1991; with ``with_scale`` also a scale), and the error is the RMS of the aligned positions'
distances. Ground truth is interpolated linearly to the estimate's times; estimate times outside
the ground truth's span are dropped.

The alignment is evo's own (``evo.core.geometry.umeyama_alignment``), the one
``estimate.trajectory_eval`` (full poses, APE and RPE, ``gazerig evaluate``) uses, so both give
one figure for one input. This module stays for positions-only callers (the VIO tests and the
EuRoC benchmark): arrays in, no trajectory objects, ground truth interpolated rather than
associated by nearest stamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from evo.core.geometry import GeometryException, umeyama_alignment

from acquire.errors import EstimatorError

__all__ = ["Alignment", "umeyama", "TrajectoryError", "absolute_trajectory_error", "pose_errors"]


@dataclass(frozen=True)
class Alignment:
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points, float) @ self.R.T + self.t


def umeyama(source: np.ndarray, target: np.ndarray, *, with_scale: bool = False) -> Alignment:
    """The ``(R, t, s)`` minimising ``sum |target_i - (s R source_i + t)|^2`` (Umeyama 1991, Eqs. 40-42),
    computed by evo; points collinear or all alike leave the rotation undetermined and raise."""
    src, dst = np.asarray(source, float), np.asarray(target, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise EstimatorError(f"alignment needs two (N >= 3, 3) point sets, got {src.shape} and {dst.shape}")
    try:
        R, t, scale = umeyama_alignment(src.T, dst.T, with_scale)
    except GeometryException as exc:
        raise EstimatorError(f"alignment of {len(src)} points failed: {exc} "
                             f"(they are collinear or all alike)") from None
    return Alignment(np.asarray(R, float), np.asarray(t, float), float(scale))


@dataclass(frozen=True)
class TrajectoryError:
    t_ns: np.ndarray  # (N,) the compared times
    errors_m: np.ndarray  # (N,) aligned position errors
    alignment: Alignment

    @property
    def rmse_m(self) -> float:
        return float(np.sqrt(np.mean(self.errors_m ** 2)))

    @property
    def mean_m(self) -> float:
        return float(self.errors_m.mean())

    @property
    def max_m(self) -> float:
        return float(self.errors_m.max())


def absolute_trajectory_error(t_est_ns, p_est, t_gt_ns, p_gt, *, with_scale: bool = False) -> TrajectoryError:
    """ATE of positions ``p_est`` (N, 3) at ``t_est_ns`` against ``p_gt`` at ``t_gt_ns`` (module docstring)."""
    t_est, t_gt = np.asarray(t_est_ns, np.int64), np.asarray(t_gt_ns, np.int64)
    p_est, p_gt = np.asarray(p_est, float), np.asarray(p_gt, float)
    keep = (t_est >= t_gt[0]) & (t_est <= t_gt[-1])
    if keep.sum() < 3:
        raise EstimatorError(f"{int(keep.sum())} estimate times fall inside the ground truth's span; need 3")
    rel = (t_gt - t_gt[0]).astype(float)
    at = (t_est[keep] - t_gt[0]).astype(float)
    gt = np.column_stack([np.interp(at, rel, p_gt[:, i]) for i in range(3)])
    alignment = umeyama(p_est[keep], gt, with_scale=with_scale)
    errors = np.linalg.norm(alignment.apply(p_est[keep]) - gt, axis=1)
    return TrajectoryError(t_est[keep], errors, alignment)


def pose_errors(t_est_ns, T_est, t_ref_ns, T_ref) -> tuple[np.ndarray, np.ndarray]:
    """Per estimated pose (``T_est`` (N, 4, 4) at ``t_est_ns``), with no alignment: its position error (m) and
    rotation angle error (deg) against the reference (``T_ref`` (M, 4, 4) at ``t_ref_ns``, increasing)
    interpolated to its time, slerp and linear (held at the reference's ends): how far an estimate
    anchored in the reference's frame is off. (The nearest reference pose instead would add up to half
    its period of motion: 0.1 deg at a head's 25 deg/s and a 100 Hz reference.)"""
    from scipy.spatial.transform import Rotation, Slerp

    t_est, t_ref = np.asarray(t_est_ns, np.int64), np.asarray(t_ref_ns, np.int64)
    T_est, T_ref = np.asarray(T_est, float).reshape(-1, 4, 4), np.asarray(T_ref, float).reshape(-1, 4, 4)
    # seconds from the reference's start: float64 keeps nanoseconds over days
    s_ref, s_est = (t_ref - t_ref[0]) * 1e-9, np.clip(t_est - t_ref[0], 0, t_ref[-1] - t_ref[0]) * 1e-9
    if len(t_ref) == 1:
        R_true, p_true = Rotation.from_matrix(np.repeat(T_ref[:, :3, :3], len(t_est), axis=0)), T_ref[[0] * len(t_est), :3, 3]
    else:
        R_true = Slerp(s_ref, Rotation.from_matrix(T_ref[:, :3, :3]))(s_est)
        p_true = np.stack([np.interp(s_est, s_ref, T_ref[:, :3, 3][:, i]) for i in range(3)], axis=1)
    position_m = np.linalg.norm(T_est[:, :3, 3] - p_true, axis=1)
    R_error = R_true.inv() * Rotation.from_matrix(T_est[:, :3, :3])
    return position_m, np.degrees(R_error.magnitude())
