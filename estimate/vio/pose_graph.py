"""The loop closure's pose graph: keyframe poses tied by the odometry and by loops, in four degrees of freedom.

A visual-inertial odometry observes its roll and pitch (gravity), so they do not drift; its yaw
and position do. VINS-Mono therefore corrects loops in a 4-DoF pose graph (Qin, Li, Shen,
"VINS-Mono", IEEE T-RO 34(4), 2018, Sec. VIII-B): each node is a keyframe's pose, each edge a
relative pose (consecutive nodes: the odometry's; a loop: the relocalisation's), and only yaw and
position move. Here the nodes are ``gtsam.Pose3`` in an ISAM2 solver, with

- ``BetweenFactorPose3`` from each node to the next, measured ``inv(T_odom_i) @ T_odom_j`` with
  ``odometry_sd`` (the odometry's drift over one edge);
- ``AttitudeFactorPose3`` on every node, holding its up direction to the odometry's
  (``attitude_sd_rad``): the two degrees of freedom VINS-Mono fixes, held here by a tight factor;
- a prior on the first node at its odometry pose (the world stays the odometry's, hence the
  board's and the room's when the VIO started on the board);
- per loop a ``BetweenFactorPose3`` with ``loop_sd`` inside a Huber loss (a wrong loop that passed
  the checks pulls with a bounded force).

The correction the graph gives, ``T_world_odom`` (:meth:`PoseGraph.correction`), maps the
odometry's newest pose into the corrected world: a rotation about the world's vertical (the world
has gravity along ``-z``) and a translation, so ``T_world_imu = T_world_odom @ T_odom_imu``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PoseGraphSettings", "PoseGraph", "yaw_only"]

UP = np.array([0.0, 0.0, 1.0])  # the world's vertical: gravity is along -z


@dataclass(frozen=True)
class PoseGraphSettings:
    odometry_rotation_sd_rad: float = 1e-3  # per edge between consecutive nodes (0.3 s of odometry)
    odometry_translation_sd_m: float = 5e-3
    # a relocalisation's PnP against the window's triangulated points: on the simulated sessions
    # (0.17-0.19 deg, 1.9-2.5 cm in the room) half these sigmas made the corrected poses worse
    # than the odometry (0.33 deg, 2.2 cm against 0.16 deg, 1.6 cm on seed 0)
    loop_rotation_sd_rad: float = 5e-3
    loop_translation_sd_m: float = 0.02
    loop_huber_k: float = 3.0  # Huber's threshold, in standard deviations
    attitude_sd_rad: float = 1e-3
    prior_sd: float = 1e-4  # the first node's, in rad and m: the world stays the odometry's
    extra_iterations: int = 2  # solver updates after a loop's


def yaw_only(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation reduced to the part about the world's vertical (its translation kept)."""
    yaw = np.arctan2(T[1, 0] - T[0, 1], T[0, 0] + T[1, 1])  # the z-rotation nearest R
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:3, 3] = T[:3, 3]
    return out


class PoseGraph:
    """Add each node's odometry pose (:meth:`add_node`) in time order and loops between nodes (:meth:`add_loop`)."""

    def __init__(self, settings: PoseGraphSettings = PoseGraphSettings()) -> None:
        import gtsam

        self._gtsam, self.settings = gtsam, settings
        s = settings
        sigmas = np.r_[[s.odometry_rotation_sd_rad] * 3, [s.odometry_translation_sd_m] * 3]
        self._odometry_noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
        loop_sigmas = np.r_[[s.loop_rotation_sd_rad] * 3, [s.loop_translation_sd_m] * 3]
        self._loop_noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(s.loop_huber_k),
                                                          gtsam.noiseModel.Diagonal.Sigmas(loop_sigmas))
        self._attitude_noise = gtsam.noiseModel.Isotropic.Sigma(2, s.attitude_sd_rad)
        self._prior_noise = gtsam.noiseModel.Isotropic.Sigma(6, s.prior_sd)
        self._isam = gtsam.ISAM2(gtsam.ISAM2Params())
        self._T_odom: list[np.ndarray] = []  # each node's odometry pose T_odom_imu
        self._T_world: list[np.ndarray] = []  # each node's corrected pose T_world_imu, as last solved
        self.loops = 0

    def __len__(self) -> int:
        return len(self._T_odom)

    def add_node(self, T_odom_imu: np.ndarray) -> int:
        """A new node at the odometry's pose, tied to the last by the odometry; its index."""
        gtsam = self._gtsam
        T_odom_imu = np.asarray(T_odom_imu, float)
        j = len(self._T_odom)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        pose = gtsam.Pose3(T_odom_imu)
        if j == 0:
            graph.add(gtsam.PriorFactorPose3(j, pose, self._prior_noise))
            guess = pose
        else:
            relative = gtsam.Pose3(np.linalg.inv(self._T_odom[-1]) @ T_odom_imu)
            graph.add(gtsam.BetweenFactorPose3(j - 1, j, relative, self._odometry_noise))
            guess = gtsam.Pose3(self.correction() @ T_odom_imu)
        up_in_body = T_odom_imu[:3, :3].T @ UP
        graph.add(gtsam.AttitudeFactorPose3(j, gtsam.Unit3(UP), self._attitude_noise, gtsam.Unit3(up_in_body)))
        values.insert(j, guess)
        self._isam.update(graph, values)
        self._T_odom.append(T_odom_imu)
        self._T_world.append(self._isam.calculateEstimatePose3(j).matrix())
        return j

    def add_loop(self, i: int, j: int, T_i_j: np.ndarray) -> None:
        """Node ``j`` seen from node ``i`` at ``T_i_j`` (the relocalisation's ``inv(T_odom_i') @ T_odom_j``)."""
        gtsam = self._gtsam
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(np.asarray(T_i_j, float)), self._loop_noise))
        self._isam.update(graph, gtsam.Values())
        for _ in range(self.settings.extra_iterations):
            self._isam.update()
        estimate = self._isam.calculateEstimate()
        self._T_world = [estimate.atPose3(k).matrix() for k in range(len(self._T_odom))]
        self.loops += 1

    def corrected(self, index: int) -> np.ndarray:
        """Node ``index``'s corrected pose ``T_world_imu``."""
        return self._T_world[index]

    def corrected_poses(self) -> np.ndarray:
        """Every node's corrected pose, ``(N, 4, 4)`` in node order."""
        return np.asarray(self._T_world).reshape(-1, 4, 4)

    def correction(self) -> np.ndarray:
        """``T_world_odom`` at the newest node: the yaw and translation that carry the odometry's newest pose
        onto the corrected one (identity before any node)."""
        if not self._T_odom:
            return np.eye(4)
        T_world, T_odom = self._T_world[-1], self._T_odom[-1]
        correction = yaw_only(T_world @ np.linalg.inv(T_odom))
        # the yaw-only rotation moved the newest node's position: put it back where the graph has it
        correction[:3, 3] = T_world[:3, 3] - correction[:3, :3] @ T_odom[:3, 3]
        return correction
