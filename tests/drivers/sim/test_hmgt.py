"""The HMGT 6D scenario agrees with itself: pupils with eye images, visual axes with eyeball centres,
chessboard views with the 6D-tracker chain, the robot with the NDI, and the slippage with the pupils."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.frames import angle_between_deg, invert_transform, transform_points
from drivers.sim.catalog import SCENARIOS, generate_session
from drivers.sim.eye_camera import HeadsetGeometry, detect_pupil, pupil_ellipse_image
from drivers.sim.eyes import EyeModel
from drivers.sim.hmgt import HmgtScenario, direction_head
from drivers.sim.render import Chessboard
from drivers.sim.scenario import EPOCH_NS
from drivers.sim.twin import SimLabDevice, SimLabSettings
from estimate.pupil import detect_pupil as estimate_pupil

# The whole protocol in 34 s: one eye's alignments, 4 s of nodding and shaking, short dwells, few eye images
# (they cost ~30 ms each).
SHORT = HmgtScenario(board_s=3.0, scene_rate_hz=4.0, eyeball_eyes=("left",), align_s=1.0, move_s=0.5, dwell_s=1.0,
                     reseat_s=2.0, calibration_yaw_deg=(-20.0, 0.0, 20.0), calibration_pitch_deg=(20.0, 0.0, -20.0),
                     validation_points_deg=((-10.0, 10.0),), recalibration_s=2.0, test_points_deg=((10.0, -10.0),),
                     eye_image_rate_hz=2.0, head_axes_s=4.0)
RIG = Path(__file__).parents[3] / "rigs" / "builtin" / "hmgt_6d.yaml"


@pytest.fixture(scope="module")
def session():
    return generate_session(SHORT, seed=1, duration_s=35.0)


def _topic(session, topic):
    return [r for _, t, r in session.records if t == topic]


def _by_time(session, topic):
    return {r.t_ns: r for r in _topic(session, topic)}


def _T(pose):
    """4x4 from a TrackedPose or FrameTransform."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose.quat_xyzw).as_matrix()
    T[:3, 3] = getattr(pose, "position_m", None) or pose.translation_m
    return T


def _gt(session, name):
    return np.array(session.ground_truth[name])


def _settled(target, t_ns, margin_s=0.05):
    t_s = (t_ns - EPOCH_NS) / 1e9
    return target["fixate_s"] + margin_s <= t_s < target["end_s"]


def test_the_rig_files_devices_are_the_scenarios_and_their_twins_serve_its_streams():
    rig = yaml.safe_load(RIG.read_text())
    assert set(SCENARIOS["hmgt_6d"]().device_streams()) == set(rig["devices"])
    topics = {name: {s.topic for s in SimLabDevice(name, SimLabSettings(scenario="hmgt_6d")).streams()}
              for name in rig["devices"]}
    assert topics == {"eye_left": {"image", "pupil", "calibration"}, "eye_right": {"image", "pupil", "calibration"},
                      "scene": {"image", "calibration"}, "trackers": {"tracker0", "tracker1", "pinhole", "gaze_point"},
                      "robot": {"tool"}}


def test_the_protocol_runs_its_phases_in_order(session):
    names = [p["name"] for p in session.ground_truth["phases"]]
    assert names == ["board", "eyeball_centre", "head_axes", "calibration", "validation", "reseat",
                     "recalibration", "test", "rest"]
    images = _topic(session, "/scene/image")
    assert len(images) == 12 and all(i.t_ns < EPOCH_NS + 3e9 for i in images)  # only in the board phase
    # each device stamps with its own clock
    stamps = {d: _topic(session, f"/{d}")[0].ts_device_ns for d in ("eye_left/pupil", "eye_right/pupil",
                                                                      "trackers/tracker0", "robot/tool")}
    assert len(set(stamps.values())) == 4


def test_pupil_keypoints_agree_with_the_pupil_detected_in_the_eye_images(session):
    for side in ("left", "right"):
        pupils = _by_time(session, f"/eye_{side}/pupil")
        errors, blank, confident = [], 0, 0
        for image in _topic(session, f"/eye_{side}/image"):
            found, keypoint = detect_pupil(image.pixels), pupils[image.t_ns]
            assert keypoint.ts_device_ns == image.ts_device_ns  # the same frame
            if len(keypoint.ids) == 0:  # a blink or the headset off: no pupil in the image, or half under a lid
                confident += found is not None and not estimate_pupil(image.pixels).occluded
                blank += 1
                continue
            errors.append(np.linalg.norm(found[0] - keypoint.uv_px[0]))
        assert blank >= 4 and confident <= 1  # the reseat's frames at least; a lid at half the pupil is borderline
        assert len(errors) >= 40
        assert np.max(errors) < 1.0 and np.median(errors) < 0.4  # pupil_noise_px = 0.2 plus the detector's own


def test_the_upper_lids_cover_the_pupil_in_blinks_and_the_detector_rejects_those_frames():
    """20 Hz eye images through blinks (some partial): where the lid hides the pupil the keypoint is empty and the
    detector (estimate.pupil) finds nothing or a low-confidence fit; open, it finds the keypoint's pupil."""
    sc = dataclasses.replace(SHORT, board_s=0.5, eye_image_rate_hz=20.0, blink_rate_per_min=100.0, blink_s=0.3,
                             partial_blink_share=0.5)
    session = generate_session(sc, seed=4, duration_s=4.0)
    pupils, images = _by_time(session, "/eye_left/pupil"), _topic(session, "/eye_left/image")
    hidden, rejected, partly, errors = 0, 0, 0, []
    for image in images:
        found, keypoint = estimate_pupil(image.pixels), pupils[image.t_ns]
        if len(keypoint.ids) == 0:
            hidden += 1
            rejected += found is None or found.occluded
            partly += found is not None and found.occluded  # part of the pupil in view, under the lid
        elif found is not None and not found.occluded:
            errors.append(np.linalg.norm(found.centre_uv_px - keypoint.uv_px[0]))
    assert hidden >= 8 and rejected >= 0.85 * hidden and partly >= 2
    assert len(errors) >= 0.95 * (len(images) - hidden) and np.median(errors) < 0.4


def test_visual_axes_through_pinhole_and_target_meet_at_the_eyeball_centre(session):
    """Lines through the NDI pinhole and gaze-point positions, in Tracker-0's frame, meet near the true
    left eyeball centre (least-squares closest point): no ground truth but the alignment windows' times."""
    t0 = _topic(session, "/trackers/tracker0")
    pinholes, points = _by_time(session, "/trackers/pinhole"), _by_time(session, "/trackers/gaze_point")
    windows = [t for t in session.ground_truth["targets"] if t["phase"] == "eyeball_centre"]
    assert len(windows) == 4 and {w["eye"] for w in windows} == {"left"}
    A, b, directions = np.zeros((3, 3)), np.zeros(3), []
    for window in windows:
        for pose in t0:
            if not _settled(window, pose.t_ns, 0.0):
                continue
            T_tracker0_ndi = invert_transform(_T(pose))
            pin = transform_points(T_tracker0_ndi, np.array(pinholes[pose.t_ns].position_m))
            target = transform_points(T_tracker0_ndi, np.array(points[pose.t_ns].position_m))
            d = (target - pin) / np.linalg.norm(target - pin)
            P = np.eye(3) - np.outer(d, d)
            A, b = A + P, b + P @ pin
            directions.append(d)
    assert len(directions) > 100
    spread = np.degrees(np.arccos(np.clip(np.array(directions) @ np.mean(directions, axis=0) /
                                          np.linalg.norm(np.mean(directions, axis=0)), -1, 1)))
    assert spread.max() > 10  # the lines cross at real angles
    centre = np.linalg.solve(A, b)
    truth = _gt(session, "eyeball_centres_tracker0")[0]
    assert np.linalg.norm(centre - truth) < 0.003
    assert np.linalg.norm(centre - _gt(session, "eyeball_centres_tracker0")[1]) > 0.05  # not the other eye


def test_chessboard_corners_in_the_scene_images_match_the_tracker_chain(session):
    board = Chessboard(**session.ground_truth["board"])
    calibration = _topic(session, "/scene/calibration")[0]
    K = np.array(calibration.K).reshape(3, 3)
    tracker0, tracker1 = _by_time(session, "/trackers/tracker0"), _by_time(session, "/trackers/tracker1")
    T_tracker0_cam, T_board_tracker1 = _gt(session, "T_tracker0_scene_cam"), _gt(session, "T_board_tracker1")
    worst, found = [], 0
    for image in _topic(session, "/scene/image"):
        ok, corners = cv2.findChessboardCorners(image.pixels, (board.cols, board.rows))
        if not ok:
            continue
        found += 1
        corners = cv2.cornerSubPix(image.pixels, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)).reshape(-1, 2)
        T_cam_board = (invert_transform(_T(tracker0[image.t_ns]) @ T_tracker0_cam) @ _T(tracker1[image.t_ns])
                       @ invert_transform(T_board_tracker1))
        p_cam = transform_points(T_cam_board, board.corners_board())
        uv = (p_cam @ K.T)[:, :2] / p_cam[:, 2:]
        error = min(np.linalg.norm(corners - uv, axis=1).max(), np.linalg.norm(corners[::-1] - uv, axis=1).max())
        worst.append(error)
    assert found >= 10
    assert np.max(worst) < 1.5 and np.median(worst) < 1.0  # max over 54 corners; NDI noise ~0.3 px


def test_robot_tool_poses_map_onto_the_ndi_gaze_point_within_the_noise(session):
    T_ndi_robot = invert_transform(_gt(session, "T_world_ndi")) @ _gt(session, "T_world_robot_base")
    T_tool_gaze_point = _gt(session, "T_tool_gaze_point")
    ndi = _by_time(session, "/trackers/gaze_point")
    dp, dr, positions = [], [], []
    for tool in _topic(session, "/robot/tool"):
        if tool.t_ns in ndi:
            predicted = T_ndi_robot @ _T(tool) @ T_tool_gaze_point
            measured = _T(ndi[tool.t_ns])
            dp.append(measured[:3, 3] - predicted[:3, 3])
            dr.append(Rotation.from_matrix(measured[:3, :3] @ predicted[:3, :3].T).magnitude())
            positions.append(predicted[:3, 3])
    assert len(dp) > 400
    assert np.ptp(np.array(positions), axis=0).max() > 0.4  # the target went places
    rms_m = np.sqrt(np.mean(np.sum(np.square(dp), axis=1)))
    assert 0.15e-3 < rms_m < 0.35e-3  # the 0.25 mm 3D RMS of the NDI (the robot's 0.02 mm is negligible)
    assert np.degrees(np.sqrt(np.mean(np.square(dr)))) < 0.08  # 0.05 deg RMS


def test_calibration_targets_are_uniform_in_visual_angle(session):
    """The NDI's gaze-point positions during the dwells, seen from the resting eye, sit on the yaw/pitch grid."""
    T_world_ndi, eye = _gt(session, "T_world_ndi"), _gt(session, "seated_eye_position_world")
    points = _topic(session, "/trackers/gaze_point")
    angles, vectors = [], []
    for target in (t for t in session.ground_truth["targets"] if t["phase"] == "calibration"):
        inside = [p.position_m for p in points if _settled(target, p.t_ns)]
        v = transform_points(T_world_ndi, np.mean(inside, axis=0)) - eye
        angles.append(np.degrees([np.arctan2(v[0], v[2]), np.arctan2(v[1], np.hypot(v[0], v[2]))]))
        vectors.append(v)
    angles = np.array(angles)
    assert len(angles) == 9
    for axis in (0, 1):
        levels = np.unique(np.round(angles[:, axis], 1))
        np.testing.assert_allclose(np.diff(levels), 20.0, atol=0.05)  # equal steps of visual angle
        np.testing.assert_allclose(np.sort(angles[:, axis]).reshape(3, 3) - levels[:, None], 0.0, atol=0.05)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), SHORT.target_distance_m, atol=5e-4)
    # neighbours along a row of equal pitch are equally far apart in visual angle
    for pitch in np.unique(np.round(angles[:, 1])):
        row = sorted((a[0], v) for a, v in zip(angles, vectors) if round(a[1]) == pitch)
        gaps = [angle_between_deg(row[i][1], row[i + 1][1]) for i in range(len(row) - 1)]
        assert gaps[0] == pytest.approx(gaps[1], abs=0.05)
    assert angle_between_deg(direction_head(20.0, 0.0), direction_head(0.0, 0.0)) == pytest.approx(20.0)


def test_after_the_slippage_the_same_visual_axis_gives_another_pupil_position(session):
    gt = session.ground_truth
    eye_model = EyeModel(**gt["eye_model"])
    before = HeadsetGeometry(T_head_eye_cam_left=_gt(session, "T_head_eye_cam_left"),
                             T_head_eye_cam_right=_gt(session, "T_head_eye_cam_right"),
                             T_head_scene_cam=_gt(session, "T_head_scene_cam"))
    np.testing.assert_allclose(before.K, gt["eye_cameras"]["K"])
    T_slip = np.array(gt["slippage"]["T_slip"])
    after = before.slipped(T_slip)
    heads, pupils = _by_time(session, "/gt/head"), _by_time(session, "/eye_left/pupil")
    centre = np.array(gt["eyeball_centres_head"][0])
    checked = {"calibration": 0, "recalibration": 0}
    for target in (t for t in gt["targets"] if t["phase"] in checked):
        for t_ns, pupil in pupils.items():
            if not (t_ns in heads and _settled(target, t_ns) and len(pupil.ids)):
                continue
            T_head_world = invert_transform(_T(heads[t_ns]))
            axis = transform_points(T_head_world, np.array(target["target_world"])) - centre
            axis /= np.linalg.norm(axis)
            uv_before = pupil_ellipse_image(eye_model, "left", axis, before, n_points=24)[0]
            uv_after = pupil_ellipse_image(eye_model, "left", axis, after, n_points=24)[0]
            assert np.linalg.norm(uv_after - uv_before) > 2.0  # the slip moved the eye camera
            worn = uv_before if target["phase"] == "calibration" else uv_after
            assert np.linalg.norm(pupil.uv_px[0] - worn) < 1.0  # 0.2 px noise + interpolation
            checked[target["phase"]] += 1
            break
    assert checked["calibration"] == 9 and checked["recalibration"] == 1
    # Tracker-0 slipped with the headset: the NDI sees it move on the head by T_slip
    T_world_ndi, T_head_tracker0 = _gt(session, "T_world_ndi"), _gt(session, "T_head_tracker0")
    late = [p for p in _topic(session, "/trackers/tracker0") if p.t_ns in heads][-1]
    T_head_tracker0_now = invert_transform(_T(heads[late.t_ns])) @ T_world_ndi @ _T(late)
    np.testing.assert_allclose(T_head_tracker0_now[:3, 3], (T_slip @ T_head_tracker0)[:3, 3], atol=1e-3)
    assert np.linalg.norm(T_head_tracker0_now[:3, 3] - T_head_tracker0[:3, 3]) > 1e-3


def _same(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


def test_the_same_seed_gives_the_same_records():
    tiny = dataclasses.replace(SHORT, board_s=1.0, scene_rate_hz=2.0, eye_image_rate_hz=10.0)
    a, b = (generate_session(tiny, seed=5, duration_s=2.0) for _ in range(2))
    assert len(a.records) == len(b.records) > 1000
    assert all(ra[:2] == rb[:2] and _same(ra[2], rb[2]) for ra, rb in zip(a.records, b.records))
    assert a.ground_truth == b.ground_truth
    c = generate_session(tiny, seed=6, duration_s=2.0)
    assert not all(_same(ra[2], rc[2]) for ra, rc in zip(a.records, c.records) if ra[1] == "/trackers/tracker0")


@pytest.mark.parametrize("field, value", [("eye_image_rate_hz", 7.0), ("dwell_s", 0.2), ("eyeball_eyes", ("middle",)),
                                          ("calibration_yaw_deg", (-40.0, 0.0, 40.0)), ("ndi_noise_m", -1.0),
                                          ("pinhole_distance_m", 0.9), ("clock_jitter_s", {"robot": 1e-5})])
def test_a_bad_parameter_is_a_config_error_naming_it(field, value):
    with pytest.raises(ConfigError, match=field):
        HmgtScenario(**{field: value})
