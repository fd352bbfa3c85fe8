"""The eyeball centre: line intersections, the error-region planning tool, the eyeball frame, and the procedure."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from acquire.errors import CalibrationError
from acquire.frames import angle_between_deg, make_transform, transform_points
from calibrate.eyeball import (closest_point_two_lines, error_region, eyeball_frame, intersect_lines, rotation_axis,
                               sighting_cone)


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _lines_through(centre, n, rng, sd_m=0.0, spread=0.4):
    """n lines through ``centre`` (directions within ~spread rad of +z), displaced across themselves by sd_m."""
    d = _unit(np.column_stack([spread * rng.uniform(-1, 1, (n, 2)), np.ones(n)]))
    along = rng.uniform(0.2, 0.8, n)[:, None] * d
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    offset = sd_m * np.einsum("nij,nj->ni", P, rng.standard_normal((n, 3)))  # sd_m per perpendicular axis
    return centre + along + offset, d * rng.choice([-1.0, 1.0], (n, 1))  # directions of either sign


# --- intersections -----------------------------------------------------------------------------


def test_two_skew_lines_meet_at_the_midpoint_of_their_common_perpendicular():
    point, distance = closest_point_two_lines([0, 0, 0], [1, 0, 0], [5, 3, 1], [0, 2, 0])
    np.testing.assert_allclose(point, [5.0, 0.0, 0.5], atol=1e-12)
    assert distance == pytest.approx(1.0, abs=1e-12)


def test_noise_free_lines_give_the_centre_exactly():
    rng = np.random.default_rng(1)
    centre = np.array([0.03, -0.1, 0.02])
    p, d = _lines_through(centre, 6, rng)
    fit = intersect_lines(p, d)
    np.testing.assert_allclose(fit.point, centre, atol=1e-12)
    assert fit.residuals_m.max() < 1e-12 and fit.sd_m.max() < 1e-10
    two, gap = closest_point_two_lines(p[0], d[0], p[1], d[1])
    np.testing.assert_allclose(two, centre, atol=1e-12)
    assert gap < 1e-12


def test_noisy_lines_land_within_three_sigma_of_their_covariance():
    rng = np.random.default_rng(7)
    centre, sd = np.array([0.0, 0.05, -0.03]), 0.0005
    p, d = _lines_through(centre, 12, rng, sd)
    fit = intersect_lines(p, d)  # sd estimated from the residuals
    assert np.all(np.abs(fit.point - centre) <= 3 * fit.sd_m)
    assert fit.line_sd_m == pytest.approx(sd, rel=0.5)  # 21 degrees of freedom
    assert len(fit.residuals_m) == 12 and fit.rms_m < 3 * sd


def test_the_covariance_is_calibrated_over_many_seeded_trials():
    rng = np.random.default_rng(11)
    sd, trials, n = 0.0005, 300, 6
    inside, s2 = 0, []
    for _ in range(trials):
        centre = rng.uniform(-0.05, 0.05, 3)
        p, d = _lines_through(centre, n, rng, sd)
        known = intersect_lines(p, d, line_sd_m=sd)
        err = known.point - centre
        inside += err @ np.linalg.solve(known.covariance, err) <= chi2.ppf(0.9973, 3)
        s2.append(intersect_lines(p, d).line_sd_m ** 2)
    assert inside / trials >= 0.98  # 99.73 % expected; binomial sd 0.3 %
    # the residual estimate of sd^2 is unbiased: 300 trials x 9 dof -> relative sd of the mean 2.7 %
    assert np.mean(s2) == pytest.approx(sd ** 2, rel=0.1)


def test_nearly_parallel_axes_are_refused_with_what_to_do():
    d = _unit([[0, 0, 1], [0.005, 0, 1], [0, 0.005, 1]])
    p = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]], dtype=float)
    with pytest.raises(CalibrationError, match="nearly parallel: put the targets further apart in angle"):
        intersect_lines(p, d)
    with pytest.raises(CalibrationError, match="nearly parallel"):
        closest_point_two_lines(p[0], d[0], p[1], d[1])
    with pytest.raises(CalibrationError, match="nearly parallel"):
        intersect_lines(p[:2], [[0, 0, 1], [0, 0, -1]])  # exactly parallel, opposite signs


def test_bad_shapes_and_too_few_lines_are_refused():
    with pytest.raises(CalibrationError, match="at least 2 lines"):
        intersect_lines([[0, 0, 0]], [[0, 0, 1]])
    with pytest.raises(CalibrationError, match=r"\(N, 3\)"):
        intersect_lines([[0, 0], [1, 1]], [[0, 1], [1, 0]])
    with pytest.raises(CalibrationError, match="zero direction"):
        intersect_lines([[0, 0, 0], [1, 0, 0]], [[0, 0, 0], [0, 1, 0]])


# --- the planning tool -------------------------------------------------------------------------


def test_the_error_area_shrinks_with_the_angle_and_grows_with_the_hole_diameter():
    angles = [5, 10, 20, 30, 45, 60, 90]
    areas = [error_region(0.002, 0.3, 0.8, a).area_m2 for a in angles]
    assert np.all(np.diff(areas) < 0)
    rho = sighting_cone(0.002, 0.3, 0.8).radius_at_eye_m
    assert rho == pytest.approx(0.001 * 0.8 / 0.5)
    np.testing.assert_allclose(areas, [4 * rho ** 2 / np.sin(np.radians(a)) for a in angles])
    along = [error_region(0.002, 0.3, 0.8, a).along_m for a in angles]
    assert np.all(np.diff(along) < 0)
    small, big = error_region(0.001, 0.3, 0.8, 30), error_region(0.003, 0.3, 0.8, 30)
    assert big.area_m2 / small.area_m2 == pytest.approx(9.0)  # the square of the diameter
    assert big.cone.half_angle_rad > small.cone.half_angle_rad
    with pytest.raises(CalibrationError, match="nearly parallel"):
        error_region(0.002, 0.3, 0.8, 0.5)
    with pytest.raises(CalibrationError, match="pinhole distance < target"):
        sighting_cone(0.002, 0.9, 0.8)


@pytest.mark.parametrize("angle_deg", [20.0, 40.0, 90.0])
def test_the_error_region_matches_a_monte_carlo_of_the_two_cones(angle_deg):
    """Points of the axes' plane (eye at the origin) from which both targets are seen through both holes."""
    hole, a, b = 0.002, 0.3, 0.8
    region = error_region(hole, a, b, angle_deg)
    half = np.radians(angle_deg) / 2
    u = np.array([[np.sin(half), 0, np.cos(half)], [-np.sin(half), 0, np.cos(half)]])  # the two axes
    rng = np.random.default_rng(3)
    box = 0.6 * max(region.along_m, region.across_m)
    x = np.column_stack([rng.uniform(-box, box, 400_000), np.zeros(400_000), rng.uniform(-box, box, 400_000)])
    bisector = np.array([0.0, 0.0, 1.0])  # the mean axis; across it is x
    inside = np.ones(len(x), bool)
    for ui in u:
        target, hole_centre = b * ui, a * ui
        w = x - target  # the ray target -> candidate eye, cut by the hole's plane
        s = (b - a) / (w @ -ui)
        hit = target + s[:, None] * w
        inside &= np.linalg.norm(hit - hole_centre, axis=1) <= hole / 2
    area = inside.mean() * (2 * box) ** 2
    assert area == pytest.approx(region.area_m2, rel=0.03)  # MC sd ~0.5 %, the cone-vs-cylinder error < 1 %
    along = np.ptp(x[inside] @ bisector)
    across = np.ptp(x[inside][:, 0])
    assert along == pytest.approx(region.along_m, rel=0.03)
    assert across == pytest.approx(region.across_m, rel=0.03)

    # the least-squares point of the recorded axes when the eye is anywhere on each cone's disc
    n = 2000
    r = region.cone.radius_at_eye_m * np.sqrt(rng.uniform(0, 1, (n, 2)))
    phi = rng.uniform(0, 2 * np.pi, (n, 2))
    errors = []
    for k in range(n):
        offsets = []
        for i, ui in enumerate(u):
            e1 = np.cross(ui, [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            offsets.append(r[k, i] * (np.cos(phi[k, i]) * e1 + np.sin(phi[k, i]) * np.array([0, 1.0, 0])))
        errors.append(intersect_lines(np.array(offsets), u).point)
    errors = np.array(errors)
    assert errors[:, 2].std() == pytest.approx(region.sd_along_m, rel=0.08)  # 2000 samples: sd of sd ~1.6 %
    assert errors[:, 0].std() == pytest.approx(region.sd_across_m, rel=0.08)
    assert errors[:, 1].std() == pytest.approx(region.sd_normal_m, rel=0.08)


# --- the eyeball frame -------------------------------------------------------------------------


def _head_turn(R_ndi_tra0_0, axis_tra0, amplitude_deg, rng, noise_deg=0.05):
    phi = np.radians(amplitude_deg) * np.sin(np.linspace(0, 2 * np.pi, 120))
    n_ndi = R_ndi_tra0_0 @ axis_tra0
    noise = Rotation.from_rotvec(np.radians(noise_deg / np.sqrt(3)) * rng.standard_normal((120, 3)))
    return (noise * Rotation.from_rotvec(phi[:, None] * n_ndi[None]) * Rotation.from_matrix(R_ndi_tra0_0)).as_matrix()


def test_the_eyeball_frame_from_pitch_and_yaw_turns_recovers_the_head_frame():
    rng = np.random.default_rng(5)
    T_tra0_head = make_transform(Rotation.from_euler("xyz", [25.0, -10.0, 5.0], degrees=True), [-0.04, -0.1, -0.03])
    R = T_tra0_head[:3, :3]
    R0 = Rotation.from_euler("zyx", [40, -20, 150], degrees=True).as_matrix()
    pitch = rotation_axis(_head_turn(R0, R[:, 0], 15.0, rng))
    yaw = rotation_axis(_head_turn(R0, R[:, 1], 20.0, rng))
    assert angle_between_deg(pitch.axis * np.sign(pitch.axis @ R[:, 0]), R[:, 0]) < 0.1
    assert angle_between_deg(yaw.axis * np.sign(yaw.axis @ R[:, 1]), R[:, 1]) < 0.1
    assert pitch.range_deg == pytest.approx(30.0, abs=0.5) and pitch.off_axis_rms_deg < 0.1
    centres = transform_points(T_tra0_head, [[0.031, 0, 0], [-0.031, 0, 0]])
    frame = eyeball_frame(centres, -pitch.axis, yaw.axis, R[:, 2] + 0.1 * R[:, 1])  # signs and forward loose
    assert frame.axes_angle_deg == pytest.approx(90.0, abs=0.2)
    np.testing.assert_allclose(frame.T_head_eyeball[:3, 3], T_tra0_head[:3, 3], atol=1e-12)
    err_deg = np.degrees(Rotation.from_matrix(frame.T_head_eyeball[:3, :3].T @ R).magnitude())
    assert err_deg < 0.15


def test_the_eyeball_frame_refuses_what_it_cannot_tell():
    rng = np.random.default_rng(6)
    with pytest.raises(CalibrationError, match="turn it further"):
        rotation_axis(_head_turn(np.eye(3), np.array([1.0, 0, 0]), 1.0, rng))
    with pytest.raises(CalibrationError, match="subject's left"):
        eyeball_frame([[0, 0, 0]], [1, 0, 0], [0, 1, 0], [0, 0, 1])
    with pytest.raises(CalibrationError, match="pitch-only"):
        eyeball_frame([[0.03, 0, 0], [-0.03, 0, 0]], [1, 0, 0], [1, 0.1, 0], [0, 0, 1])


# --- the procedure, end to end on a simulated hmgt_6d session ------------------------------------

FAST = """\
scenario: hmgt_6d_eyeball_fast
base: hmgt_6d
description: hmgt_6d cut down to a short board phase and the eyeball-centre alignments, few images
parameters:
  board_s: 1.0
  scene_rate_hz: 0.5
  eye_image_rate_hz: 1.0
"""


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from acquire.log_reader import LogReader
    from drivers.sim.catalog import simulate_session

    folder = tmp_path_factory.mktemp("eyeball")
    (folder / "fast.yaml").write_text(FAST)
    log = folder / "session.mcap"
    # 1 s board + 8 alignments of 2 s + 8 s of nodding and shaking (the eyeball frame's head movements)
    simulate_session(str(folder / "fast.yaml"), log, seed=3, duration_s=26.0)
    with LogReader(log) as reader:
        truth = {k: json.loads(v) for k, v in reader.metadata()["ground_truth"].items()}
        start_ns = next(reader.messages(["/trackers/tracker0"])).log_time_ns  # session time 0
    return folder, log, truth, start_ns


def test_gazerig_calibrate_eyeball_finds_the_centres_from_the_ndi_poses(session):
    from calibrate.eyeball_procedure import eyeball_centres
    from calibrate.files import read_calibration
    from rigs.cli import main

    folder, log, truth, start_ns = session
    out = folder / "eyeball.yaml"
    assert main(["calibrate", "eyeball", str(log), "--out", str(out), "--report", str(folder / "report")]) == 0
    doc = read_calibration(out)
    assert doc["kind"] == "eyeball" and doc["values"]["frame"] == "tracker0"
    for side, true in zip(("left", "right"), truth["eyeball_centres_tracker0"]):
        centre = np.array(doc["values"]["eyeball_centres_m"][side])
        sd = np.array(doc["uncertainties"]["eyeball_centres_m"][side])
        # NDI noise averaged over ~40 frames per line, 0.3 mm alignment error, axes 20-36 deg apart
        assert np.linalg.norm(centre - true) < 0.002, (side, centre - true)
        assert np.all(sd > 0) and np.all(sd < 0.002)
        assert len(doc["residuals"][side]["per_line_m"]) == 4
        assert max(doc["residuals"][side]["per_line_m"].values()) < 0.002
    entries = {e["from"]: e for e in doc["transforms"]}
    np.testing.assert_allclose(entries["eyeball_left"]["translation_m"], doc["values"]["eyeball_centres_m"]["left"])
    assert (folder / "report" / "report.md").read_text().count("|") > 20
    assert (folder / "report" / "line_residuals.png").exists()

    # the eyeball frame from the nodding and shaking: the head frame (x left, y up, z ahead) at the eyes
    frame = doc["values"]["eyeball_frame"]
    assert frame["measured"] and [m["kind"] for m in frame["movements"]] == ["pitch", "yaw"]
    nod, shake = truth["head_axes"]["nod_s"], truth["head_axes"]["shake_s"]
    for movement, (t0, t1) in zip(frame["movements"], (nod, shake)):
        assert t0 <= movement["t0_s"] < movement["t1_s"] <= t1 and movement["range_deg"] > 25
    T_true = np.array(truth["head_axes"]["T_tracker0_eyeballs"])
    R_found = Rotation.from_quat(entries["eyeballs"]["rotation_xyzw"]).as_matrix()
    # each axis is fitted to ~0.2 deg across its ~30 deg span (NDI noise, the seated sway across it)
    assert np.degrees(Rotation.from_matrix(R_found @ T_true[:3, :3].T).magnitude()) < 1.0
    np.testing.assert_allclose(entries["eyeballs"]["translation_m"], T_true[:3, 3], atol=0.002)
    assert "2 single-axis head movements" in (folder / "report" / "report.md").read_text()

    # the alignments found are the ground truth's, one to one, inside each target's fixation window
    result = eyeball_centres(log)
    targets = [t for t in truth["targets"] if t["phase"] == "eyeball_centre"]
    assert len(result.alignments) == len(targets) == 8
    for found, target in zip(result.alignments, targets):
        t0, t1 = (found.t0_ns - start_ns) / 1e9, (found.t1_ns - start_ns) / 1e9
        assert target["fixate_s"] - 0.1 <= t0 < t1 <= target["end_s"], (target["label"], t0, t1)
        assert result.eyes[target["eye"]].count(found.index) == 1


def test_a_log_without_enough_alignments_is_one_clear_line(session, tmp_path, capsys):
    from drivers.sim.catalog import simulate_session
    from rigs.cli import main

    folder, log, _, _ = session
    short = tmp_path / "short.mcap"
    simulate_session(str(folder / "fast.yaml"), short, seed=3, duration_s=3.0)  # the board and one alignment
    assert main(["calibrate", "eyeball", str(short), "--out", str(tmp_path / "e.yaml")]) == 1
    assert "alignments found" in capsys.readouterr().err
    assert main(["calibrate", "eyeball", str(log), "--out", str(tmp_path / "e.yaml"), "--head", "nope"]) == 2
    assert "/trackers/nope" in capsys.readouterr().err
    assert not (tmp_path / "e.yaml").exists()


def test_without_the_head_movements_the_centres_come_without_a_frame(session, tmp_path, capsys):
    from calibrate.files import read_calibration
    from drivers.sim.catalog import simulate_session
    from rigs.cli import main

    folder, _, _, _ = session
    log = tmp_path / "no_nodding.mcap"
    simulate_session(str(folder / "fast.yaml"), log, seed=3, duration_s=17.0)  # ends with the alignments
    assert main(["calibrate", "eyeball", str(log), "--out", str(tmp_path / "e.yaml")]) == 0
    assert "no eyeball frame: no nodding (pitch only) in the log" in capsys.readouterr().out
    doc = read_calibration(tmp_path / "e.yaml")
    assert doc["values"]["eyeball_frame"]["measured"] is False and "nod then shake" in doc["values"]["eyeball_frame"]["why"]
    assert "eyeballs" not in {e["from"] for e in doc["transforms"]}


def test_the_hmgt_rigs_procedure_writes_the_centres_and_the_frame_into_its_graph(session, tmp_path, capsys):
    from rigs.cli import main
    from rigs.model import load_rig

    _, log, truth, _ = session
    assert main(["rigs", "show", "hmgt_6d", "--yaml"]) == 0
    rig_file = tmp_path / "my_hmgt.yaml"
    rig_file.write_text(capsys.readouterr().out, encoding="utf-8")
    assert main(["calibrate", "eyeball", str(log), "--rig", str(rig_file)]) == 0
    assert "the rig's calibration eyeball_centres" in capsys.readouterr().out
    rig = load_rig(rig_file)
    T = rig.frames.get("tracker0", "eyeballs")
    np.testing.assert_allclose(T[:3, 3], np.array(truth["head_axes"]["T_tracker0_eyeballs"])[:3, 3], atol=0.002)
    np.testing.assert_allclose(rig.frames.get("tracker0", "eyeball_left")[:3, 3], truth["eyeball_centres_tracker0"][0],
                               atol=0.002)
