"""The slam3d session's room anchor: a chessboard both the SLAM fisheye and the Kinect see at the start.

The paper anchors its VIO to the room through it, ``T_kinect_slam_cam,t0 = T_kinect_board @
T_board_slam_cam,t0``. These tests find the board with the project's own detector and PnP
(:mod:`calibrate.boards`, :mod:`calibrate.board_poses`) through the cameras' ``CameraCalibration``
records, and score the poses against the ground truth the session carries.
"""

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.log_reader import LogReader
from calibrate.board_poses import board_pose_pnp, log_intrinsics
from calibrate.boards import detect_board
from drivers.sim.cameras import KannalaBrandtCamera, PinholeCamera
from drivers.sim.catalog import generate_session, load_scenario, simulate_session
from drivers.sim.render import Chessboard, room_texture, texture_landmarks
from drivers.sim.room import KinectIntrinsics, default_room
from drivers.sim.scenario import EPOCH_NS, random_streams
from drivers.sim.slam3d import Slam3dScenario

# first positions (x, z): (1, 1) m, the far row's middle (0, 4) (the board fits between the subject
# and the back wall), a near corner (-2, 0.65) (the board goes over to the Kinect's axis) and a far
# corner (2, 4) (the Kinect's smallest squares)
SEEDS = (0, 6, 12, 14)
DURATION_S = 3.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("anchor")
    paths = {}
    for seed in SEEDS:
        paths[seed] = folder / f"slam3d_{seed}.mcap"
        simulate_session("slam3d", paths[seed], seed=seed, duration_s=DURATION_S)
    return paths


def _ground_truth(reader) -> dict:
    return {k: json.loads(v) for k, v in reader.metadata()["ground_truth"].items()}


def _board(anchor: dict) -> Chessboard:
    return Chessboard(anchor["cols"], anchor["rows"], anchor["square_m"], anchor["margin_m"])


def _transform(pose) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose.quat_xyzw).as_matrix()
    T[:3, 3] = pose.translation_m
    return T


def _session_s(t_ns: int) -> float:
    return (t_ns - EPOCH_NS) / 1e9


def _errors(T_estimate: np.ndarray, T_truth: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error deg)."""
    dR = Rotation.from_matrix(T_estimate[:3, :3].T @ T_truth[:3, :3])
    return float(np.linalg.norm(T_estimate[:3, 3] - T_truth[:3, 3])), float(np.degrees(dR.magnitude()))


def _view_metrics(camera, T_cam_board: np.ndarray, board: Chessboard) -> tuple[float, float, float]:
    """(smallest distance of an inner corner to the image border px, smallest square px, the
    angle between the pattern's normal and the direction to the camera deg)."""
    corners_cam = board.corners_board() @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    uv, valid = camera.project(corners_cam)
    assert valid.all()
    margin = min((uv + 0.5).min(), camera.width - 0.5 - uv[:, 0].max(), camera.height - 0.5 - uv[:, 1].max())
    grid = uv.reshape(board.rows, board.cols, 2)
    square = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                 np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    centre_cam = corners_cam.mean(axis=0)
    facing = -T_cam_board[:3, 2]  # the pattern faces the board's -z
    incidence = np.degrees(np.arccos(facing @ (-centre_cam) / np.linalg.norm(centre_cam)))
    return float(margin), float(square), float(incidence)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_board_stands_where_both_cameras_see_it_whole_while_it_stands(logs, seed):
    """Every 100 Hz ground-truth head pose of the phase (finer than the camera's 30 Hz): all inner
    corners well inside both images, squares of 12 px or more, the board facing both cameras.

    Measured (seeds 0, 6, 12, 14): fisheye corners >= 60 px inside, squares >= 17.5 px, facing
    within 43 deg; Kinect corners >= 54 px inside, squares 13.4-31.2 px (13.4: the far corner
    (2, 4), the board 4.6 m away), facing within 42 deg."""
    with LogReader(logs[seed]) as r:
        truth = _ground_truth(r)
        heads = [g for g in r.records("/gt/head") if _session_s(g.t_ns) <= truth["anchor_board"]["shown_s"][1] + 1e-9]
    anchor = truth["anchor_board"]
    assert anchor["shown_s"] == [0.0, 1.5] and anchor["board"] == "chessboard:7x4:0.15"
    board, T_world_board = _board(anchor), np.array(anchor["T_world_board"])
    T_head_cam = np.array(truth["mounting"]["T_head_slam_cam"])
    assert len(heads) == 151
    fisheye = [_view_metrics(KannalaBrandtCamera(), np.linalg.inv(_transform(g) @ T_head_cam) @ T_world_board, board)
               for g in heads]
    kinect = _view_metrics(PinholeCamera.from_kinect(KinectIntrinsics()),
                           np.linalg.inv(np.array(truth["T_world_kinect"])) @ T_world_board, board)
    margin, square, incidence = np.array(fisheye).T
    assert margin.min() > 15 and square.min() >= 12 and incidence.max() < 50
    assert kinect[0] > 15 and kinect[1] >= 12 and kinect[2] < 50
    assert abs(T_world_board[1, 0]) < 1e-12 and T_world_board[1, 1] == -1  # upright: rows level, columns plumb


def _slam_images(reader, td_s: float) -> dict[float, np.ndarray]:
    """Exposure time (s, rounded to the ms) -> pixels of every /slam/image frame."""
    return {round(_session_s(msg.log_time_ns) - td_s, 3): msg.record.pixels for msg in reader.messages(["/slam/image"])}


@pytest.mark.parametrize("seed", SEEDS)
def test_pnp_on_the_logged_views_recovers_the_board_pose_in_both_cameras_and_the_anchor_chain(logs, seed):
    """Detection + PnP through each camera's logged CameraCalibration, against the ground truth,
    and the paper's chain ``T_kinect_slam_cam,t0 = T_kinect_board @ inv(T_slam_cam_board,t0)``.

    Measured on seeds 0, 6, 12, 14: the Kinect's board 2.1-5.0 m away, 0.5-3.1 mm and 0.05-0.53
    deg off (the far row's boards tilt worst: 14 px squares pin down the out-of-plane angle
    least); the fisheye's 16 views on the 100 Hz ground truth's grid, 0.6-2.1 m away, at most
    2.2 mm and 0.21 deg off; reprojection RMS <= 0.13 px; the chain at t = 0 within 0.7-6.8 mm
    and 0.02-0.54 deg (mostly the Kinect's tilt, carried over the board-to-head distance)."""
    with LogReader(logs[seed]) as r:
        truth = _ground_truth(r)
        images = _slam_images(r, truth["slam_camera"]["camera_imu_time_offset_s"])
        head = {round(_session_s(g.t_ns), 3): _transform(g) for g in r.records("/gt/head")}
        (color, *_) = list(r.records("/kinect/color"))
    anchor = truth["anchor_board"]
    T_world_board, T_head_cam = np.array(anchor["T_world_board"]), np.array(truth["mounting"]["T_head_slam_cam"])
    T_world_kinect = np.array(truth["T_world_kinect"])
    fisheye, kinect = log_intrinsics(logs[seed], "slam_cam"), log_intrinsics(logs[seed], "kinect")
    assert fisheye.model == "kannala_brandt" and kinect.model == "plumb_bob"

    assert color.t_ns == EPOCH_NS
    detection, reason = detect_board(color.pixels, anchor["board"])
    assert detection is not None, reason
    T_kinect_board, rms = board_pose_pnp(detection, kinect)
    position_m, rotation_deg = _errors(T_kinect_board, np.linalg.inv(T_world_kinect) @ T_world_board)
    assert rms < 0.3 and position_m < 0.006 and rotation_deg < 0.8

    on_grid = [t for t in sorted(images) if t in head]
    assert len(on_grid) == 16  # 0, 0.1, ..., 1.5 s
    for exposure_s in on_grid:
        detection, reason = detect_board(images[exposure_s], anchor["board"])
        assert detection is not None, f"{exposure_s} s: {reason}"
        T_cam_board, rms = board_pose_pnp(detection, fisheye)
        T_world_cam = head[exposure_s] @ T_head_cam
        position_m, rotation_deg = _errors(T_cam_board, np.linalg.inv(T_world_cam) @ T_world_board)
        assert rms < 0.3 and position_m < 0.005 and rotation_deg < 0.4, exposure_s
        if exposure_s == 0.0:
            T_kinect_cam = T_kinect_board @ np.linalg.inv(T_cam_board)
            position_m, rotation_deg = _errors(T_kinect_cam, np.linalg.inv(T_world_kinect) @ T_world_cam)
            assert position_m < 0.015 and rotation_deg < 0.8


@pytest.mark.parametrize("seed", SEEDS)
def test_features_only_the_images_are_the_phases_and_the_kinect_shows_the_board_while_it_stands(logs, seed):
    with LogReader(logs[seed]) as r:
        truth = _ground_truth(r)
        images = _slam_images(r, truth["slam_camera"]["camera_imu_time_offset_s"])
        n_features = sum(1 for _ in r.messages(["/slam/features"]))
        colors = {_session_s(c.t_ns): c.pixels for c in r.records("/kinect/color")}
        (board_gt,) = list(r.records("/gt/board"))
    assert sorted(images) == [round(k / 30, 3) for k in range(46)]  # every frame exposed in [0, 1.5] s
    assert n_features == DURATION_S * 30  # the features run on as before
    np.testing.assert_allclose(_transform(board_gt), truth["anchor_board"]["T_world_board"], atol=1e-12)
    assert sorted(colors) == [0.0, 1.0, 2.0]
    assert np.array_equal(colors[0.0], colors[1.0]) and not np.array_equal(colors[1.0], colors[2.0])
    detection, reason = detect_board(colors[2.0], truth["anchor_board"]["board"])
    assert detection is None, "the board is gone after anchor_s"


def _same(a, b) -> bool:
    """Two records equal field by field: arrays by value, the rest by repr (NaN equals NaN, nested
    records compare whole)."""
    def equal(x, y) -> bool:
        if isinstance(x, np.ndarray):
            return isinstance(y, np.ndarray) and np.array_equal(x, y, equal_nan=x.dtype.kind == "f")
        return repr(x) == repr(y)

    return type(a) is type(b) and all(equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


def _by_topic(session) -> dict[str, list]:
    out: dict[str, list] = {}
    for t_ns, topic, record in session.records:
        out.setdefault(topic, []).append((t_ns, record))
    return out


def test_the_anchor_changes_only_the_board_phase_and_hides_the_landmarks_behind_it():
    """The same seed with and without the board: every other stream is the same record for
    record; the phase's features lose exactly the landmarks the board stands in front of."""
    seed = 1
    scenario = Slam3dScenario()
    with_board = generate_session(scenario, seed=seed, duration_s=DURATION_S)
    without = generate_session(Slam3dScenario(anchor_board=False), seed=seed, duration_s=DURATION_S)
    on, off = _by_topic(with_board), _by_topic(without)
    assert set(on) - set(off) == {"/slam/image", "/gt/board"} and set(off) <= set(on)
    assert "anchor_board" not in without.ground_truth
    assert {k: v for k, v in with_board.ground_truth.items() if k != "anchor_board"} == without.ground_truth
    for topic in set(off) - {"/slam/features", "/kinect/color"}:
        assert len(on[topic]) == len(off[topic]) and all(
            t1 == t2 and _same(a, b) for (t1, a), (t2, b) in zip(on[topic], off[topic])), topic

    anchor = with_board.ground_truth["anchor_board"]
    T_board_world = np.linalg.inv(np.array(anchor["T_world_board"]))
    s, margin = anchor["square_m"], anchor["margin_m"]
    texture = room_texture(default_room(), random_streams(seed, scenario.random_parts)["texture"])
    ids, points_world = texture_landmarks(texture)
    head = {t_ns: _transform(g) for t_ns, g in on["/gt/head"]}
    td_ns = int(scenario.camera_imu_time_offset_s * 1e9)
    hidden_total = 0
    for (t_ns, kept), (_, seen) in zip(on["/slam/features"], off["/slam/features"]):
        if _session_s(t_ns - td_ns) > 1.5 + 1e-9:
            assert _same(kept, seen)
            continue
        assert set(kept.ids.tolist()) <= set(seen.ids.tolist())
        np.testing.assert_array_equal(kept.uv_px, seen.uv_px[np.isin(seen.ids, kept.ids)])
        if t_ns - td_ns not in head:
            continue
        origin_board = (T_board_world @ head[t_ns - td_ns] @ scenario.mounting.T_head_slam_cam)[:3, 3]
        p = points_world[np.searchsorted(ids, seen.ids)] @ T_board_world[:3, :3].T + T_board_world[:3, 3]
        f = origin_board[2] / (origin_board[2] - p[:, 2])  # where the sight line meets the board's plane
        x, y = (origin_board[:2] + f[:, None] * (p[:, :2] - origin_board[:2])).T
        behind = ((f > 0) & (f < 1) & (x >= -s - margin) & (x <= anchor["cols"] * s + margin)
                  & (y >= -s - margin) & (y <= anchor["rows"] * s + margin))
        np.testing.assert_array_equal(~np.isin(seen.ids, kept.ids), behind)
        hidden_total += int(behind.sum())
    assert hidden_total > 100, "the board hides part of the room"
    colors_on, colors_off = on["/kinect/color"], off["/kinect/color"]
    assert [t for t, _ in colors_on] == [t for t, _ in colors_off]
    for (t_ns, a), (_, b) in zip(colors_on, colors_off):
        assert np.array_equal(a.pixels, b.pixels) == (_session_s(t_ns) > 1.5)


def test_with_slam_images_the_later_frames_are_the_room_alone():
    seed = 0
    with_board = generate_session(Slam3dScenario(slam_images=True), seed=seed, duration_s=2.0)
    without = generate_session(Slam3dScenario(slam_images=True, anchor_board=False), seed=seed, duration_s=2.0)
    images = {t: r.pixels for t, topic, r in with_board.records if topic == "/slam/image"}
    plain = {t: r.pixels for t, topic, r in without.records if topic == "/slam/image"}
    assert sorted(images) == sorted(plain) and len(images) == 60
    td_ns = int(Slam3dScenario().camera_imu_time_offset_s * 1e9)
    shown = {t: _session_s(t - td_ns) <= 1.5 + 1e-9 for t in images}
    assert sum(shown.values()) == 46
    assert all(np.array_equal(images[t], plain[t]) != shown[t] for t in images)
    later = max(images)
    detection, reason = detect_board(images[later], with_board.ground_truth["anchor_board"]["board"])
    assert detection is None and "no 7x4 chessboard" in reason


def test_the_image_stream_is_declared_as_written():
    """Features only: /slam/image runs for the first anchor_s alone, so no steady rate (None);
    with slam_images it is the camera's 30 Hz; without the board and images there is none."""
    def image_streams(scenario):
        return [s for s in scenario.device_streams()["slam"] if s.stream == "image"]

    (anchor_only,) = image_streams(Slam3dScenario())
    (steady,) = image_streams(Slam3dScenario(slam_images=True))
    assert anchor_only.rate_hz is None and steady.rate_hz == 30.0
    assert image_streams(Slam3dScenario(anchor_board=False)) == []
    assert load_scenario("slam3d_images").scenario.anchor_board


@pytest.mark.parametrize("fields, words", [
    ({"anchor_s": 0.0}, ["anchor_s", "dwell_s = 8.0"]),
    ({"anchor_s": -1.0}, ["anchor_s"]),
    ({"anchor_s": 8.5}, ["anchor_s", "(0, dwell_s"]),
    ({"anchor_s": "long"}, ["anchor_s"]),
    ({"anchor_board": "yes"}, ["anchor_board", "true or false"]),
    ({"anchor_board_cols": 8}, ["must be odd", "8 x 4"]),
    ({"anchor_board_cols": 1, "anchor_board_rows": 4}, ["anchor_board_cols", "integer >= 2"]),
    ({"anchor_board_rows": 4.0}, ["anchor_board_", "rows"]),
    ({"anchor_board_square_m": 0.0}, ["anchor_board_", "square_m"]),
    ({"anchor_board_margin_m": 0.05}, ["anchor_board_margin_m", "half a square", "0.075"]),
])
def test_bad_anchor_fields_are_refused(fields, words):
    with pytest.raises(ConfigError) as error:
        Slam3dScenario(**fields)
    assert all(w in str(error.value) for w in words), str(error.value)


def test_a_board_no_stand_can_show_both_cameras_is_refused_when_the_session_is_drawn(tmp_path):
    for squares_m in (0.02, 0.5):  # too small for the Kinect, too large for the fisheye
        with pytest.raises(ConfigError, match="no stand in front of the subject"):
            generate_session(Slam3dScenario(anchor_board_square_m=squares_m, anchor_board_margin_m=squares_m),
                             seed=0, duration_s=1.0)
    path = tmp_path / "short.yaml"
    path.write_text("base: slam3d\nparameters:\n  anchor_s: 0.0\n")
    with pytest.raises(ConfigError, match="short.yaml: anchor_s"):
        load_scenario(path)
