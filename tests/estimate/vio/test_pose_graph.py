"""estimate.vio.pose_graph: the loop closure's 4-DoF pose graph on a drifting square walk."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.frames import make_transform
from estimate.vio.pose_graph import PoseGraph, yaw_only


def tilt_deg(T: np.ndarray) -> np.ndarray:
    """The body's up direction in the world frame's terms: what roll and pitch decide."""
    return T[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def square_walk(n: int = 40) -> list[np.ndarray]:
    """``T_world_imu`` along a 2 x 2 m square, back at the start, the head tilted and turning."""
    poses = []
    for k in range(n):
        s = 4.0 * k / (n - 1)
        side, f = int(min(s, 3.999)), s - int(min(s, 3.999))
        corners = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]], float)
        xy = corners[side] + f * (corners[side + 1] - corners[side])
        R = Rotation.from_euler("zyx", [90.0 * s, 5.0 * np.sin(s), 3.0 * np.cos(2 * s)], degrees=True).as_matrix()
        poses.append(make_transform(R, [xy[0], xy[1], 1.6 + 0.02 * np.sin(3 * s)]))
    return poses


def drifted(truth: list[np.ndarray], yaw_rad_per_node: float, metres_per_node: np.ndarray) -> list[np.ndarray]:
    """What an odometry that drifts in yaw and position gives: ``T_drift(k) @ T_true(k)``."""
    out = []
    for k, T in enumerate(truth):
        drift = make_transform(Rotation.from_euler("z", yaw_rad_per_node * k).as_matrix(), metres_per_node * k)
        out.append(drift @ T)
    return out


def test_a_loop_takes_the_drift_out_in_yaw_and_position_only():
    """30 s of walk (a node every 0.3 s) that drifted 0.5 deg of yaw and 5 cm, about what the simulated
    sessions' odometry does in a minute."""
    truth = square_walk(100)
    odometry = drifted(truth, yaw_rad_per_node=np.radians(0.005), metres_per_node=np.array([4e-4, -3e-4, 1e-4]))
    graph = PoseGraph()
    for T in odometry:
        graph.add_node(T)
    assert np.allclose(graph.correction(), np.eye(4), atol=1e-6)  # no loop: the odometry stands
    last = len(truth) - 1
    drift_m = np.linalg.norm(odometry[last][:3, 3] - truth[last][:3, 3])
    # the walk's end recognises its start: the loop measures the true relative pose
    graph.add_loop(0, last, np.linalg.inv(truth[0]) @ truth[last])
    corrected = graph.correction() @ odometry[last]
    error_m = np.linalg.norm(corrected[:3, 3] - truth[last][:3, 3])
    yaw_error_deg = np.degrees(Rotation.from_matrix(corrected[:3, :3] @ truth[last][:3, :3].T).magnitude())
    print(f"drift {drift_m * 100:.1f} cm, 0.5 deg; after the loop {error_m * 100:.2f} cm, {yaw_error_deg:.3f} deg")
    assert drift_m > 0.04 and error_m < 0.3 * drift_m and yaw_error_deg < 0.3 * 0.5  # measured: 0.6 cm, 0.08 deg
    # the correction turns about the vertical only, and every node keeps the odometry's tilt
    assert np.allclose(graph.correction()[:3, :3], yaw_only(graph.correction())[:3, :3], atol=1e-12)
    for k, T in enumerate(odometry):
        assert np.degrees(np.arccos(np.clip(tilt_deg(graph.corrected(k)) @ tilt_deg(T), -1, 1))) < 0.05
    # the first node is where the world is tied: it does not move
    assert np.allclose(graph.corrected(0), odometry[0], atol=1e-3)
    assert graph.loops == 1 and len(graph) == len(truth)


def test_yaw_only_keeps_the_turn_about_the_vertical_and_the_translation():
    R = Rotation.from_euler("zyx", [30.0, 4.0, -2.0], degrees=True).as_matrix()
    T = yaw_only(make_transform(R, [1.0, 2.0, 3.0]))
    assert np.allclose(T[:3, 3], [1.0, 2.0, 3.0])
    assert np.allclose(T[:3, :3], Rotation.from_euler("z", 30.0, degrees=True).as_matrix(), atol=2e-3)
    assert np.allclose(T[2, :3], [0.0, 0.0, 1.0]) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
