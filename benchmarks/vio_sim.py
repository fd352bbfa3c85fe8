"""The VIO on the simulated SLAM 3D gaze session, anchored to the room by the chessboard at its start.

A 2-minute slam3d session of the simulated lab (drivers.sim: the subject stands at the grid
positions of the 4.0 x 3.35 m area turning the head, walks between them; the ZR300-like fisheye's
rendered images at 30 Hz and its BMI055 IMU at 200 Hz; a chessboard seen by the SLAM camera and the
Kinect during the first seconds), replayed as a user would, the front end tracking the images and
the loop closure on (its default with images):

    gazerig simulate slam3d_images --duration 120 --out slam3d.mcap
    gazerig replay slam3d.mcap --estimator vio --option vio.imu=zr300 --option vio.source=images \\
        --option vio.board=chessboard:COLSxROWS:SQUARE --option vio.room_camera=kinect

The camera-IMU calibration is the simulated mounting and time offset (what ``gazerig calibrate
imu-camera`` and the mounting drawing give). Printed, measured in this run:

* accuracy in the room (the Kinect's frame, as the paper measures against OptiTrack), no
  trajectory alignment: mean orientation error (goal at most 0.5 deg) and mean position error
  (goal at most 3 cm; the paper's VINS-Mono: 1.4 +- 0.9 deg, 8.4 +- 5.9 cm), of the loop-corrected
  poses and of the odometry alone (``/vio/odometry`` through the same anchor); for reference the
  RMS ATE after an SE(3) alignment;
* speed: the replay's wall time against the session's 120 s (goal: at least real time on one
  core, the baseline) and the estimator's per-keyframe split, front end / back end.

``--duration``, ``--seed`` (another subject's session: its plan, noise and start) and ``--features``
(the simulator's feature tracks instead of the images: no front end, no loop closure; four times
faster to simulate) change the run. Asserts nothing.

    python benchmarks/vio_sim.py [--duration 120] [--seed 0] [--features]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from acquire.frames import transform_from_pos_quat  # noqa: E402
from acquire.log_reader import LogReader  # noqa: E402
from calibrate.files import calibration_document, transform_entry, write_calibration  # noqa: E402
from estimate.trajectory_error import absolute_trajectory_error, pose_errors  # noqa: E402
from rigs.cli import main as gazerig  # noqa: E402


def session_truth(log: Path) -> tuple[dict, list[tuple[int, np.ndarray]]]:
    with LogReader(log) as reader:
        truth = {k: json.loads(v) for k, v in reader.metadata()["ground_truth"].items()}
        head = [(msg.log_time_ns, transform_from_pos_quat(msg.record.translation_m, msg.record.quat_xyzw))
                for msg in reader.messages(["/gt/head"])]
    return truth, head


def imu_camera_file(truth: dict, path: Path) -> Path:
    mounting = {k: np.array(v) for k, v in truth["mounting"].items()}
    return write_calibration(path, calibration_document(
        "imu-camera", inputs={"source": "the simulated mounting"},
        transforms=[transform_entry("slam_imu", "slam_cam", np.linalg.inv(mounting["T_slam_cam_slam_imu"]))],
        values={"t_offset_s": -truth["slam_camera"]["camera_imu_time_offset_s"]}))


def room_errors(poses, truth: dict, head, T_kinect_pose_parent: np.ndarray = np.eye(4)) -> tuple[np.ndarray, np.ndarray]:
    """Per estimated pose ``T_kinect_imu`` (``T_kinect_pose_parent @ pose``): position (m) and orientation (deg)
    error against the truth at its time."""
    mounting = {k: np.array(v) for k, v in truth["mounting"].items()}
    T_head_imu = mounting["T_head_slam_cam"] @ mounting["T_slam_cam_slam_imu"]
    T_kinect_world = np.linalg.inv(np.array(truth["T_world_kinect"]))
    T_true = [T_kinect_world @ T @ T_head_imu for _, T in head]
    T_est = [T_kinect_pose_parent @ transform_from_pos_quat(p.translation_m, p.quat_xyzw) for p in poses]
    return pose_errors([p.t_ns for p in poses], T_est, [t for t, _ in head], T_true)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--features", action="store_true", help="the simulated feature tracks, not the images")
    args = parser.parse_args()
    scenario = "slam3d" if args.features else "slam3d_images"
    with tempfile.TemporaryDirectory() as tmp:
        log, out = Path(tmp) / f"{scenario}.mcap", Path(tmp) / "vio.mcap"
        assert gazerig(["simulate", scenario, "--duration", str(args.duration), "--seed", str(args.seed),
                        "--out", str(log), "--no-ground-truth-files"]) == 0
        truth, head = session_truth(log)
        board = truth["anchor_board"]
        options = [f"vio.imu_camera={imu_camera_file(truth, Path(tmp) / 'imu_camera.yaml')}", "vio.imu=zr300",
                   f"vio.board=chessboard:{board['cols']}x{board['rows']}:{board['square_m']}",
                   "vio.room_camera=kinect", *([] if args.features else ["vio.source=images"])]
        began = time.perf_counter()
        assert gazerig(["replay", str(log), "--estimator", "vio", *[x for o in options for x in ("--option", o)],
                        "--out", str(out)]) == 0
        replay_s = time.perf_counter() - began
        with LogReader(out) as reader:
            room = [m.record for m in reader.messages(["/vio/room_pose"])]
            keyframes = [m.record for m in reader.messages(["/vio/pose"])]
            odometry = [m.record for m in reader.messages(["/vio/odometry"])] if "/vio/odometry" in reader.topics else []
            anchors = [m.record for m in reader.messages(["/vio/anchor"])] if "/vio/anchor" in reader.topics else []
            lines = [m.record.message for m in reader.messages(["/vio/log"])]
    for line in lines:
        if line.startswith(("started", "the room camera", "tracking lost", "solver restarted", "timing",
                            "loop closure")):
            print(f"  vio: {line}")
    if not room:
        print("accuracy: no /vio/room_pose (the VIO did not start on the board the room camera saw)")
    else:
        position_m, angle_deg = room_errors(room, truth, head)
        print(f"accuracy in the room, no alignment, {len(room)} keyframes from "
              f"{(room[0].t_ns - head[0][0]) * 1e-9:.1f} s: orientation {angle_deg.mean():.2f} +- {angle_deg.std():.2f} "
              f"deg (goal <= 0.5), position {position_m.mean() * 100:.1f} +- {position_m.std() * 100:.1f} cm (goal <= 3; "
              f"the paper's VINS-Mono 1.4 deg, 8.4 cm)")
    if room and odometry and anchors:
        T_room_world = transform_from_pos_quat(anchors[-1].translation_m, anchors[-1].quat_xyzw)
        position_m, angle_deg = room_errors(odometry, truth, head, T_room_world)
        print(f"  the odometry alone, without the loop closure's correction: orientation {angle_deg.mean():.2f} +- "
              f"{angle_deg.std():.2f} deg, position {position_m.mean() * 100:.1f} +- {position_m.std() * 100:.1f} cm")
    mounting = {k: np.array(v) for k, v in truth["mounting"].items()}
    T_head_imu = mounting["T_head_slam_cam"] @ mounting["T_slam_cam_slam_imu"]
    ate = absolute_trajectory_error([p.t_ns for p in keyframes], [p.translation_m for p in keyframes],
                                    [t for t, _ in head], [(T @ T_head_imu)[:3, 3] for _, T in head])
    print(f"for reference: RMS ATE after an SE(3) alignment {ate.rmse_m:.3f} m")
    print(f"speed: {args.duration:.0f} s of session replayed in {replay_s:.1f} s = {args.duration / replay_s:.2f}x real "
          f"time (goal >= 1x)")


if __name__ == "__main__":
    main()
