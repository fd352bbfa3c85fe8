"""The SLAM camera's camera-IMU calibration: the rig rotated in front of a still chessboard.

What an operator records for ``gazerig calibrate imu-camera`` (and what Kalibr's camera-IMU
procedure asks for): the subject, wearing the glasses with the SLAM camera on top, stands before
a chessboard held still at ``board_distance_m`` and turns the head about all three axes (yaw,
pitch and roll at incommensurate rates, ``rotation_deg`` each), keeping the board in view. The
fisheye camera renders the board at ``camera_rate_hz``; its IMU (the VINS-Mono ZR300 noise of
:class:`drivers.sim.imu.ImuNoise`, a gyro bias drawn per session) samples at ``imu_rate_hz``.

A frame exposed at session time ``t`` is stamped ``t + camera_imu_time_offset_s`` by the camera
(as :mod:`drivers.sim.slam3d` does), so ``t_offset_s = -camera_imu_time_offset_s`` in
:mod:`calibrate.imu_camera`'s convention ``t_imu = t_cam + t_offset_s``. The IMU is mounted with
a small rotation ``imu_misalignment_deg`` (xyz Euler) from the camera's axes, which the
calibration must find. Ground truth: ``/gt/head``, ``T_head_slam_cam``, ``T_slam_cam_slam_imu``,
``T_world_board`` and the offset.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from acquire import messages as m
from acquire.errors import ConfigError
from acquire.frames import make_transform
from drivers.sim.cameras import KannalaBrandtCamera
from drivers.sim.imu import ImuNoise, simulate_imu
from drivers.sim.render import Chessboard, render_with_board, room_texture
from drivers.sim.room import default_room
from drivers.sim.scenario import (Scenario, SimulatedSession, StreamInfo, clocks_json, device_stamps_ns, draw_clock, ns,
                                  sample_times)
from drivers.sim.slam3d import Mounting
from drivers.sim.trajectory import HeadTrajectory, Sinusoids

# where the subject stands (world x, z) and faces (yaw): beside the Kinect, as in slam3d_calibration
STANDING_WORLD_XZ = (0.35, 0.25)


@dataclass(frozen=True)
class Slam3dImuCameraScenario(Scenario):
    """SLAM camera-IMU calibration: the head turned about all axes before a still chessboard."""

    name: ClassVar[str] = "slam3d_imu_camera"
    random_parts: ClassVar[tuple[str, ...]] = ("subject", "clocks", "imu", "jitter", "texture")

    camera_rate_hz: float = 30.0
    imu_rate_hz: float = 200.0
    camera_imu_time_offset_s: float = 0.012
    imu_misalignment_deg: tuple[float, float, float] = (1.5, -2.0, 0.8)
    rotation_deg: tuple[float, float, float] = (20.0, 14.0, 10.0)  # yaw, pitch, roll amplitudes
    rotation_hz: tuple[float, float, float] = (0.37, 0.53, 0.71)
    board_distance_m: float = 0.9
    board_square_m: float = 0.06  # the slam3d rig's A2 board: 9 x 6 inner corners of 60 mm
    gyro_bias_sd_rad_s: float = 0.005
    eye_height_m: float = 1.60
    ramp_s: float = 1.0
    clock_drift_sd_ppm: float = 30.0
    clock_jitter_s: float = 10e-6
    mounting: Mounting = field(default_factory=Mounting)

    def __post_init__(self) -> None:
        if not (1.0 <= self.camera_rate_hz <= 120.0 and 50.0 <= self.imu_rate_hz <= 1000.0):
            raise ConfigError(f"camera_rate_hz in 1..120 and imu_rate_hz in 50..1000, got {self.camera_rate_hz!r} "
                              f"and {self.imu_rate_hz!r}")
        if not -0.1 < self.camera_imu_time_offset_s < 0.1:
            raise ConfigError(f"camera_imu_time_offset_s in (-0.1, 0.1) s, got {self.camera_imu_time_offset_s!r}")
        if not (len(self.rotation_deg) == len(self.rotation_hz) == len(self.imu_misalignment_deg) == 3):
            raise ConfigError("rotation_deg, rotation_hz and imu_misalignment_deg are 3 numbers each")
        if not all(0 <= a <= 35 for a in self.rotation_deg) or not all(0 < f <= 2 for f in self.rotation_hz):
            raise ConfigError(f"rotation_deg in 0..35 (the board must stay in view) and rotation_hz in (0, 2], got "
                              f"{self.rotation_deg!r} and {self.rotation_hz!r}")
        if not 0.4 <= self.board_distance_m <= 2.0:
            raise ConfigError(f"board_distance_m in 0.4..2 m, got {self.board_distance_m!r}")

    def board(self) -> Chessboard:
        return Chessboard(cols=9, rows=6, square_m=self.board_square_m, margin_m=self.board_square_m)

    def device_streams(self) -> dict[str, tuple[StreamInfo, ...]]:
        return {"slam": (StreamInfo("image", m.Image, self.camera_rate_hz), StreamInfo("imu", m.ImuSample,
                                                                                       self.imu_rate_hz),
                         StreamInfo("calibration", m.CameraCalibration, None))}

    def T_slam_cam_slam_imu(self) -> np.ndarray:
        R = Rotation.from_euler("xyz", self.imu_misalignment_deg, degrees=True).as_matrix()
        return make_transform(R, self.mounting.T_slam_cam_slam_imu[:3, 3])

    def trajectory(self, duration_s: float) -> HeadTrajectory:
        x, z = STANDING_WORLD_XZ
        angles = Sinusoids(np.diag(np.radians(self.rotation_deg)), np.asarray(self.rotation_hz), np.zeros(3))
        return HeadTrajectory(np.array([x, self.eye_height_m, z]), np.zeros(3), angles=angles, ramp_s=self.ramp_s,
                              duration_s=duration_s)

    def board_pose(self, trajectory: HeadTrajectory) -> np.ndarray:
        """``T_world_board``: facing the camera at rest, its centre ``board_distance_m`` ahead of it."""
        T_world_cam = trajectory.transforms_world_head(np.zeros(1))[0] @ self.mounting.T_head_slam_cam
        board = self.board()
        centre_board = np.array([(board.cols - 1) * board.square_m / 2, (board.rows - 1) * board.square_m / 2, 0.0])
        R = T_world_cam[:3, :3]  # the board's axes are the resting camera's: pattern towards it
        centre_world = T_world_cam[:3, :3] @ [0.0, 0.0, self.board_distance_m] + T_world_cam[:3, 3]
        return make_transform(R, centre_world - R @ centre_board)

    def generate(self, rngs: dict[str, np.random.Generator], duration_s: float) -> SimulatedSession:
        room = default_room()
        texture = room_texture(room, rngs["texture"])
        clock = draw_clock(rngs["clocks"], self.clock_drift_sd_ppm, self.clock_jitter_s)
        jitter = rngs["jitter"]
        trajectory = self.trajectory(duration_s)
        T_world_board = self.board_pose(trajectory)
        T_head_cam = self.mounting.T_head_slam_cam
        T_cam_imu = self.T_slam_cam_slam_imu()
        camera = KannalaBrandtCamera()
        td = self.camera_imu_time_offset_s
        records = [(ns(0.0), "/slam/calibration", camera.as_calibration_record(ns(0.0), "slam_cam"))]

        t_imu = sample_times(0.0, duration_s, self.imu_rate_hz)
        bias = rngs["imu"].normal(0.0, self.gyro_bias_sd_rad_s, 3)
        imu = simulate_imu(trajectory, T_head_cam @ T_cam_imu, t_imu, ImuNoise(), rngs["imu"],
                           rate_hz=self.imu_rate_hz, initial_gyro_bias=bias)
        for t, ts, g, a in zip(t_imu, device_stamps_ns(clock, t_imu, jitter), imu.gyro_rad_s, imu.accel_m_s2):
            records.append((ns(t), "/slam/imu", m.ImuSample(ns(t), int(ts), "slam_imu", tuple(g), tuple(a))))

        t_cam = sample_times(0.0, max(duration_s - td, 0.0), self.camera_rate_hz)
        T_world_cam = trajectory.transforms_world_head(t_cam) @ T_head_cam
        for t, ts, T in zip(t_cam, device_stamps_ns(clock, t_cam + td, jitter), T_world_cam):
            pixels = render_with_board(room, texture, camera, T, self.board(), T_world_board, mono=True)
            records.append((ns(t + td), "/slam/image", m.Image(ns(t + td), int(ts), "slam_cam", m.PixelEncoding.MONO8,
                                                               pixels)))
        t_gt = sample_times(0.0, duration_s, 100.0)
        for t, T in zip(t_gt, trajectory.transforms_world_head(t_gt)):
            q = Rotation.from_matrix(T[:3, :3]).as_quat(canonical=True)
            records.append((ns(t), "/gt/head", m.FrameTransform(ns(t), "world", "head", tuple(T[:3, 3]), tuple(q))))
        records.sort(key=lambda r: (r[0], r[1]))
        ground_truth = {
            "frames": "see drivers/sim/__init__.py; board: OpenCV object points, z into the board",
            "mounting": {**{k: v.tolist() for k, v in asdict(self.mounting).items()},
                         "T_slam_cam_slam_imu": T_cam_imu.tolist()},
            "T_world_board": T_world_board.tolist(),
            "board": asdict(self.board()),
            "camera_imu_time_offset_s": td,
            "t_offset_s": -td,
            "gyro_bias_rad_s": bias.tolist(),
            "clocks": clocks_json({"slam": clock}),
        }
        return SimulatedSession(records, ground_truth)
