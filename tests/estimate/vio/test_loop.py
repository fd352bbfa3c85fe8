"""estimate.vio.loop: the loop closure on rendered frames of the simulated lab, against an odometry that drifts.

The camera (the SLAM rig's fisheye) walks a 1.6 m loop in the textured room, looking about, and
comes back to where it began. A stand-in for the back end gives what the smoother would: each
keyframe's pose and the tracked landmarks' points in the odometry's world, both off the truth by a
drift that grows to 1 deg of yaw and 6 cm. The loop closure must recognise the start, verify it,
and take the drift out of the poses that follow.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.frames import make_transform
from drivers.sim.cameras import KannalaBrandtCamera
from drivers.sim.render import observe_landmarks, render_image, room_texture, texture_landmarks
from drivers.sim.room import default_room
from estimate.vio.frontend import FeatureTracker, undistort_points
from estimate.vio.inputs import FeatureFrame
from estimate.vio.loop import LoopClosure, LoopSettings

ROOM = default_room()
TEXTURE = room_texture(ROOM, np.random.default_rng(1))
LANDMARK_IDS, LANDMARKS = texture_landmarks(TEXTURE)
FISHEYE = KannalaBrandtCamera()
CALIBRATION = FISHEYE.as_calibration_record(0, "slam_cam")
FRAME_NS = 100_000_000  # keyframes at 10 Hz
N_FRAMES = 60
# the VIO's world has gravity along -z; the room's frame has y up: the odometry's world is the room turned
T_VIO_ROOM = make_transform(Rotation.from_euler("x", 90.0, degrees=True).as_matrix(), [0.0, 0.0, 0.0])
T_IMU_CAM = make_transform(Rotation.from_euler("xyz", [-90.0, 0.0, -90.0], degrees=True).as_matrix(), [0.02, 0.0, 0.01])
SETTINGS = LoopSettings(min_age_s=3.0, settle_s=0.5)


def T_room_cam(k: int) -> np.ndarray:
    """Round a 0.8 m circle and back to the start, turning the head by up to 12 deg and nodding."""
    s = 2 * np.pi * k / (N_FRAMES - 12)  # the last 12 frames stand at the start again
    s = min(s, 2 * np.pi)
    position = np.array([0.3, 1.6, 1.0]) + 0.4 * np.array([np.sin(s), 0.0, 1.0 - np.cos(s)])
    R = (Rotation.from_euler("y", 12.0 * np.sin(s), degrees=True).as_matrix() @ np.diag([-1.0, -1.0, 1.0])
         @ Rotation.from_euler("x", -15.0 + 5.0 * np.sin(2 * s), degrees=True).as_matrix())
    return make_transform(R, position)


def T_drift(k: int) -> np.ndarray:
    """The odometry's error at frame ``k``: yaw about the vertical and a translation, growing with time."""
    f = k / (N_FRAMES - 1)
    R = Rotation.from_euler("z", 1.0 * f, degrees=True).as_matrix()
    return make_transform(R, f * np.array([0.05, -0.03, 0.01]))


def T_true(k: int) -> np.ndarray:
    """``T_vio_imu`` of frame ``k`` without drift."""
    return T_VIO_ROOM @ T_room_cam(k) @ np.linalg.inv(T_IMU_CAM)


class DriftingBackend:
    """What the loop closure asks of the back end, off the truth by ``T_drift`` (``keyframe_pose``, ``landmarks``)."""

    def __init__(self, scramble_m: float = 0.0, tilt_deg: float = 0.0) -> None:
        self.scramble_m = scramble_m  # landmarks this far off at random: a wrong triangulation
        self.tilt_deg = tilt_deg  # landmarks turned this much about a level axis through the camera
        self._k = 0

    def keyframe_pose(self, t_ns: int) -> np.ndarray:
        self._k = int(round(t_ns / FRAME_NS))
        return T_drift(self._k) @ T_true(self._k)

    def landmarks(self, track_ids) -> dict[int, np.ndarray]:
        ids = np.asarray(list(track_ids), np.int64)
        points = T_VIO_ROOM[:3, :3] @ LANDMARKS[np.searchsorted(LANDMARK_IDS, ids)].T + T_VIO_ROOM[:3, 3:]
        points = (T_drift(self._k)[:3, :3] @ points + T_drift(self._k)[:3, 3:]).T
        points += np.random.default_rng(self._k).normal(0.0, 1.0, points.shape) * self.scramble_m / np.sqrt(3)
        centre = self.keyframe_pose(self._k * FRAME_NS)[:3, 3]
        points = (points - centre) @ Rotation.from_euler("x", self.tilt_deg, degrees=True).as_matrix().T + centre
        return dict(zip(ids.tolist(), points))


@pytest.fixture(scope="module")
def frames() -> list[tuple[FeatureFrame, np.ndarray]]:
    """The keyframes: the landmarks the fisheye sees (0.3 px noise) and its rendered image."""
    rng = np.random.default_rng(3)
    out = []
    for k in range(N_FRAMES):
        T_room_c = T_room_cam(k)
        ids, uv = observe_landmarks(ROOM, FISHEYE, T_room_c, LANDMARK_IDS, LANDMARKS, pixel_noise_px=0.3, rng=rng)
        out.append((FeatureFrame(k * FRAME_NS, ids, undistort_points(uv, CALIBRATION), uv),
                    render_image(ROOM, TEXTURE, FISHEYE, T_room_c, mono=True)))
    return out


def run(frames, backend) -> tuple[LoopClosure, list]:
    field = FeatureTracker(CALIBRATION).field_mask
    closure = LoopClosure(T_IMU_CAM, CALIBRATION, field_mask=field, settings=SETTINGS)
    corrections = []
    for frame, image in frames:
        closure.add_keyframe(frame, image, backend)
        corrections.append(closure.correction)
    return closure, corrections


def test_the_loop_back_at_the_start_takes_the_drift_out(frames):
    closure, corrections = run(frames, DriftingBackend())
    assert closure.loops, "no loop closed"
    first = closure.loops[0]
    print(f"{len(closure.loops)} loops; the first at {first.t_ns * 1e-9:.1f} s to {first.t_old_ns * 1e-9:.1f} s, "
          f"{first.inliers} of {first.matches} matches")
    assert first.inliers >= SETTINGS.min_inliers and all(loop.t_ns - loop.t_old_ns >= 3e9 for loop in closure.loops)
    # before the first loop the odometry stands as it is
    assert all(np.allclose(c, np.eye(4)) for c, (f, _) in zip(corrections, frames) if f.t_ns < first.t_ns)
    # at the end: the corrected pose against the truth, and the drift there (1 deg, 6 cm)
    k = N_FRAMES - 1
    corrected = corrections[-1] @ T_drift(k) @ T_true(k)
    error_m = np.linalg.norm(corrected[:3, 3] - T_true(k)[:3, 3])
    error_deg = np.degrees(Rotation.from_matrix(corrected[:3, :3] @ T_true(k)[:3, :3].T).magnitude())
    drift_m = np.linalg.norm((T_drift(k) @ T_true(k))[:3, 3] - T_true(k)[:3, 3])
    print(f"at the end: drift {drift_m * 100:.1f} cm, 1.0 deg; corrected {error_m * 100:.2f} cm, {error_deg:.3f} deg")
    assert error_m < 0.5 * drift_m and error_deg < 0.7  # measured: 1.9 cm, 0.33 deg


def test_points_that_do_not_fit_close_no_loop(frames):
    """Triangulations 20 cm off: the matches are there, but no PnP finds enough of them agreeing."""
    closure, corrections = run(frames, DriftingBackend(scramble_m=0.2))
    assert not closure.loops and np.allclose(corrections[-1], np.eye(4))


def test_a_relocalisation_tilted_against_the_odometry_closes_no_loop(frames):
    """Points turned 3 deg about a level axis through the camera: the PnP fits them, but its tilt is 3 deg off
    the odometry's, which gravity pins to a fraction of a degree."""
    closure, corrections = run(frames, DriftingBackend(tilt_deg=3.0))
    assert not closure.loops and np.allclose(corrections[-1], np.eye(4)) and len(closure.graph) > 0


class OtherWorldBackend(DriftingBackend):
    """After lost tracking the estimate starts again in a world of its own: the truth moved by ``T_new_vio``."""

    def __init__(self, T_new_vio: np.ndarray) -> None:
        super().__init__()
        self.T_new_vio = T_new_vio

    def keyframe_pose(self, t_ns: int) -> np.ndarray:
        self._k = int(round(t_ns / FRAME_NS))
        return self.T_new_vio @ T_true(self._k)

    def landmarks(self, track_ids) -> dict[int, np.ndarray]:
        ids = np.asarray(list(track_ids), np.int64)
        points = (self.T_new_vio @ T_VIO_ROOM)[:3, :3] @ LANDMARKS[np.searchsorted(LANDMARK_IDS, ids)].T
        return dict(zip(ids.tolist(), (points + (self.T_new_vio @ T_VIO_ROOM)[:3, 3:]).T))


def test_a_new_world_after_lost_tracking_is_located_in_the_world_before(frames):
    """The loop closure of the world before tracking was lost is the map; the new world's keyframes are searched
    for in it by appearance alone (no pose relates the worlds), and the first one recognised gives where the
    new world lies in the old: a turn about the vertical and a shift."""
    field = FeatureTracker(CALIBRATION).field_mask
    before = LoopClosure(T_IMU_CAM, CALIBRATION, field_mask=field, settings=SETTINGS)
    for frame, image in frames[:40]:
        before.add_keyframe(frame, image, DriftingBackend())
    T_new_vio = make_transform(Rotation.from_euler("z", 70.0, degrees=True).as_matrix(), [1.5, -2.0, 0.3])
    after = LoopClosure(T_IMU_CAM, CALIBRATION, field_mask=field, settings=SETTINGS, prior_map=before)
    backend = OtherWorldBackend(T_new_vio)
    for frame, image in frames[44:]:  # back at the start, which the first world saw 4 s before
        after.add_keyframe(frame, image, backend)
        if after.T_map_world is not None:
            break
    assert after.T_map_world is not None and after.located.inliers >= SETTINGS.min_inliers
    # the old world, where the drift had grown by the recognised node's time, is what the poses go back to
    k_new, k_old = round(after.located.t_ns / FRAME_NS), round(after.located.t_old_ns / FRAME_NS)
    expected = T_drift(k_old) @ np.linalg.inv(T_new_vio)
    error_m = np.linalg.norm(after.T_map_world[:3, 3] - expected[:3, 3])
    error_deg = np.degrees(Rotation.from_matrix(after.T_map_world[:3, :3] @ expected[:3, :3].T).magnitude())
    print(f"located at frame {k_new} on frame {k_old} ({after.located.inliers} of {after.located.matches}): "
          f"{error_m * 100:.2f} cm, {error_deg:.3f} deg off")
    assert error_m < 0.02 and error_deg < 0.3 and abs(after.T_map_world[2, 2] - 1.0) < 1e-9  # level
