"""Tests for acquire.frames: SE(3) helpers, dict forms, interpolation, angles and the frame graph.

Ground truth is synthetic and exact, so tolerances are float64 round-off (about 1e-12), not noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire.errors import FrameError
from acquire.frames import (
    FrameGraph,
    angle_between_deg,
    check_transform,
    interpolate_transforms,
    invert_transform,
    make_transform,
    pos_quat_from_transform,
    transform_from_dict,
    transform_from_pos_quat,
    transforms_from_pos_quat,
    transform_points,
    transform_to_dict,
)

ATOL = 1e-12


def random_quat(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random unit quaternion (normalised 4-D Gaussian), scalar last."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_transform(rng: np.random.Generator) -> np.ndarray:
    return make_transform(Rotation.from_quat(random_quat(rng)), rng.uniform(-2.0, 2.0, size=3))


def rot_z(angle_rad: float, t_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t_m
    return T


# --------------------------------------------------------------------------------------------
# SE(3) helpers


def test_inverse_composes_to_identity():
    rng = np.random.default_rng(1)
    for _ in range(50):
        T = random_transform(rng)
        T_inv = invert_transform(T)
        np.testing.assert_allclose(T @ T_inv, np.eye(4), atol=ATOL)
        np.testing.assert_allclose(T_inv @ T, np.eye(4), atol=ATOL)
        np.testing.assert_allclose(T_inv, np.linalg.inv(T), atol=ATOL)


def test_transform_points_single_and_batch_and_inverse():
    rng = np.random.default_rng(2)
    T_world_cam = random_transform(rng)
    p_cam = rng.normal(size=(10, 3))
    p_world = transform_points(T_world_cam, p_cam)
    homogeneous = (T_world_cam @ np.c_[p_cam, np.ones(10)].T).T[:, :3]
    np.testing.assert_allclose(p_world, homogeneous, atol=ATOL)
    np.testing.assert_allclose(transform_points(T_world_cam, p_cam[3]), p_world[3], atol=ATOL)
    assert transform_points(T_world_cam, p_cam[3]).shape == (3,)
    np.testing.assert_allclose(transform_points(invert_transform(T_world_cam), p_world), p_cam, atol=1e-12)
    with pytest.raises(FrameError, match=r"\(3,\) or \(N, 3\)"):
        transform_points(T_world_cam, np.zeros((4, 2)))


def test_pos_quat_round_trip_against_scipy():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = random_quat(rng)
        p = rng.normal(size=3)
        T = transform_from_pos_quat(p, q)
        np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=ATOL)
        np.testing.assert_allclose(T[:3, 3], p, atol=0)
        p2, q2 = pos_quat_from_transform(T)
        np.testing.assert_allclose(p2, p, atol=0)
        assert q2[3] >= 0.0  # canonical sign
        np.testing.assert_allclose(q2, q if q[3] >= 0 else -q, atol=1e-12)


def test_make_transform_accepts_matrix_or_rotation():
    rotation = Rotation.from_euler("xyz", [10, 20, 30], degrees=True)
    T1 = make_transform(rotation, [1, 2, 3])
    T2 = make_transform(rotation.as_matrix(), [1, 2, 3])
    np.testing.assert_array_equal(T1, T2)
    assert T1.dtype == np.float64
    np.testing.assert_array_equal(T1[3], [0, 0, 0, 1])
    with pytest.raises(FrameError, match="one rotation"):
        make_transform(Rotation.from_euler("z", [[1], [2]]), [0, 0, 0])
    with pytest.raises(FrameError, match="3-vector"):
        make_transform(rotation, [1, 2])


# --------------------------------------------------------------------------------------------
# check_transform errors


def test_check_transform_returns_float64():
    T = check_transform(np.eye(4, dtype=int))
    assert T.dtype == np.float64


@pytest.mark.parametrize(
    "T, match",
    [
        (np.eye(3), r"T_world_cam must be a 4x4.*\(3, 3\)"),
        (np.eye(4)[:3], r"T_world_cam must be a 4x4.*\(3, 4\)"),
        (np.full((4, 4), np.nan), "NaN or inf"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "not orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "determinant -1"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], float), "bottom row"),
        ([["a"] * 4] * 4, "must be numeric"),
    ],
)
def test_check_transform_errors(T, match):
    with pytest.raises(FrameError, match=match) as info:
        check_transform(T, "T_world_cam")
    assert "T_world_cam" in str(info.value)


def test_check_transform_rejects_stack_and_tolerates_roundoff():
    with pytest.raises(FrameError, match="single 4x4"):
        check_transform(np.tile(np.eye(4), (2, 1, 1)))
    T = rot_z(0.3)
    T[:3, :3] += 1e-9  # round-off well inside the 1e-6 tolerance
    check_transform(T)


# --------------------------------------------------------------------------------------------
# dict forms


def test_dict_round_trip_quaternion_form():
    rng = np.random.default_rng(4)
    for _ in range(20):
        T = random_transform(rng)
        d = transform_to_dict(T)
        assert set(d) == {"translation_m", "rotation_xyzw"}
        assert all(type(v) is float for v in d["translation_m"] + d["rotation_xyzw"])
        np.testing.assert_allclose(transform_from_dict(d), T, atol=ATOL)


def test_dict_euler_form_matches_scipy():
    d = {"translation_m": [0.1, -0.2, 0.3], "rotation_euler_deg": {"seq": "xyz", "angles": [10, -20, 30]}}
    T = transform_from_dict(d)
    expected = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    np.testing.assert_allclose(T[:3, :3], expected, atol=ATOL)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.3], atol=0)
    np.testing.assert_allclose(transform_from_dict(transform_to_dict(T)), T, atol=ATOL)
    # one-axis sequences work too
    T_z = transform_from_dict({"translation_m": [0, 0, 0], "rotation_euler_deg": {"seq": "z", "angles": [90]}})
    np.testing.assert_allclose(T_z, rot_z(np.pi / 2), atol=ATOL)


def test_dict_matrix_form():
    rng = np.random.default_rng(5)
    T = random_transform(rng)
    np.testing.assert_allclose(transform_from_dict({"matrix": T.tolist()}), T, atol=0)
    np.testing.assert_allclose(transform_from_dict(transform_to_dict(T)), T, atol=ATOL)


@pytest.mark.parametrize(
    "d, match",
    [
        ({"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 1], "scale": 2}, r"unknown key\(s\) \['scale'\]"),
        ({"translation": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 1]}, "unknown key"),
        ({"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 2]}, r"norm 2.*normalise"),
        ({"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0.01, 1]}, "normalise"),
        ({"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 1]}, r"quaternion \[x, y, z, w\]"),
        ({"translation_m": [0, 0], "rotation_xyzw": [0, 0, 0, 1]}, "3-vector"),
        ({"rotation_xyzw": [0, 0, 0, 1]}, "needs translation_m"),
        ({"translation_m": [0, 0, 0]}, "exactly one of"),
        (
            {"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 1],
             "rotation_euler_deg": {"seq": "z", "angles": [0]}},
            "exactly one of",
        ),
        ({"matrix": np.eye(4).tolist(), "translation_m": [0, 0, 0]}, "matrix alone"),
        ({"matrix": np.diag([1, 1, 2, 1]).tolist()}, "not orthonormal"),
        ({"translation_m": [0, 0, 0], "rotation_euler_deg": {"seq": "xyz", "angles": [1, 2]}}, "3 finite angle"),
        ({"translation_m": [0, 0, 0], "rotation_euler_deg": {"seq": "xqz", "angles": [1, 2, 3]}}, "valid axis sequence"),
        ({"translation_m": [0, 0, 0], "rotation_euler_deg": {"seq": "xyz", "angles": [1, 2, 3], "deg": 1}}, "exactly those keys"),
        ([1, 2, 3], "must be a mapping"),
    ],
)
def test_dict_errors(d, match):
    with pytest.raises(FrameError, match=match) as info:
        transform_from_dict(d, name="T_rig_cam")
    assert "T_rig_cam" in str(info.value)


def test_dict_accepts_quaternion_within_tolerance():
    q = np.array([0.0, 0.0, 0.0, 1.0 + 5e-7])
    T = transform_from_dict({"translation_m": [0, 0, 0], "rotation_xyzw": q.tolist()})
    np.testing.assert_allclose(T, np.eye(4), atol=1e-12)


# --------------------------------------------------------------------------------------------
# interpolation


def test_interpolation_at_sample_times_returns_samples():
    rng = np.random.default_rng(6)
    t_ns = np.array([0, 10_000_000, 25_000_000, 40_000_000], dtype=np.int64)
    T_stack = np.stack([random_transform(rng) for _ in t_ns])
    out = interpolate_transforms(t_ns, T_stack, t_ns)
    assert out.shape == (4, 4, 4)
    np.testing.assert_allclose(out, T_stack, atol=1e-12)


def test_interpolation_halfway_is_slerp_midpoint():
    theta0, theta1 = 0.2, 1.4  # rotation about z, so the SLERP midpoint is the mean angle
    t_ns = np.array([1_000_000_000, 3_000_000_000])
    T_stack = np.stack([rot_z(theta0, [0.0, 1.0, 2.0]), rot_z(theta1, [2.0, -1.0, 4.0])])
    out = interpolate_transforms(t_ns, T_stack, [2_000_000_000, 1_500_000_000])
    np.testing.assert_allclose(out[0], rot_z(0.8, [1.0, 0.0, 3.0]), atol=ATOL)
    np.testing.assert_allclose(out[1], rot_z(0.5, [0.5, 0.5, 2.5]), atol=ATOL)


def test_interpolation_takes_short_arc():
    # +170 deg to -170 deg about z: the short way passes through 180, not through 0
    t_ns = np.array([0, 100])
    T_stack = np.stack([rot_z(np.radians(170)), rot_z(np.radians(-170))])
    out = interpolate_transforms(t_ns, T_stack, [50])
    np.testing.assert_allclose(out[0], rot_z(np.pi), atol=ATOL)


def test_interpolation_keeps_resolution_at_epoch_scale():
    t0 = 1_700_000_000_123_456_789  # ~2023 in ns: beyond float64's integer resolution
    t_ns = np.array([t0, t0 + 10], dtype=np.int64)
    T_stack = np.stack([rot_z(0.0, [0, 0, 0]), rot_z(1.0, [10.0, 0, 0])])
    out = interpolate_transforms(t_ns, T_stack, np.array([t0 + 3], dtype=np.int64))
    np.testing.assert_allclose(out[0], rot_z(0.3, [3.0, 0, 0]), atol=ATOL)


def test_interpolation_errors():
    T_stack = np.stack([np.eye(4), np.eye(4)])
    with pytest.raises(FrameError, match=r"outside the sampled range \[100, 200\] ns"):
        interpolate_transforms([100, 200], T_stack, [99])
    with pytest.raises(FrameError, match=r"\[100, 200\]"):
        interpolate_transforms([100, 200], T_stack, [150, 201])
    with pytest.raises(FrameError, match="strictly increasing"):
        interpolate_transforms([200, 100], T_stack, [150])
    with pytest.raises(FrameError, match="strictly increasing"):
        interpolate_transforms([100, 100], T_stack, [100])
    with pytest.raises(FrameError, match="integer nanoseconds"):
        interpolate_transforms([0.1, 0.2], T_stack, [0.15])
    with pytest.raises(FrameError, match="integer nanoseconds"):
        interpolate_transforms([100, 200], T_stack, [150.0])
    with pytest.raises(FrameError, match="at least 2 poses"):
        interpolate_transforms([100], T_stack[:1], [100])
    with pytest.raises(FrameError, match=r"\(N, 4, 4\) with N = len\(t_ns\) = 3"):
        interpolate_transforms([100, 200, 300], T_stack, [150])
    bad = T_stack.copy()
    bad[1, 0, 0] = 2.0
    with pytest.raises(FrameError, match=r"T_stack\[1\].*not orthonormal"):
        interpolate_transforms([100, 200], bad, [150])


# --------------------------------------------------------------------------------------------
# angles


def test_angle_between_known_angles():
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert angle_between_deg(x, y) == pytest.approx(90.0, abs=1e-12)
    assert angle_between_deg(x, 5 * x) == 0.0
    assert angle_between_deg(x, -x) == pytest.approx(180.0, abs=1e-12)
    assert angle_between_deg(x, [1.0, 1.0, 0]) == pytest.approx(45.0, abs=1e-12)
    assert isinstance(angle_between_deg(x, y), float)
    batch = angle_between_deg(np.tile(x, (3, 1)), [[0, 1, 0], [1, 1, 0], [-1, 0, 0]])
    np.testing.assert_allclose(batch, [90.0, 45.0, 180.0], atol=1e-12)
    # (3,) broadcasts against (N, 3)
    np.testing.assert_allclose(angle_between_deg(x, [[0, 0, 2], [3, 0, 0]]), [90.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("eps_rad", [1e-9, 1e-6, 1e-4])
def test_angle_between_is_accurate_near_0_and_180(eps_rad):
    a = np.array([1.0, 0.0, 0.0])
    near_0 = np.array([np.cos(eps_rad), np.sin(eps_rad), 0.0])
    near_180 = np.array([-np.cos(eps_rad), np.sin(eps_rad), 0.0])
    assert angle_between_deg(a, near_0) == pytest.approx(np.degrees(eps_rad), rel=1e-9)
    # 180 - x loses digits relative to eps itself; absolute accuracy is float64 round-off at 180
    assert angle_between_deg(a, near_180) == pytest.approx(180.0 - np.degrees(eps_rad), abs=1e-12)
    # arccos of the dot product would give 0 exactly at 1e-9 rad: the stable formula does not
    assert angle_between_deg(a, near_0) > 0.0


def test_angle_between_errors():
    with pytest.raises(FrameError, match="zero-length"):
        angle_between_deg([0, 0, 0], [1, 0, 0])
    with pytest.raises(FrameError, match=r"index 1"):
        angle_between_deg([[1, 0, 0], [0, 0, 0]], [1, 0, 0])
    with pytest.raises(FrameError, match=r"shape \(3,\) or \(N, 3\)"):
        angle_between_deg([1, 0], [1, 0])
    with pytest.raises(FrameError, match="different numbers"):
        angle_between_deg(np.ones((2, 3)), np.ones((3, 3)))


# --------------------------------------------------------------------------------------------
# frame graph


@pytest.fixture
def chain():
    """world <- rig <- cam and rig <- tracker, plus a separate screen <- display island."""
    rng = np.random.default_rng(7)
    T = {name: random_transform(rng) for name in ("world_rig", "rig_cam", "rig_tracker", "screen_display")}
    g = FrameGraph()
    g.add("world", "rig", T["world_rig"])
    g.add("rig", "cam", T["rig_cam"])
    g.add("tracker", "rig", invert_transform(T["rig_tracker"]))  # stored the other way round
    g.add("screen", "display", T["screen_display"])
    return g, T


def test_graph_chaining_equals_product(chain):
    g, T = chain
    np.testing.assert_allclose(g.get("world", "rig"), T["world_rig"], atol=ATOL)
    np.testing.assert_allclose(g.get("world", "cam"), T["world_rig"] @ T["rig_cam"], atol=ATOL)
    np.testing.assert_allclose(g.get("rig", "tracker"), T["rig_tracker"], atol=ATOL)
    T_cam_tracker = invert_transform(T["rig_cam"]) @ T["rig_tracker"]
    np.testing.assert_allclose(g.get("cam", "tracker"), T_cam_tracker, atol=ATOL)
    np.testing.assert_allclose(g.get("world", "tracker"), g.get("world", "cam") @ g.get("cam", "tracker"), atol=ATOL)


def test_graph_inverse_chaining(chain):
    g, _ = chain
    for a, b in [("world", "cam"), ("cam", "tracker"), ("tracker", "world")]:
        np.testing.assert_allclose(g.get(b, a), invert_transform(g.get(a, b)), atol=ATOL)
        np.testing.assert_allclose(g.get(a, b) @ g.get(b, a), np.eye(4), atol=ATOL)
    np.testing.assert_array_equal(g.get("cam", "cam"), np.eye(4))


def test_graph_path_frames_edges_contains(chain):
    g, T = chain
    assert g.path("world", "cam") == ["world", "rig", "cam"]
    assert g.path("cam", "tracker") == ["cam", "rig", "tracker"]
    assert g.path("rig", "rig") == ["rig"]
    assert g.frames == ("world", "rig", "cam", "tracker", "screen", "display")
    assert "cam" in g and "nowhere" not in g
    edges = g.edges()
    assert [(to, frm) for to, frm, _ in edges] == [
        ("world", "rig"), ("rig", "cam"), ("tracker", "rig"), ("screen", "display")
    ]
    np.testing.assert_array_equal(edges[0][2], T["world_rig"])
    # callers cannot corrupt the graph through what it hands out
    edges[0][2][:] = 0.0
    g.get("world", "rig")[:] = 0.0
    np.testing.assert_array_equal(g.get("world", "rig"), T["world_rig"])


def test_graph_add_copies_input():
    g = FrameGraph()
    T = rot_z(0.1, [1, 2, 3])
    g.add("a", "b", T)
    T[:3, 3] = 0.0
    np.testing.assert_array_equal(g.get("a", "b")[:3, 3], [1, 2, 3])


def test_graph_rejects_cycles(chain):
    g, _ = chain
    with pytest.raises(FrameError, match=r"already joined by world <- rig(?s:.*)cycle"):
        g.add("world", "rig", np.eye(4))  # same edge twice
    with pytest.raises(FrameError, match=r"already joined by rig <- world"):
        g.add("rig", "world", np.eye(4))  # its inverse
    with pytest.raises(FrameError, match=r"already joined by cam <- rig <- tracker"):
        g.add("cam", "tracker", np.eye(4))  # closing a triangle
    with pytest.raises(FrameError, match="to itself"):
        g.add("cam", "cam", np.eye(4))
    # joining two separate islands is not a cycle
    g.add("world", "screen", np.eye(4))
    assert g.path("cam", "display") == ["cam", "rig", "world", "screen", "display"]


def test_graph_rejects_bad_transform_and_names():
    g = FrameGraph()
    with pytest.raises(FrameError, match="T_a_b.*determinant"):
        g.add("a", "b", np.diag([1.0, -1.0, 1.0, 1.0]))
    with pytest.raises(FrameError, match="non-empty frame name"):
        g.add("", "b", np.eye(4))
    assert g.frames == ()  # a rejected edge leaves nothing behind


def test_graph_unknown_frame_lists_known(chain):
    g, _ = chain
    with pytest.raises(FrameError, match=r"unknown frame 'camera'.*'world', 'rig', 'cam'"):
        g.get("world", "camera")
    with pytest.raises(FrameError, match="unknown frame 'nowhere'"):
        g.path("nowhere", "cam")


def test_graph_disconnected(chain):
    g, _ = chain
    with pytest.raises(FrameError, match=r"no chain of transforms joins 'cam' and 'display'") as info:
        g.get("cam", "display")
    assert "['display', 'screen']" in str(info.value)


def test_invert_transforms_matches_one_by_one():
    from acquire.frames import invert_transforms

    rng = np.random.default_rng(42)
    stack = np.stack([transform_from_pos_quat(rng.normal(size=3), Rotation.random(random_state=k).as_quat())
                      for k in range(5)])
    np.testing.assert_allclose(invert_transforms(stack), np.stack([invert_transform(T) for T in stack]), atol=1e-12)
    with pytest.raises(FrameError, match=r"\(N, 4, 4\)"):
        invert_transforms(np.eye(4))


def test_a_track_of_positions_and_quaternions_becomes_transforms_at_once():
    rng = np.random.default_rng(7)
    quats = Rotation.random(5, random_state=1).as_quat()
    positions = rng.normal(size=(5, 3))
    T = transforms_from_pos_quat(positions, quats)
    for k in range(5):
        np.testing.assert_allclose(T[k], transform_from_pos_quat(positions[k], quats[k]), atol=1e-12)
    assert transforms_from_pos_quat(np.zeros((0, 3)), np.zeros((0, 4))).shape == (0, 4, 4)
    with pytest.raises(FrameError, match=r"quat_xyzw\[2\] .* not 1"):
        transforms_from_pos_quat(positions, np.vstack([quats[:2], 2 * quats[2:3], quats[3:]]))
    with pytest.raises(FrameError, match="must pair up"):
        transforms_from_pos_quat(positions, quats[:4])
