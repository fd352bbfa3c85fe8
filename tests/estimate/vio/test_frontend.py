"""estimate.vio.frontend: the feature tracker on rendered frames of the simulated lab.

The SLAM rig's fisheye (:class:`drivers.sim.cameras.KannalaBrandtCamera`) looks into the textured
room (:func:`drivers.sim.render.room_texture`) while it moves 0.29 m and turns 8 deg about the
vertical and 4 deg up over 12 frames, ~6 px of image motion a frame. The truth the tracks are
held to is the camera's known motion: tracked rays must satisfy the epipolar constraint of the
*true* relative pose (which checks the KLT tracking and the undistortion together), and tracks
that start on a poster corner must move as that corner's projection does.

Epipolar errors are angles between a ray and the true epipolar plane, times the focal length,
so they read as pixels at the image centre whatever the ray's angle off the axis (the normalised
plane stretches a fisheye's rim by 1 / cos^2 theta). The bounds are a few times what was
measured: per frame pair a median of ~0.08 px and a 95th percentile of ~0.4 px; over the whole
sequence (KLT drift adds up) ~0.25 and ~1.0 px.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.frames import invert_transform, make_transform
from acquire.messages import CameraCalibration, Keypoints
from drivers.sim.cameras import KannalaBrandtCamera, PinholeCamera
from drivers.sim.render import observe_landmarks, render_image, room_texture, texture_landmarks
from drivers.sim.room import KinectIntrinsics, default_room
from estimate.vio.frontend import (
    FeatureTracker,
    FrontendSettings,
    epipolar_inliers,
    ray_angles_deg,
    track_forward_backward,
    undistort_points,
)
from estimate.vio.inputs import FeatureFrame

ROOM = default_room()
TEXTURE = room_texture(ROOM, np.random.default_rng(1))
LANDMARK_IDS, LANDMARKS = texture_landmarks(TEXTURE)
FISHEYE = KannalaBrandtCamera()
CALIBRATION = FISHEYE.as_calibration_record(0, "slam_cam")
FRAME_NS = 33_333_333  # 30 Hz
N_FRAMES = 12


def pose(position, yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    """``T_world_cam`` of a camera at ``position`` looking along +z (into the room), turned by
    ``yaw_deg`` about world up, then pitched (positive: up) about its own x."""
    R = (Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix() @ np.diag([-1.0, -1.0, 1.0])
         @ Rotation.from_euler("x", pitch_deg, degrees=True).as_matrix())
    return make_transform(R, position)


def sequence_poses(n: int = N_FRAMES) -> list[np.ndarray]:
    """A standing subject's slow step sideways while looking round: 0.29 m, 8 deg yaw, 4 deg pitch."""
    start, step = np.array([0.3, 1.6, 1.0]), np.array([-0.25, 0.03, 0.15])
    return [pose(start + s * step, yaw_deg=8.0 * s, pitch_deg=-15.0 + 4.0 * s) for s in np.linspace(0.0, 1.0, n)]


POSES = sequence_poses()


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    return [render_image(ROOM, TEXTURE, FISHEYE, T, mono=True) for T in POSES]


@pytest.fixture(scope="module")
def tracked(images):
    tracker = FeatureTracker(CALIBRATION)
    return [tracker.track(k * FRAME_NS, image) for k, image in enumerate(images)]


def epipolar_error_px(xy0: np.ndarray, xy1: np.ndarray, T_world_cam0, T_world_cam1, focal_px: float) -> np.ndarray:
    """Angle between each ray ``xy1`` and the epipolar plane of ``xy0`` under the true motion, times
    ``focal_px``. ``X1 = R X0 + t`` (``T_cam1_cam0``), ``E = [t]x R`` with ``t`` made a unit vector."""
    T_cam1_cam0 = invert_transform(T_world_cam1) @ T_world_cam0
    R, t = T_cam1_cam0[:3, :3], T_cam1_cam0[:3, 3] / np.linalg.norm(T_cam1_cam0[:3, 3])
    E = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]]) @ R
    rays0, rays1 = np.c_[xy0, np.ones(len(xy0))], np.c_[xy1, np.ones(len(xy1))]
    normals = rays0 @ E.T  # the epipolar planes' normals in camera 1
    sine = np.abs(np.sum(rays1 * normals, axis=1)) / np.linalg.norm(rays1, axis=1) / np.linalg.norm(normals, axis=1)
    return np.arcsin(np.clip(sine, 0.0, 1.0)) * focal_px


def shared(frame0, frame1) -> tuple[np.ndarray, np.ndarray]:
    _, a, b = np.intersect1d(frame0.ids, frame1.ids, return_indices=True)
    return a, b


# --------------------------------------------------------------------------------------------
# tracking a rendered sequence


def test_tracks_persist_with_stable_ids(tracked):
    issued = -1
    for k, frame in enumerate(tracked):
        assert len(frame.ids) >= 0.95 * FrontendSettings().max_features  # the posters give corners enough
        assert np.all(np.diff(frame.ids) > 0)  # unique, and in increasing order
        assert frame.uv_px.shape == frame.xy_norm.shape == (len(frame.ids), 2)
        new = frame.track_lengths == 1
        assert np.all(frame.ids[new] > issued)  # new tracks get ids never used before
        issued = max(issued, int(frame.ids.max()))
        if k == 0:
            assert new.all()
            continue
        a, b = shared(tracked[k - 1], frame)
        assert np.array_equal(frame.track_lengths[b], tracked[k - 1].track_lengths[a] + 1)
        assert np.array_equal(np.sort(frame.ids[~new]), frame.ids[b])  # an old id is a track carried on
        # clean frames: forward-backward, the border, the ray angle and RANSAC drop few tracks
        assert len(a) >= 0.95 * len(tracked[k - 1].ids)
    long_lived = np.intersect1d(tracked[0].ids, tracked[-1].ids)
    assert len(long_lived) >= 0.75 * len(tracked[0].ids)  # measured: 129 of 150 over the 11 steps


def test_tracks_satisfy_the_true_epipolar_geometry(tracked):
    focal = FISHEYE.fx
    for k in range(1, len(tracked)):
        a, b = shared(tracked[k - 1], tracked[k])
        error = epipolar_error_px(tracked[k - 1].xy_norm[a], tracked[k].xy_norm[b], POSES[k - 1], POSES[k], focal)
        assert np.median(error) < 0.25 and np.percentile(error, 95) < 1.0 and error.max() < 2.5, k
    a, b = shared(tracked[0], tracked[-1])
    error = epipolar_error_px(tracked[0].xy_norm[a], tracked[-1].xy_norm[b], POSES[0], POSES[-1], focal)
    assert len(a) > 100 and np.median(error) < 0.6 and np.percentile(error, 95) < 2.0


def test_the_epipolar_check_sees_a_wrong_camera_model(tracked):
    """The same pixels undistorted as if the lens were a pinhole break the true geometry: the check
    above does test the undistortion."""
    pinhole = CameraCalibration(0, "slam_cam", 640, 480, "plumb_bob", (0.0,) * 5, CALIBRATION.K)
    a, b = shared(tracked[0], tracked[-1])
    xy0, xy1 = (undistort_points(f.uv_px[i], pinhole) for f, i in ((tracked[0], a), (tracked[-1], b)))
    error = epipolar_error_px(xy0, xy1, POSES[0], POSES[-1], FISHEYE.fx)
    assert np.median(error) > 2.0


def test_tracks_from_poster_corners_follow_their_projections(tracked):
    """A track that starts on a landmark (a poster corner) moves as the landmark's projection does."""
    first, last = tracked[0], tracked[-1]
    ids0, uv0 = observe_landmarks(ROOM, FISHEYE, POSES[0], LANDMARK_IDS, LANDMARKS)
    ids1, uv1 = observe_landmarks(ROOM, FISHEYE, POSES[-1], LANDMARK_IDS, LANDMARKS)
    distance, nearest = cKDTree(uv0).query(first.uv_px)
    on_corner = distance < 1.5  # Shi-Tomasi corners land within a pixel of the rendered corner
    where1 = dict(zip(ids1.tolist(), uv1))
    last_uv = dict(zip(last.ids.tolist(), last.uv_px))
    errors = []
    for track_id, uv_start, landmark in zip(first.ids[on_corner], first.uv_px[on_corner], nearest[on_corner]):
        if int(track_id) in last_uv and int(ids0[landmark]) in where1:
            moved = last_uv[int(track_id)] - uv_start
            errors.append(np.linalg.norm(moved - (where1[int(ids0[landmark])] - uv0[landmark])))
    errors = np.array(errors)
    assert len(errors) > 50  # measured: 91, each moving ~30-70 px
    assert np.median(errors) < 1.0 and np.percentile(errors, 90) < 2.5


def test_a_pinhole_camera_is_tracked_too():
    """plumb_bob: the Kinect's pinhole, two frames 1 deg and 2 cm apart."""
    camera = PinholeCamera.from_kinect(KinectIntrinsics())
    calibration = camera.as_calibration_record(0, "kinect")
    T0, T1 = pose([0.3, 1.6, 1.0], pitch_deg=-10.0), pose([0.28, 1.6, 1.01], yaw_deg=1.0, pitch_deg=-10.0)
    tracker = FeatureTracker(calibration)
    f0, f1 = (tracker.track(k * FRAME_NS, render_image(ROOM, TEXTURE, camera, T)) for k, T in enumerate((T0, T1)))
    a, b = shared(f0, f1)
    assert len(a) >= 0.9 * len(f0.ids) > 100
    error = epipolar_error_px(f0.xy_norm[a], f1.xy_norm[b], T0, T1, camera.fx)
    assert np.median(error) < 0.25 and np.percentile(error, 95) < 1.0


# --------------------------------------------------------------------------------------------
# outliers


def test_a_track_dragged_off_its_epipolar_line_is_rejected(images, tracked):
    """Frame 1 with the frame-0 neighbourhoods of a few tracks pasted 8 px off their epipolar lines:
    KLT follows most of them there and back without fault, so only the RANSAC can tell."""
    first, second = tracked[0], tracked[1]
    a, b = shared(first, second)
    centre = np.hypot(*(first.uv_px[a] - [FISHEYE.cx, FISHEYE.cy]).T) < 150
    chosen = []  # well apart, so the pasted patches do not overlap
    for i in np.flatnonzero(centre):
        if all(np.abs(first.uv_px[a[i]] - first.uv_px[a[j]]).max() > 60 for j in chosen):
            chosen.append(i)
    assert len(chosen) >= 6
    image, half = images[1].copy(), 15
    for i in chosen[:6]:
        u0, v0 = np.round(first.uv_px[a[i]]).astype(int)
        u1, v1 = np.round(second.uv_px[b[i]]).astype(int)
        # of the two 8 px shifts, the one further off the true epipolar line
        shifts = np.array([[8, 0], [0, 8]])
        xy = undistort_points(np.array([u1, v1]) + shifts, CALIBRATION)
        off_line = epipolar_error_px(np.repeat(first.xy_norm[a[i]][None], 2, 0), xy, POSES[0], POSES[1], FISHEYE.fx)
        du, dv = shifts[np.argmax(off_line)]
        assert off_line.max() > 5.0
        image[v1 + dv - half:v1 + dv + half + 1, u1 + du - half:u1 + du + half + 1] = \
            images[0][v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    # the tracks KLT took to the wrong place and the forward-backward check let through
    uv, ok = track_forward_backward(images[0], image, first.uv_px[a])
    dragged = first.ids[a][ok & (np.linalg.norm(uv - second.uv_px[b], axis=1) > 4.0)]
    assert len(dragged) >= 3  # measured: all 6 (a track can stay put where its pyramid's coarse levels win)
    tracker = FeatureTracker(CALIBRATION)
    tracker.track(0, images[0])
    patched = tracker.track(FRAME_NS, image)
    assert not np.isin(dragged, patched.ids).any()
    others = np.setdiff1d(first.ids, dragged)
    assert np.isin(others, patched.ids).mean() > 0.9


def test_forward_backward_drops_tracks_into_a_changed_region(images, tracked):
    first = tracked[0]
    image = images[1].copy()
    u, v = 320, 240
    image[v - 50:v + 50, u - 50:u + 50] = np.random.default_rng(3).integers(0, 256, (100, 100), dtype=np.uint8)
    _, ok = track_forward_backward(images[0], image, first.uv_px)
    inside = np.all(np.abs(first.uv_px - [u, v]) < 35, axis=1)  # the window sees only noise there
    assert inside.sum() >= 3 and not ok[inside].any()
    _, ok_clean = track_forward_backward(images[0], images[1], first.uv_px)
    assert ok_clean.mean() > 0.97 and ok[~inside].mean() > 0.9


def synthetic_pairs(rng, n: int = 200):
    """Normalised points of n world points in two cameras 10 cm and 3 deg apart, with 0.2 px noise."""
    points = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(2.0, 6.0, n)]
    R = Rotation.from_euler("yx", [3.0, -1.0], degrees=True).as_matrix()
    t = np.array([0.1, 0.0, 0.02])
    moved = points @ R.T + t
    noise = rng.normal(0.0, 0.2 / 275.0, (2, n, 2))
    E = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]]) @ R
    return points[:, :2] / points[:, 2:] + noise[0], moved[:, :2] / moved[:, 2:] + noise[1], E


def test_epipolar_ransac_finds_the_outliers():
    rng = np.random.default_rng(11)
    xy0, xy1, E = synthetic_pairs(rng)
    line = np.c_[xy0, np.ones(len(xy0))] @ E.T  # each point's epipolar line in image 2
    across = line[:, :2] / np.linalg.norm(line[:, :2], axis=1, keepdims=True)
    bad = rng.choice(len(xy0), 20, replace=False)
    xy1[bad] += across[bad] * rng.uniform(3.0, 10.0, (20, 1)) / 275.0 * rng.choice([-1, 1], (20, 1))
    keep = epipolar_inliers(xy0, xy1, 1.0 / 275.0)
    assert not keep[bad].any()
    assert np.delete(keep, bad).mean() > 0.97


def test_epipolar_ransac_keeps_everything_it_cannot_judge():
    xy0, xy1, _ = synthetic_pairs(np.random.default_rng(12))
    assert epipolar_inliers(xy0[:7], xy1[:7] + 0.1, 1.0 / 275.0).all()  # fewer than 8 pairs
    assert epipolar_inliers(xy0, xy0, 1.0 / 275.0).all()  # at rest: no motion to estimate
    assert epipolar_inliers(np.zeros((0, 2)), np.zeros((0, 2)), 1.0 / 275.0).shape == (0,)


# --------------------------------------------------------------------------------------------
# keyframes


def test_a_still_camera_gives_a_keyframe_every_max_frames(images):
    settings = FrontendSettings(max_frames_between_keyframes=4)
    tracker = FeatureTracker(CALIBRATION, settings)
    frames = [tracker.track(k * FRAME_NS, images[0]) for k in range(9)]
    assert [f.is_keyframe for f in frames] == [True, False, False, False, True, False, False, False, True]
    assert max(f.parallax_px for f in frames) < 0.01
    assert all(np.array_equal(f.ids, frames[0].ids) for f in frames)  # nothing lost, nothing added
    assert np.array_equal(frames[-1].track_lengths, np.full(len(frames[0].ids), 9))


@pytest.mark.parametrize("max_frames", [4, 100])
def test_a_moving_camera_gives_keyframes_by_parallax(images, tracked, max_frames):
    """The rule, recomputed from the frames; with the default 4 frames the camera's ~3 px a frame
    reaches the parallax in step with the frame count, so a tracker with 100 shows parallax alone."""
    settings = FrontendSettings(max_frames_between_keyframes=max_frames)
    if max_frames != FrontendSettings().max_frames_between_keyframes:
        tracker = FeatureTracker(CALIBRATION, settings)
        tracked = [tracker.track(k * FRAME_NS, image) for k, image in enumerate(images)]
    keyframe, since, by_parallax = tracked[0], 0, 0
    assert keyframe.is_keyframe and keyframe.parallax_px == 0.0
    for frame in tracked[1:]:
        since += 1
        a, b = shared(keyframe, frame)
        parallax = np.mean(np.linalg.norm(frame.uv_px[b] - keyframe.uv_px[a], axis=1))
        assert frame.parallax_px == pytest.approx(parallax)
        expected = (parallax >= settings.min_keyframe_parallax_px or len(a) < len(keyframe.ids) / 2
                    or since >= settings.max_frames_between_keyframes)
        assert frame.is_keyframe == expected
        if frame.is_keyframe:
            by_parallax += parallax >= settings.min_keyframe_parallax_px
            keyframe, since = frame, 0
    assert by_parallax >= 2  # measured: frames 4 and 8, at ~11.5 px


def test_losing_the_tracks_makes_a_keyframe(images):
    settings = FrontendSettings(min_keyframe_parallax_px=1e6, max_frames_between_keyframes=100)
    tracker = FeatureTracker(CALIBRATION, settings)
    tracker.track(0, images[0])
    assert not tracker.track(FRAME_NS, images[0]).is_keyframe
    blank = tracker.track(2 * FRAME_NS, np.full_like(images[0], 128))  # nothing to track or detect
    assert blank.is_keyframe and len(blank.ids) == 0


# --------------------------------------------------------------------------------------------
# outputs, the camera model, bad input


def test_outputs_convert_to_the_vio_inputs(tracked):
    frame = tracked[3]
    features = frame.as_feature_frame()
    assert isinstance(features, FeatureFrame) and features.t_ns == 3 * FRAME_NS
    assert features.ids.dtype == np.int64 and np.array_equal(features.xy_norm, frame.xy_norm)
    assert np.array_equal(features.uv_px, frame.uv_px)  # (the loop closure describes them)
    keypoints = frame.as_keypoints("slam_cam")
    assert isinstance(keypoints, Keypoints)
    assert (keypoints.t_ns, keypoints.ts_device_ns, keypoints.frame_id) == (frame.t_ns, frame.t_ns, "slam_cam")
    assert np.array_equal(keypoints.ids, frame.ids) and np.array_equal(keypoints.uv_px, frame.uv_px)
    with pytest.raises(ValueError):
        frame.ids[0] = -1  # a frame's arrays are read-only: the tracker keeps them


def test_undistortion_matches_the_camera_model():
    uv = np.random.default_rng(5).uniform([0, 0], [639, 479], (500, 2))
    rays = FISHEYE.unproject(uv)
    xy = undistort_points(uv, CALIBRATION)
    np.testing.assert_allclose(xy, rays[:, :2] / rays[:, 2:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ray_angles_deg(xy), np.degrees(np.arccos(rays[:, 2])), atol=1e-9)


def test_the_field_mask_holds_the_border_and_the_ray_angle():
    settings = FrontendSettings(border_px=3, max_ray_angle_deg=70.0)
    mask = FeatureTracker(CALIBRATION, settings).field_mask
    angle = np.degrees(np.arccos(FISHEYE.pixel_rays()[:, 2])).reshape(480, 640)
    v, u = np.mgrid[0:480, 0:640]
    inside = (u >= 3) & (u < 637) & (v >= 3) & (v < 477)
    assert np.array_equal(mask == 255, inside & (angle <= 70.0))
    assert 0.01 < 1 - (mask == 255).mean() < 0.2  # the fisheye's corners, beyond 70 deg


@pytest.mark.parametrize("image, message", [
    (np.zeros((240, 320), np.uint8), "320 x 240 px, the calibration's 640 x 480"),
    (np.zeros((480, 640), np.float32), "float32"),
    (np.zeros((480, 640, 3), np.uint8), "shape (480, 640, 3)"),
    ([[0, 1], [2, 3]], "list"),
], ids=["wrong-size", "wrong-dtype", "colour", "not-an-array"])
def test_bad_images_are_refused(image, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        FeatureTracker(CALIBRATION).track(0, image)


def test_frames_must_come_in_time_order(images):
    tracker = FeatureTracker(CALIBRATION)
    tracker.track(FRAME_NS, images[0])
    with pytest.raises(ConfigError, match="not after the last one"):
        tracker.track(FRAME_NS, images[0])
    with pytest.raises(ConfigError, match="integer nanoseconds"):
        tracker.track(2.5e9, images[0])


def test_unknown_camera_models_and_bad_settings_are_refused():
    calibration = CameraCalibration(0, "cam", 640, 480, "rational_polynomial", (0.0,) * 8, CALIBRATION.K)
    with pytest.raises(ConfigError, match="distortion model 'rational_polynomial'"):
        FeatureTracker(calibration)
    with pytest.raises(ConfigError, match="kannala_brandt needs 4"):
        FeatureTracker(CameraCalibration(0, "cam", 640, 480, "kannala_brandt", (0.1,), CALIBRATION.K))
    with pytest.raises(ConfigError, match="max_features"):
        FrontendSettings(max_features=0)
    with pytest.raises(ConfigError, match="max_ray_angle_deg"):
        FrontendSettings(max_ray_angle_deg=95.0)
    with pytest.raises(ConfigError, match="fb_max_px"):
        FrontendSettings(fb_max_px=-1.0)


def test_the_detector_keeps_min_distance_and_the_longest_tracks(tracked):
    """VINS-Mono's mask: no two features closer than min_distance_px (rounded positions, the
    mask's grid); where two tracks met, the longer one stayed."""
    for frame in tracked:
        uv = np.round(frame.uv_px)
        pairs = cKDTree(uv).query_pairs(FrontendSettings().min_distance_px - 1)
        assert not pairs
    assert tracked[-1].track_lengths.max() == N_FRAMES  # the oldest tracks are still there


def test_the_tracker_is_deterministic(images):
    """Two trackers on the same images give the same tracks (OpenCV's RANSAC is seeded)."""
    one, two = FeatureTracker(CALIBRATION), FeatureTracker(CALIBRATION)
    for k in range(3):
        f1, f2 = one.track(k * FRAME_NS, images[k]), two.track(k * FRAME_NS, images[k])
        assert np.array_equal(f1.ids, f2.ids) and np.allclose(f1.uv_px, f2.uv_px)
