"""Trajectory scoring through evo: known transforms, noise, rotations and drift give back their figures.

The reference is a smooth 3D curve (a tilted ellipse with a vertical wave) with a turning,
nodding body, at 100 Hz for 20 s. Estimates are made from it by a known rigid (or similarity)
transform plus known noise, a known rotation offset, or a known drift, so every figure the
evaluation prints has a value to meet. Files (TUM, EuRoC) and logs (FrameTransform, TrackedPose)
are written to tmp_path and read back.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.log_writer import LogWriter
from acquire.messages import FrameTransform, ImuSample, TrackedPose
from estimate.trajectory_error import absolute_trajectory_error
from estimate.trajectory_eval import (
    TrajectorySource,
    evaluate,
    file_format,
    load_trajectory,
    parse_source,
    read_log_trajectory,
    read_trajectory_file,
    resolve_source,
    trajectory_from_poses,
)
from rigs.cli import main

RATE_HZ, DURATION_S = 100, 20.0
T0_NS = 1_700_000_000_000_000_000  # a Unix-epoch start, as recorded logs have


def reference_motion(rate_hz: float = RATE_HZ, duration_s: float = DURATION_S):
    """``(t_ns, p_world_body_m, R_world_body)`` of the smooth reference motion."""
    t_ns = T0_NS + np.arange(int(rate_hz * duration_s), dtype=np.int64) * int(1e9 / rate_hz)
    t = (t_ns - T0_NS) * 1e-9
    p_m = np.column_stack([2.0 * np.cos(0.3 * t), 1.2 * np.sin(0.3 * t), 0.4 * np.sin(0.9 * t) + 0.2 * t / DURATION_S])
    R = Rotation.from_euler("zyx", np.column_stack([0.3 * t, 0.2 * np.sin(0.5 * t), 0.1 * np.cos(0.7 * t)]))
    return t_ns, p_m, R


def as_trajectory(t_ns, p_m, R: Rotation, name: str = "test"):
    return trajectory_from_poses(t_ns, p_m, R.as_quat(), name=name)


@pytest.fixture
def motion():
    return reference_motion()


@pytest.fixture
def reference(motion):
    return as_trajectory(*motion, name="reference")


def moved(motion, R_ref_est: Rotation, t_ref_est_m, *, scale: float = 1.0, noise_m: float = 0.0, seed: int = 0):
    """The motion as seen from a world frame ``est`` with ``p_ref = R p_est + t``, scaled, plus position noise."""
    t_ns, p_m, R = motion
    noise = noise_m * np.random.default_rng(seed).standard_normal(p_m.shape)
    p_est_m = scale * R_ref_est.inv().apply(p_m + noise - t_ref_est_m)
    return as_trajectory(t_ns, p_est_m, R_ref_est.inv() * R, name="estimate")


R_OFFSET = Rotation.from_euler("zyx", [40.0, -8.0, 5.0], degrees=True)
T_OFFSET_M = np.array([3.0, -1.0, 0.5])


# --- APE and the alignment -------------------------------------------------------------------------


def test_se3_alignment_recovers_the_transform_and_the_ape_is_the_noise(motion, reference):
    sigma_m = 0.01
    estimate = moved(motion, R_OFFSET, T_OFFSET_M, noise_m=sigma_m)
    result = evaluate(estimate, reference, align="se3")
    assert result.poses == result.estimate_poses == result.reference_poses == RATE_HZ * DURATION_S
    assert result.duration_s == pytest.approx(DURATION_S - 1 / RATE_HZ)
    assert np.allclose(result.alignment.R, R_OFFSET.as_matrix(), atol=2e-3)
    assert np.allclose(result.alignment.t_m, T_OFFSET_M, atol=5e-3) and result.alignment.scale == 1.0
    # the 3D noise's RMS is sqrt(3) sigma; the six-parameter fit absorbs a hair of it
    assert result.ape_translation_m.rmse == pytest.approx(np.sqrt(3) * sigma_m, rel=0.05)
    assert result.ape_translation_m.max > 2.5 * sigma_m
    assert result.ape_rotation_deg.rmse < 0.2  # only the fit's tiny rotation error: the estimate's rotations are exact


def test_without_alignment_the_ape_is_the_offset(motion, reference):
    t_ns, p_m, R = motion
    estimate = moved(motion, R_OFFSET, T_OFFSET_M)
    result = evaluate(estimate, reference, align="none")
    offset_m = np.linalg.norm(estimate.positions_xyz - p_m, axis=1)
    assert result.ape_translation_m.rmse == pytest.approx(np.sqrt(np.mean(offset_m ** 2)), rel=1e-9)
    assert result.ape_translation_m.rmse > 2.0
    # each pose's orientation is off by R_OFFSET: its angle, whatever the body's own orientation
    assert result.ape_rotation_deg.mean == pytest.approx(np.degrees(R_OFFSET.magnitude()), rel=1e-6)
    assert result.alignment.R == np.eye(3).tolist() and result.alignment.t_m == [0.0, 0.0, 0.0]
    aligned = evaluate(estimate, reference, align="se3")
    assert aligned.ape_translation_m.rmse < 1e-6 and aligned.ape_rotation_deg.rmse < 1e-4


def test_origin_alignment_makes_the_first_poses_coincide(motion, reference):
    estimate = moved(motion, R_OFFSET, T_OFFSET_M)
    result = evaluate(estimate, reference, align="origin")
    assert result.ape_translation_m.rmse < 1e-6 and result.ape_translation_m.min < 1e-9
    assert np.allclose(result.alignment.R, R_OFFSET.as_matrix(), atol=1e-9)


def test_sim3_alignment_recovers_the_scale(motion, reference):
    sigma_m = 0.01
    estimate = moved(motion, R_OFFSET, T_OFFSET_M, scale=0.4, noise_m=sigma_m)
    similar = evaluate(estimate, reference, align="sim3")
    assert similar.alignment.scale == pytest.approx(1 / 0.4, rel=2e-3)
    assert np.allclose(similar.alignment.R, R_OFFSET.as_matrix(), atol=3e-3)
    assert similar.ape_translation_m.rmse == pytest.approx(np.sqrt(3) * sigma_m, rel=0.05)
    rigid = evaluate(estimate, reference, align="se3")
    assert rigid.ape_translation_m.rmse > 0.5  # a rigid fit cannot undo a scale of 0.4
    assert f"sim3 alignment, scale {similar.alignment.scale:.4f}" in similar.summary_line()


def test_rotation_ape_of_a_known_rotation_perturbation(motion, reference):
    t_ns, p_m, R = motion
    tilt = Rotation.from_rotvec([np.radians(2.0), 0.0, 0.0])  # 2 degrees about the body's x
    result = evaluate(as_trajectory(t_ns, p_m, R * tilt), reference)
    assert result.ape_translation_m.rmse < 1e-9
    for stat in ("rmse", "mean", "median", "min", "max"):
        assert getattr(result.ape_rotation_deg, stat) == pytest.approx(2.0, abs=1e-6)
    assert result.ape_rotation_deg.std < 1e-6
    # random axes, angles uniform in 1..3 degrees: the APE's rotation statistics are those angles'
    rng = np.random.default_rng(3)
    angles_deg = rng.uniform(1.0, 3.0, len(t_ns))
    axes = Rotation.random(len(t_ns), random_state=rng).apply([1.0, 0.0, 0.0])
    wobble = Rotation.from_rotvec(np.radians(angles_deg)[:, None] * axes)
    shaken = evaluate(as_trajectory(t_ns, p_m, R * wobble), reference)
    assert shaken.ape_rotation_deg.mean == pytest.approx(angles_deg.mean(), abs=1e-6)
    assert shaken.ape_rotation_deg.max == pytest.approx(angles_deg.max(), abs=1e-6)


def test_a_body_frame_transform_moves_the_estimate_onto_the_reference_body(motion, reference):
    """An IMU estimate against head ground truth: T_world_imu @ T_imu_head is the head."""
    t_ns, p_m, R = motion
    R_head_imu, p_head_imu_m = Rotation.from_euler("y", 90, degrees=True), np.array([0.05, 0.0, -0.08])
    p_imu_m = p_m + R.apply(p_head_imu_m)
    imu = as_trajectory(t_ns, p_imu_m, R * R_head_imu)
    T_head_imu = np.eye(4)
    T_head_imu[:3, :3], T_head_imu[:3, 3] = R_head_imu.as_matrix(), p_head_imu_m
    exact = evaluate(imu, reference, align="none", transform_estimate=np.linalg.inv(T_head_imu))
    assert exact.ape_translation_m.max < 1e-9 and exact.ape_rotation_deg.max < 1e-4
    lever = evaluate(imu, reference, align="none")
    assert lever.ape_translation_m.mean == pytest.approx(np.linalg.norm(p_head_imu_m), rel=1e-9)
    assert lever.ape_rotation_deg.mean == pytest.approx(90.0, abs=1e-6)


def test_positions_only_ate_and_the_ape_agree(motion, reference):
    """estimate.trajectory_error aligns with evo too: one figure for one input."""
    t_ns, p_m, _ = motion
    estimate = moved(motion, R_OFFSET, T_OFFSET_M, noise_m=0.02, seed=5)
    ate = absolute_trajectory_error(t_ns, estimate.positions_xyz, t_ns, p_m)
    ape = evaluate(estimate, reference)
    assert ate.rmse_m == pytest.approx(ape.ape_translation_m.rmse, rel=1e-9)
    assert ate.max_m == pytest.approx(ape.ape_translation_m.max, rel=1e-9)
    assert np.allclose(ate.alignment.R, ape.alignment.R)


# --- RPE ---------------------------------------------------------------------------------------------


def drifted(motion, drift):
    """The motion with a position error growing along a fixed direction by ``drift`` (N,) metres."""
    t_ns, p_m, R = motion
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    return as_trajectory(t_ns, p_m + drift[:, None] * direction, R)


def test_rpe_per_metre_of_a_constant_drift_per_metre(motion, reference):
    t_ns, p_m, _ = motion
    path_m = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_m, axis=0), axis=1))])
    rate = 0.02  # 2 cm of error per metre travelled
    result = evaluate(drifted(motion, rate * path_m), reference, align="se3", rpe_delta=1.0, rpe_unit="m")
    # each pair spans the first pose at or past 1 m of path: 1 m plus at most one step
    step_m = np.linalg.norm(np.diff(p_m, axis=0), axis=1).max()
    assert int(path_m[-1] // (1.0 + step_m)) <= result.rpe_pairs <= int(path_m[-1])
    assert rate <= result.rpe_translation_m.min and result.rpe_translation_m.max <= rate * (1 + step_m) + 1e-12
    assert result.rpe_translation_m.mean == pytest.approx(rate, rel=0.02)
    assert result.rpe_rotation_deg.max < 1e-4  # a position drift turns nothing
    assert "RPE per 1 m" in result.summary_line()


def test_rpe_per_second_and_per_frames_of_a_constant_drift_rate(motion, reference):
    t_ns = motion[0]
    rate_m_s = 0.005
    estimate = drifted(motion, rate_m_s * (t_ns - t_ns[0]) * 1e-9)
    per_second = evaluate(estimate, reference, rpe_delta=2.0, rpe_unit="s")
    assert per_second.rpe_pairs == 9  # 0, 2, ..., 18 s: nine pairs in 19.99 s
    assert per_second.rpe_translation_m.mean == pytest.approx(2.0 * rate_m_s, rel=1e-6)
    per_frames = evaluate(estimate, reference, rpe_delta=50, rpe_unit="frames")
    assert per_frames.rpe_pairs == 39 and per_frames.rpe_translation_m.max == pytest.approx(0.5 * rate_m_s, rel=1e-6)
    with pytest.raises(ConfigError, match="whole number"):
        evaluate(estimate, reference, rpe_delta=2.5, rpe_unit="frames")
    with pytest.raises(ConfigError, match=r"RPE per 60 s: .* over 19.99 s in 2000 poses\); lower --rpe-delta"):
        evaluate(estimate, reference, rpe_delta=60.0, rpe_unit="s")


def test_rpe_of_a_constant_rotation_drift(motion, reference):
    t_ns, p_m, R = motion
    rate_deg_s = 0.5  # the estimate's heading drifts about the world's vertical, as a VIO's yaw does
    drift = Rotation.from_rotvec(np.radians(rate_deg_s * (t_ns - t_ns[0]) * 1e-9)[:, None] * [0.0, 0.0, 1.0])
    result = evaluate(as_trajectory(t_ns, p_m, drift * R), reference, align="none", rpe_delta=1.0, rpe_unit="s")
    assert result.rpe_rotation_deg.mean == pytest.approx(rate_deg_s, rel=1e-6)
    assert result.rpe_rotation_deg.std < 1e-6


# --- association ------------------------------------------------------------------------------------------


def test_a_sparse_estimate_pairs_with_the_nearest_dense_reference_pose(motion):
    t_ns, p_m, R = motion
    dense = reference_motion(rate_hz=400)  # 400 Hz ground truth
    sparse = as_trajectory(t_ns[::5] + 1_500_000, p_m[::5], R[::5])  # 20 Hz, stamped 1.5 ms late
    result = evaluate(sparse, as_trajectory(*dense), align="none", max_diff_s=0.002)
    assert result.poses == len(t_ns[::5]) and result.reference_poses == len(dense[0])
    # each pose pairs with the reference pose 1 ms after its stamp: 2.5 ms after the pose's true time
    p_dense = dense[1]
    expected_m = np.linalg.norm(p_dense[1::20] - p_dense[::20], axis=1)
    assert result.ape_translation_m.mean == pytest.approx(expected_m.mean(), rel=1e-6)
    assert result.ape_translation_m.max == pytest.approx(expected_m.max(), rel=1e-6)
    with pytest.raises(ConfigError, match="--max-diff"):
        evaluate(sparse, as_trajectory(*motion), max_diff_s=0.0005)


def test_no_overlap_in_time_is_a_clear_error(motion, reference):
    t_ns, p_m, R = motion
    later = as_trajectory(t_ns + 100_000_000_000, p_m, R)
    with pytest.raises(ConfigError) as raised:
        evaluate(later, reference)
    message = str(raised.value)
    assert "only 0 estimated poses" in message and "--max-diff" in message
    assert f"{(T0_NS + 100e9) / 1e9:.3f}" in message and f"{T0_NS / 1e9:.3f}" in message  # both spans


def test_collinear_positions_cannot_be_aligned(reference):
    t_ns = reference.timestamps
    x_m = t_ns - t_ns[0]
    line = trajectory_from_poses(np.round(t_ns * 1e9).astype(np.int64), np.column_stack([x_m, 0 * x_m, 0 * x_m]),
                                 np.tile([0.0, 0.0, 0.0, 1.0], (len(t_ns), 1)))
    with pytest.raises(ConfigError, match="collinear"):
        evaluate(line, line)
    assert evaluate(line, line, align="origin").ape_translation_m.max < 1e-12


# --- files ---------------------------------------------------------------------------------------------


def test_a_tum_file_reads_back_to_the_same_poses(tmp_path, motion):
    t_ns, p_m, R = motion
    q_xyzw = R.as_quat()
    path = tmp_path / "estimate.txt"
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [f"{t * 1e-9:.9f} " + " ".join(f"{v:.9f}" for v in (*p, *q)) for t, p, q in zip(t_ns, p_m, q_xyzw)]
    path.write_text("\n".join(lines) + "\n")
    assert file_format(path) == "tum"
    trajectory = load_trajectory(str(path))
    assert trajectory.num_poses == len(t_ns)
    assert np.allclose(trajectory.timestamps, t_ns * 1e-9, atol=1e-6)
    assert np.allclose(trajectory.positions_xyz, p_m, atol=1e-8)
    assert np.allclose(trajectory.orientations_quat_wxyz, np.roll(q_xyzw, 1, axis=1), atol=1e-8)


def test_a_euroc_csv_reads_back_with_its_w_first_quaternions(tmp_path, motion):
    t_ns, p_m, R = motion
    q_wxyz = np.roll(R.as_quat(), 1, axis=1)
    path = tmp_path / "data.csv"
    header = ("#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], "
              "q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
              "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
              "b_a_RS_S_z [m s^-2]")
    rows = [f"{t}," + ",".join(f"{v:.9f}" for v in (*p, *q, *np.zeros(9))) for t, p, q in zip(t_ns, p_m, q_wxyz)]
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    assert file_format(path) == "euroc"
    trajectory = read_trajectory_file(path)
    assert np.allclose(trajectory.timestamps, t_ns / 1e9, rtol=0, atol=1e-6)
    assert np.allclose(trajectory.positions_xyz, p_m, atol=1e-8)
    assert np.allclose(trajectory.orientations_quat_wxyz, q_wxyz, atol=1e-8)
    # read as if x-first, the rotations would be wrong: the order matters and is honoured
    same = evaluate(trajectory, as_trajectory(*motion), align="none")
    assert same.ape_rotation_deg.max < 1e-5 and same.ape_translation_m.max < 1e-8


def test_files_of_neither_format_are_refused(tmp_path):
    five = tmp_path / "five.txt"
    five.write_text("# t x y z w\n0.0 1 2 3 4\n")
    with pytest.raises(ConfigError, match="8 space-separated columns"):
        load_trajectory(str(five))
    seconds_csv = tmp_path / "seconds.csv"
    seconds_csv.write_text("0.5,1,2,3,1,0,0,0\n")
    with pytest.raises(ConfigError, match="no integer nanosecond stamp"):
        load_trajectory(str(seconds_csv))
    with pytest.raises(ConfigError, match="no such file"):
        load_trajectory(str(tmp_path / "absent.txt"))
    with pytest.raises(ConfigError, match="only MCAP logs"):
        resolve_source(TrajectorySource(five, "/pose"))
    with pytest.raises(ConfigError, match="only MCAP logs"):
        load_trajectory(f"{five}:/pose")


def test_sources_split_a_topic_only_after_an_mcap_path():
    assert parse_source("run.mcap:/gt/head") == TrajectorySource(Path("run.mcap"), "/gt/head")
    source = parse_source("logs/run.MCAP:/tf")
    assert str(source.path) == "logs/run.MCAP" and source.topic == "/tf" and source.is_log
    assert parse_source("V1_01_easy_groundtruth.csv").topic is None
    assert parse_source("c:/data/traj.txt") == TrajectorySource(Path("c:/data/traj.txt"))  # a colon, but no log
    assert parse_source("run.mcap").topic is None
    with pytest.raises(ConfigError, match="no topic after the colon"):
        parse_source("run.mcap:")


# --- logs --------------------------------------------------------------------------------------------------


def write_log(path, motion, *, valid_every: int = 1):
    """A log with ``/gt/head`` (FrameTransform), ``/tracker/head`` (TrackedPose, every
    ``valid_every``-th valid), ``/tf`` (head and board) and ``/imu0`` (no poses)."""
    t_ns, p_m, R = motion
    q = R.as_quat()
    with LogWriter(path) as writer:
        for i, t in enumerate(t_ns):
            t = int(t)
            head = FrameTransform(t, "world", "head", tuple(p_m[i]), tuple(q[i]))
            writer.write("/gt/head", head, log_time_ns=t)
            writer.write("/tf", head, log_time_ns=t)
            writer.write("/tf", FrameTransform(t, "world", "board", (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
                         log_time_ns=t)
            writer.write("/tracker/head", TrackedPose(t, t - 5_000, "lab", "head", tuple(p_m[i]), tuple(q[i]),
                                                      tracking_valid=i % valid_every == 0), log_time_ns=t + 2_000_000)
            writer.write("/imu0", ImuSample(t, t, "imu0", (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), log_time_ns=t)
    return path


@pytest.fixture
def short_motion():
    return reference_motion(duration_s=3.0)


def test_frame_transform_and_tracked_pose_topics_read_back(tmp_path, short_motion):
    t_ns, p_m, R = short_motion
    log = write_log(tmp_path / "run.mcap", short_motion, valid_every=3)
    head = read_log_trajectory(log, "/gt/head")
    assert head.num_poses == len(t_ns) and np.allclose(head.timestamps, t_ns / 1e9)
    assert np.allclose(head.positions_xyz, p_m) and np.allclose(head.orientations_quat_wxyz, np.roll(R.as_quat(), 1, 1))
    tracked = load_trajectory(f"{log}:/tracker/head")
    assert tracked.num_poses == len(t_ns[::3])  # the invalid ones are skipped
    # stamped with the record's t_ns, not the message's later log time
    assert np.allclose(tracked.timestamps, t_ns[::3] / 1e9) and np.allclose(tracked.positions_xyz, p_m[::3])
    board = load_trajectory(f"{log}:/tf", child_frame="board")
    assert board.num_poses == len(t_ns) and np.allclose(board.positions_xyz, [1.0, 2.0, 0.0])
    assert np.allclose(load_trajectory(f"{log}:/tf", child_frame="head").positions_xyz, p_m)


def test_log_errors_name_what_there_is(tmp_path, short_motion):
    log = write_log(tmp_path / "run.mcap", short_motion)
    with pytest.raises(ConfigError) as missing:
        load_trajectory(f"{log}:/gt/eye")
    assert "no topic '/gt/eye'" in str(missing.value)
    assert all(topic in str(missing.value) for topic in ("/gt/head", "/tf", "/tracker/head", "/imu0"))
    with pytest.raises(ConfigError, match=r"carries 2 child frames \(board, head\).*--child-frame"):
        load_trajectory(f"{log}:/tf")
    with pytest.raises(ConfigError, match="no child frame 'eye'; it carries: board, head"):
        load_trajectory(f"{log}:/tf", child_frame="eye")
    with pytest.raises(ConfigError, match=r"/imu0 holds no poses \(it holds ImuSample\)"):
        load_trajectory(f"{log}:/imu0")
    pose_topics = r"say which topic.*it has no /vio/pose.*/gt/head \(foxglove.FrameTransform\)"
    with pytest.raises(ConfigError, match=pose_topics):
        load_trajectory(str(log), default_topic="/vio/pose")
    assert resolve_source(str(log), default_topic="/gt/head").topic == "/gt/head"


# --- the command -------------------------------------------------------------------------------------------


@pytest.fixture
def logs(tmp_path, motion):
    """An estimate log with ``/vio/pose`` (moved, noisy) and a ground-truth log with ``/gt/head``."""
    truth = write_log(tmp_path / "truth.mcap", motion)
    estimate = moved(motion, R_OFFSET, T_OFFSET_M, noise_m=0.01)
    path = tmp_path / "run.derived.mcap"
    with LogWriter(path) as writer:
        for t, p, q in zip(motion[0], estimate.positions_xyz, estimate.orientations_quat_wxyz):
            writer.write("/vio/pose", FrameTransform(int(t), "vio_world", "imu", tuple(p), tuple(np.roll(q, -1))))
    return path, truth


def test_the_command_prints_and_writes_the_figures_of_evaluate(tmp_path, logs, capsys):
    estimate_log, truth_log = logs
    out = tmp_path / "eval"
    code = main(["evaluate", str(estimate_log), "--ground-truth", f"{truth_log}:/gt/head", "--out", str(out),
                 "--plot", "--rpe-delta", "2"])
    printed = capsys.readouterr().out
    assert code == 0
    expected = evaluate(load_trajectory(f"{estimate_log}:/vio/pose"), load_trajectory(f"{truth_log}:/gt/head"),
                        rpe_delta=2.0)
    assert expected.summary_line() in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["poses"] == expected.poses == RATE_HZ * DURATION_S
    assert summary["ape"]["translation_m"] == pytest.approx(expected.ape_translation_m.as_dict(), rel=1e-12)
    assert summary["rpe"]["rotation_deg"] == pytest.approx(expected.rpe_rotation_deg.as_dict(), rel=1e-12)
    assert summary["ape"]["translation_m"]["rmse"] == pytest.approx(np.sqrt(3) * 0.01, rel=0.05)
    assert np.allclose(summary["alignment"]["R"], R_OFFSET.as_matrix(), atol=2e-3)
    assert summary["inputs"]["estimate"] == {"path": str(estimate_log), "topic": "/vio/pose"}  # the default topic
    assert summary["inputs"]["reference"] == {"path": str(truth_log), "topic": "/gt/head"}
    assert summary["inputs"]["options"]["align"] == "se3" and summary["inputs"]["options"]["rpe_delta"] == 2.0
    assert summary["gazerig_version"]
    for png in ("trajectories.png", "ape.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_command_takes_files_and_prints_json(tmp_path, motion, capsys):
    t_ns, p_m, R = motion
    q = R.as_quat()
    gt = tmp_path / "gt.txt"
    gt.write_text("".join(f"{t * 1e-9:.9f} " + " ".join(f"{v:.9f}" for v in (*p, *qq)) + "\n"
                          for t, p, qq in zip(t_ns, p_m, q)))
    est = tmp_path / "est.txt"
    shifted = p_m + [0.0, 0.0, 0.25]
    est.write_text("".join(f"{t * 1e-9:.9f} " + " ".join(f"{v:.9f}" for v in (*p, *qq)) + "\n"
                           for t, p, qq in zip(t_ns, shifted, q)))
    assert main(["evaluate", str(est), "--ground-truth", str(gt), "--align", "none", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ape"]["translation_m"]["mean"] == pytest.approx(0.25, abs=1e-6)
    assert summary["alignment"]["method"] == "none" and summary["inputs"]["estimate"]["topic"] is None


def test_bad_input_is_exit_code_2_and_one_line(tmp_path, logs, capsys):
    estimate_log, truth_log = logs
    code = main(["evaluate", str(truth_log), "--ground-truth", f"{truth_log}:/gt/head"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("gazerig: error: ") and "no /vio/pose" in err and "/gt/head" in err
    code = main(["evaluate", str(estimate_log), "--ground-truth", f"{truth_log}:/tf"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--child-frame" in err
    assert main(["evaluate", str(estimate_log), "--ground-truth", f"{truth_log}:/tf", "--child-frame", "head",
                 "--json"]) == 0
    capsys.readouterr()
    code = main(["evaluate", str(estimate_log), "--ground-truth", str(truth_log) + ":/gt/head", "--plot"])
    assert code == 2 and "--out" in capsys.readouterr().err


# --- real data ----------------------------------------------------------------------------------------------


@pytest.mark.external
def test_euroc_ground_truth_against_itself_perturbed(shared_data):
    path = shared_data / "euroc" / "V1_01_easy_groundtruth.csv"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    table = np.loadtxt(path, delimiter=",", comments="#")
    truth = load_trajectory(str(path))
    assert file_format(path) == "euroc" and truth.num_poses == len(table) == 2895
    assert np.allclose(truth.orientations_quat_wxyz, table[:, 4:8]) and np.allclose(truth.positions_xyz, table[:, 1:4])
    t_ns = table[:, 0].astype(np.int64)
    R_world_imu = Rotation.from_quat(np.roll(table[:, 4:8], -1, axis=1))  # w-first in the file
    sigma_m, tilt = 0.005, Rotation.from_rotvec([0.0, np.radians(1.5), 0.0])
    noise = sigma_m * np.random.default_rng(7).standard_normal((len(t_ns), 3))
    p_est = R_OFFSET.inv().apply(table[:, 1:4] + noise - T_OFFSET_M)
    estimate = as_trajectory(t_ns, p_est, R_OFFSET.inv() * R_world_imu * tilt)
    result = evaluate(estimate, truth, align="se3")
    assert result.poses == 2895 and result.duration_s == pytest.approx((t_ns[-1] - t_ns[0]) * 1e-9, abs=1e-3)
    assert result.ape_translation_m.rmse == pytest.approx(np.sqrt(3) * sigma_m, rel=0.05)
    assert result.ape_rotation_deg.mean == pytest.approx(1.5, abs=0.05)
    assert np.allclose(result.alignment.R, R_OFFSET.as_matrix(), atol=2e-3)
    assert np.allclose(result.alignment.t_m, T_OFFSET_M, atol=5e-3)
