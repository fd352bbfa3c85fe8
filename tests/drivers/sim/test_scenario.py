"""Simulated sessions: reproducible to the byte, and physically consistent from the log alone."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.log_reader import LogReader
from drivers.sim.imu import BMI055
from drivers.sim.catalog import simulate_session
from drivers.sim.scenario import EPOCH_NS
from drivers.sim.slam3d import Mounting


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "slam3d.mcap"
    simulate_session("slam3d", path, seed=11, duration_s=12.0)
    return path


def test_the_same_seed_gives_the_same_bytes(session, tmp_path):
    again = tmp_path / "again.mcap"
    simulate_session("slam3d", again, seed=11, duration_s=12.0)
    assert again.read_bytes() == session.read_bytes()
    other = tmp_path / "other.mcap"
    simulate_session("slam3d", other, seed=12, duration_s=12.0)
    assert other.read_bytes() != session.read_bytes()


def test_streams_rates_and_ground_truth_are_all_there(session):
    with LogReader(session) as r:
        topics = {t: len(list(r.messages(t, decode=False))) for t in r.topics}
        truth = {k: json.loads(v) for k, v in r.metadata()["ground_truth"].items()}
    assert topics["/slam/imu"] == 12 * 200 and topics["/glasses/imu"] == 12 * 100
    assert topics["/optitrack/head"] == 12 * 120 and topics["/gt/head"] == 12 * 100
    kinds = [seg["kind"] for seg in truth["segments"]]
    assert kinds == ["stand", "walk", "stand"]
    assert topics["/gt/fixation"] == len(truth["fixations"]) == 1  # the paper's protocol: the cross throughout
    assert topics["/kinect/depth"] == 12 and topics["/kinect/points"] == topics["/kinect/calibration"] == 1
    assert set(truth["clocks"]) == {"glasses", "slam", "optitrack", "kinect"}


def _head_rates_from_ground_truth(reader):
    gt = list(reader.records("/gt/head"))
    t_ns = np.array([g.t_ns for g in gt])
    rot = Rotation.from_quat([g.quat_xyzw for g in gt])
    return t_ns, rot


def test_the_slam_imu_agrees_with_the_ground_truth_head_motion(session):
    """Gyro minus the rate the ground-truth poses imply is white noise of the configured density."""
    mount = Mounting()
    R_head_imu = Rotation.from_matrix((mount.T_head_slam_cam @ mount.T_slam_cam_slam_imu)[:3, :3])
    with LogReader(session) as r:
        t_gt, rot = _head_rates_from_ground_truth(r)
        imu = list(r.records("/slam/imu"))
        first_segment_end = EPOCH_NS + 8 * 10**9
    # body rate between consecutive ground-truth poses (100 Hz), in the IMU frame
    keep = t_gt[1:] < first_segment_end
    rates_head = (rot[:-1].inv() * rot[1:]).as_rotvec() / 0.01
    mid_ns = (t_gt[:-1] + t_gt[1:]) // 2
    rates_imu = R_head_imu.inv().apply(rates_head)[keep]
    gyro = np.array([s.gyro_rad_s for s in imu])
    t_imu = np.array([s.t_ns for s in imu])
    predicted = np.stack([np.interp(t_imu, mid_ns[keep], rates_imu[:, k]) for k in range(3)], axis=1)
    inside = (t_imu > mid_ns[keep][0]) & (t_imu < mid_ns[keep][-1])
    residual = gyro[inside] - predicted[inside]
    sigma = BMI055.gyro_noise_rad_s_sqrt_hz * np.sqrt(200.0)  # the SLAM camera's IMU
    np.testing.assert_allclose(np.std(residual, axis=0), sigma, rtol=0.1)
    assert np.all(np.abs(np.mean(residual, axis=0)) < 5 * sigma / np.sqrt(len(residual)))


def test_optitrack_is_the_ground_truth_plus_sub_millimetre_noise(session):
    with LogReader(session) as r:
        gt = {g.t_ns: np.array(g.translation_m) for g in r.records("/gt/head")}
        poses = [p for p in r.records("/optitrack/head") if p.t_ns in gt and p.tracking_valid]
    errors = np.array([np.array(p.position_m) - gt[p.t_ns] for p in poses])
    assert len(errors) > 200
    np.testing.assert_allclose(np.std(errors, axis=0), 0.0002, rtol=0.2)


def test_device_clocks_follow_the_ground_truth_clock_parameters(session):
    """Stamps = offset + t (1 + drift) + white jitter of the configured sd (least squares recovers them)."""
    with LogReader(session) as r:
        clocks = json.loads(r.metadata()["ground_truth"]["clocks"])
        imu = list(r.records("/slam/imu"))
    truth = clocks["slam"]
    t = np.array([s.t_ns - EPOCH_NS for s in imu], dtype=np.float64)
    device = np.array([s.ts_device_ns for s in imu], dtype=np.float64)
    slope, offset = np.polyfit(t, device, 1)
    residual = device - (slope * t + offset)
    jitter_ns = truth["jitter_s"] * 1e9
    assert np.std(residual) == pytest.approx(jitter_ns, rel=0.1)
    slope_se = jitter_ns / np.sqrt(np.sum((t - t.mean()) ** 2))
    assert abs(slope - 1 - truth["drift_ppm"] * 1e-6) < 5 * slope_se
    assert abs(offset / 1e9 - truth["offset_s"]) < 5 * jitter_ns / np.sqrt(len(t)) / 1e9 * 2


def test_bad_requests_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="built-in scenario.*slam3d"):
        simulate_session("nope", tmp_path / "x.mcap")
    with pytest.raises(ConfigError, match="duration"):
        simulate_session("slam3d", tmp_path / "x.mcap", duration_s=0)


def test_the_glasses_gaze_points_at_the_fixation_cross_within_their_accuracy(session):
    """Glasses gaze -> world through the ground-truth head pose and mounting: on the cross."""
    with LogReader(session) as r:
        gt = {g.t_ns: g for g in r.records("/gt/head")}
        (fixation,) = list(r.records("/gt/fixation"))[:1]
        gaze = [g for g in r.records("/glasses/gaze") if g.t_ns in gt and g.gaze_point_3d_valid]
        truth = {k: json.loads(v) for k, v in r.metadata()["ground_truth"].items()}
    T_head_glasses = np.array(truth["mounting"]["T_head_glasses"])
    errors_deg = []
    for g in gaze[:300]:
        pose = gt[g.t_ns]
        R_world_head = Rotation.from_quat(pose.quat_xyzw)
        # seen from the cyclopean eye (the head origin), where the depth error causes no parallax
        origin_world = np.array(pose.translation_m)
        in_head = T_head_glasses[:3, :3] @ np.array(g.gaze_point_3d_m) + T_head_glasses[:3, 3]
        seen = R_world_head.apply(in_head) + pose.translation_m
        wanted = np.array(fixation.translation_m)
        cos = np.dot(seen - origin_world, wanted - origin_world) / (
            np.linalg.norm(seen - origin_world) * np.linalg.norm(wanted - origin_world))
        errors_deg.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    errors_deg = np.array(errors_deg)
    accuracy = truth["glasses_errors"]["accuracy_deg"]
    # binocular averaging of two biased eyes and 0.3 deg noise: within a couple of accuracies
    assert len(errors_deg) > 200 and 0.2 * accuracy < np.median(errors_deg) < 2 * accuracy


def test_the_static_kinect_cloud_lies_on_the_room_through_the_ground_truth_pose(session):
    from drivers.sim.room import KinectDepthNoise, default_room, distance_to_room

    with LogReader(session) as r:
        (cloud,) = list(r.records("/kinect/points"))
        T_world_kinect = np.array(json.loads(r.metadata()["ground_truth"]["T_world_kinect"]))
    assert cloud.frame_id == "kinect" and len(cloud.points_m) > 100_000 and cloud.colors_rgb is not None
    world = cloud.points_m @ T_world_kinect[:3, :3].T + T_world_kinect[:3, 3]
    depth = cloud.points_m[:, 2].astype(np.float64)
    sigma = KinectDepthNoise().sigma_m(depth)
    # axial noise k z^2 plus 1 mm steps, measured along the ray: 5 sigma, for all but edge pixels
    within = distance_to_room(default_room(), world) < 5 * sigma * 1.26 + 1e-3
    assert within.mean() > 0.999


def test_the_2d_gaze_is_the_fixation_cross_in_the_scene_camera(session):
    from drivers.sim.slam3d import SCENE_HALF_FOV_RAD

    with LogReader(session) as r:
        gt = {g.t_ns: g for g in r.records("/gt/head")}
        (fixation,) = list(r.records("/gt/fixation"))[:1]
        gaze = [g for g in r.records("/glasses/gaze") if g.t_ns in gt and g.gaze_point_2d_valid
                and g.t_ns < EPOCH_NS + 8 * 10**9]
        T_head_glasses = np.array(json.loads(r.metadata()["ground_truth"]["mounting"])["T_head_glasses"])
    offsets = []
    for g in gaze:
        pose = gt[g.t_ns]
        R_world_head = Rotation.from_quat(pose.quat_xyzw)
        target_head = R_world_head.inv().apply(np.array(fixation.translation_m) - pose.translation_m)
        x, y, z = T_head_glasses[:3, :3].T @ (target_head - T_head_glasses[:3, 3])
        # glasses frame x left, y up: image u grows to the right, v downwards
        u = 0.5 - x / z / (2 * np.tan(SCENE_HALF_FOV_RAD[0]))
        v = 0.5 - y / z / (2 * np.tan(SCENE_HALF_FOV_RAD[1]))
        offsets.append((g.gaze_point_2d[0] - u, g.gaze_point_2d[1] - v))
    offsets = np.abs(np.array(offsets))
    # ~1 deg of gaze error is ~0.006 of the 82 deg image width and ~0.01 of its 52 deg height
    assert len(offsets) > 100 and np.all(np.median(offsets, axis=0) < [0.02, 0.03])


def test_optitrack_loses_the_body_in_occlusion_bursts():
    from drivers.sim.catalog import generate_session
    from drivers.sim.slam3d import Slam3dScenario

    session = generate_session(Slam3dScenario(slam_features=False, kinect_rate_hz=0.01), seed=4, duration_s=120.0)
    valid = np.array([p.tracking_valid for _, topic, p in session.records if topic == "/optitrack/head"])
    # 6 bursts a minute of 0.25 s: a fraction 1 - exp(-rate * duration) of the time, ~2.5 %
    expected = 1 - np.exp(-6 / 60 * 0.25)
    bursts = np.count_nonzero(np.diff(valid.astype(int)) == -1)
    assert abs((1 - valid.mean()) - expected) < 0.015 and 4 <= bursts <= 25


def test_the_head_moves_smoothly_across_stands_and_walks_so_imus_integrate_through():
    """Strapdown integration of the ideal head IMU over stand -> walk -> stand ends where the head is."""
    from drivers.sim.imu import GRAVITY_WORLD_M_S2, true_imu
    from drivers.sim.slam3d import Slam3dScenario, plan_segments

    segments = plan_segments(Slam3dScenario(), 14.0, np.random.default_rng(8))[:3]
    dt = 1 / 1000
    t_all, gyro, accel, poses = [], [], [], []
    for seg in segments:
        t = np.arange(np.ceil(seg.t0_s / dt), np.ceil(seg.t1_s / dt)) * dt
        g, a = true_imu(seg.trajectory, np.eye(4), t - seg.t0_s)
        t_all.append(t), gyro.append(g), accel.append(a), poses.append(seg.trajectory.transforms_world_head(t - seg.t0_s))
    gyro, accel, poses = np.vstack(gyro), np.vstack(accel), np.concatenate(poses)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 0.01, "no jump between segments"
    R, p, v = Rotation.from_matrix(poses[0, :3, :3]), poses[0, :3, 3].copy(), np.zeros(3)  # starts at rest
    for k in range(len(gyro) - 1):
        R_next = R * Rotation.from_rotvec(0.5 * (gyro[k] + gyro[k + 1]) * dt)
        a0 = R.apply(accel[k]) + GRAVITY_WORLD_M_S2
        a1 = R_next.apply(accel[k + 1]) + GRAVITY_WORLD_M_S2
        p, v, R = p + v * dt + (2 * a0 + a1) / 6 * dt**2, v + 0.5 * (a0 + a1) * dt, R_next
    assert np.linalg.norm(p - poses[-1, :3, 3]) < 0.01
    assert np.degrees((R.inv() * Rotation.from_matrix(poses[-1, :3, :3])).magnitude()) < 0.05


def test_a_segment_cut_to_one_sample_still_gives_its_imu_sample(tmp_path):
    path = tmp_path / "cut.mcap"
    report = simulate_session("slam3d", path, seed=0, duration_s=8.01)  # the walk holds one 100 Hz sample
    assert report.topics["/glasses/imu"] == report.topics["/gt/head"] == 801
    assert report.topics["/slam/imu"] == 1602


def _ground_truth_poses(reader):
    return {g.t_ns: g for g in reader.records("/gt/head")}


def test_slam_features_are_the_landmarks_projected_from_the_true_pose_at_exposure_time(session):
    """Features logged at exposure + t_d land, through the true head pose then, on the landmarks."""
    from drivers.sim.cameras import KannalaBrandtCamera
    from drivers.sim.render import room_texture, texture_landmarks
    from drivers.sim.room import default_room
    from drivers.sim.scenario import random_streams
    from drivers.sim.slam3d import Slam3dScenario

    scenario = Slam3dScenario()
    texture = room_texture(default_room(), random_streams(11, scenario.random_parts)["texture"])
    ids, points_world = texture_landmarks(texture)
    by_id = dict(zip(ids.tolist(), points_world))
    camera, td_ns = KannalaBrandtCamera(), int(scenario.camera_imu_time_offset_s * 1e9)
    with LogReader(session) as r:
        gt = _ground_truth_poses(r)
        frames = [f for f in r.records("/slam/features") if f.t_ns - td_ns in gt]
    assert len(frames) >= 30 and all(len(f.ids) > 200 for f in frames)
    residuals = []
    for frame in frames[::3]:
        pose = gt[frame.t_ns - td_ns]
        T_world_head = np.eye(4)
        T_world_head[:3, :3] = Rotation.from_quat(pose.quat_xyzw).as_matrix()
        T_world_head[:3, 3] = pose.translation_m
        T_cam_world = np.linalg.inv(T_world_head @ scenario.mounting.T_head_slam_cam)
        p_world = np.array([by_id[i] for i in frame.ids.tolist()])
        uv, valid = camera.project(p_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3])
        assert valid.all()
        residuals.append(frame.uv_px - uv)
    residuals = np.concatenate(residuals)
    np.testing.assert_allclose(np.std(residuals, axis=0), scenario.feature_noise_px, rtol=0.05)
    assert np.abs(np.mean(residuals, axis=0)).max() < 0.02


def test_rendered_slam_images_are_the_room_seen_from_the_true_pose(tmp_path):
    """The frame at 0.2 s, while the anchor chessboard stands: the room and the board."""
    from drivers.sim.cameras import KannalaBrandtCamera
    from drivers.sim.catalog import generate_session
    from drivers.sim.render import Chessboard, render_with_board, room_texture
    from drivers.sim.room import default_room
    from drivers.sim.scenario import random_streams
    from drivers.sim.slam3d import Slam3dScenario, plan_segments

    scenario = Slam3dScenario(slam_images=True)
    session = generate_session(scenario, seed=4, duration_s=0.5)
    images = [(t, r) for t, topic, r in session.records if topic == "/slam/image"]
    assert len(images) == 15 and images[0][1].pixels.shape == (480, 640)
    rngs = random_streams(4, scenario.random_parts)
    segment = plan_segments(scenario, 0.5, rngs["subject"])[0]
    t_log, image = images[6]
    exposure_s = (t_log - EPOCH_NS) / 1e9 - scenario.camera_imu_time_offset_s
    T_world_cam = segment.trajectory.transforms_world_head(np.array([exposure_s]))[0] @ scenario.mounting.T_head_slam_cam
    anchor = session.ground_truth["anchor_board"]
    board = Chessboard(anchor["cols"], anchor["rows"], anchor["square_m"], anchor["margin_m"])
    expected = render_with_board(default_room(), room_texture(default_room(), rngs["texture"]), KannalaBrandtCamera(),
                                 T_world_cam, board, np.array(anchor["T_world_board"]))
    assert np.mean(image.pixels == expected) > 0.999
    assert image.pixels.std() > 20  # textured, not blank


def test_the_zr300s_gyro_and_accelerometer_can_run_at_their_own_rates():
    from drivers.sim.catalog import generate_session
    from drivers.sim.slam3d import Slam3dScenario

    scenario = Slam3dScenario(slam_accel_rate_hz=250.0, slam_features=False)
    session = generate_session(scenario, seed=2, duration_s=2.0)
    imu = [r for _, topic, r in session.records if topic == "/slam/imu"]
    gyro = np.array([s.gyro_rad_s for s in imu])
    accel = np.array([s.accel_m_s2 for s in imu])
    has_gyro, has_accel = np.isfinite(gyro).all(axis=1), np.isfinite(accel).all(axis=1)
    assert has_gyro.sum() == 400 and has_accel.sum() == 500 and (has_gyro & has_accel).sum() == 100
    assert len(imu) == 800 == scenario.slam_imu_stream_rate_hz() * 2
    # the accelerometer's white noise scales with its own rate: sd = density * sqrt(250 Hz)
    t = np.array([s.t_ns for s in imu])[has_accel]
    assert np.all(np.diff(t) > 0)
    still = np.abs(np.diff(accel[has_accel], axis=0)).std(axis=0)
    expected = BMI055.accel_noise_m_s2_sqrt_hz * np.sqrt(250.0) * np.sqrt(2)
    np.testing.assert_allclose(still, expected * np.sqrt(1 - 2 / np.pi), rtol=0.2)
