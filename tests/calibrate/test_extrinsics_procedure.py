"""gazerig calibrate extrinsics: OpenCV's real stereo pairs, and the SLAM 3D gaze rig's calibration views by its procedure.

The simulated lab's ``slam3d_calibration`` scenario renders a chessboard (9 x 6, 60 mm) held still
in 12 poses, seen at once by the SLAM fisheye, the glasses' scene camera and the Kinect, each with
its factory ``CameraCalibration`` in the log. ``--rig`` on a copy of the built-in ``slam3d`` rig
takes the topics, models, intrinsics and board from its ``T_slam_cam_scene_cam`` calibration and
writes that file; the rig's frame graph then gives seed-1's ``T_s_e`` (``T_slam_cam_glasses``),
which must match the simulated mounting within 3 of the sigmas the corner noise predicts.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibrate.extrinsics_procedure import pair_views
from calibrate.files import read_calibration
from calibrate.pose_uncertainty import pose_error
from calibrate.views import View
from drivers.sim.catalog import simulate_session
from rigs.cli import main
from rigs.model import load_rig


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("slam3d_calibration")
    log = folder / "calibration.mcap"
    simulate_session("slam3d_calibration", log, seed=3, duration_s=18.0)
    return dict(log=log, folder=folder, truth=_truth(log))


def _truth(log) -> np.ndarray:
    from acquire.log_reader import LogReader

    with LogReader(log) as reader:
        mounting = json.loads(reader.metadata()["ground_truth"]["mounting"])
    m = {k: np.array(v) for k, v in mounting.items()}
    return np.linalg.inv(m["T_head_slam_cam"]) @ m["T_head_glasses"]  # T_slam_cam_glasses


def _copy_of_slam3d(folder, capsys):
    assert main(["rigs", "show", "slam3d", "--yaml"]) == 0
    rig_file = folder / "my_slam3d.yaml"
    rig_file.write_text(capsys.readouterr().out, encoding="utf-8")
    return rig_file


def test_the_rigs_procedure_gives_T_s_e_within_the_corner_noise(session, tmp_path, capsys):
    rig_file = _copy_of_slam3d(tmp_path, capsys)
    assert "T_slam_cam_scene_cam" in load_rig(rig_file).missing_calibrations()
    assert main(["calibrate", "extrinsics", str(session["log"]), "--rig", str(rig_file),
                 "--report", str(tmp_path / "report")]) == 0
    printed = capsys.readouterr().out
    assert "T_slam_cam_scene_cam from 12 simultaneous views" in printed
    assert "the rig's calibration T_slam_cam_scene_cam" in printed
    written = tmp_path / "calibration" / "slam3d" / "T_slam_cam_scene_cam.yaml"
    doc = read_calibration(written)
    assert doc["inputs"]["intrinsics"] == {"slam_cam": "log", "scene_cam": "log"}
    assert doc["cameras"]["slam_cam"]["distortion_model"] == "kannala_brandt"

    rig = load_rig(rig_file)
    assert rig.missing_calibrations().keys() == {"slam_camera_imu", "T_kinect_optitrack"}
    T_s_e = rig.frames.get("slam_cam", "glasses")
    error = pose_error(T_s_e, session["truth"])
    sd = doc["uncertainties"]["T_slam_cam_scene_cam"]["corner_noise"]
    sigma = np.concatenate([np.radians(sd["rotation_sd_deg"]), sd["translation_sd_m"]])
    assert np.all(np.abs(error) < 3 * sigma), (error, sigma)
    assert np.degrees(np.linalg.norm(error[:3])) < 0.1 and np.linalg.norm(error[3:]) < 0.002
    # the views agree as the corners allow (within a small factor: the rendered corners carry some bias)
    assert doc["residuals"]["scatter_ratio"] < 4
    scatter = doc["uncertainties"]["T_slam_cam_scene_cam"]["view_scatter"]
    assert np.allclose(scatter["rotation_sd_deg"], sd["rotation_sd_deg"], rtol=1.0, atol=0.003)
    report = (tmp_path / "report" / "report.md").read_text(encoding="utf-8")
    assert "corner noise" in report and (tmp_path / "report" / "rotation_spread.png").is_file()


def test_command_line_options_win_over_the_rigs(session, tmp_path, capsys):
    rig_file = _copy_of_slam3d(tmp_path, capsys)
    out = tmp_path / "mine.yaml"
    assert main(["calibrate", "extrinsics", str(session["log"]), "--rig", str(rig_file), "--names", "fisheye",
                 "scene", "--out", str(out)]) == 0
    (entry,) = read_calibration(out)["transforms"]
    assert (entry["to"], entry["from"]) == ("fisheye", "scene")
    assert not (tmp_path / "calibration").exists()


def test_cameras_that_move_relative_to_each_other_are_refused(session, tmp_path, capsys):
    """The Kinect is static, the head cameras move: no single T between them."""
    code = main(["calibrate", "extrinsics", str(session["log"]), "--topics", "/kinect/color", "/slam/image",
                 "--names", "kinect", "slam_cam", "--model", "plumb_bob", "--model", "kannala_brandt",
                 "--intrinsics", "log", "--board", "chessboard:9x6:0.06", "--out", str(tmp_path / "k.yaml")])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1
    assert "moved relative to each other" in err and "hold the board still" in err
    assert not (tmp_path / "k.yaml").exists()


def test_rig_mistakes_are_one_line_errors(session, tmp_path, capsys):
    args = ["calibrate", "extrinsics", str(session["log"])]
    assert main([*args, "--rig", "slam3d"]) == 2  # the built-in rig's folder is not the lab's
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gazerig rigs show slam3d --yaml" in err
    rig_file = _copy_of_slam3d(tmp_path, capsys)
    text = rig_file.read_text(encoding="utf-8").replace("      intrinsics: log\n      board", "      intrinsic: log\n"
                                                                                          "      board", 1)
    rig_file.write_text(text, encoding="utf-8")
    assert main([*args, "--rig", str(rig_file)]) == 2
    err = capsys.readouterr().err
    assert "options.intrinsic" in err and "takes no such option" in err and "intrinsics" in err
    assert main(["calibrate", "eyeball", str(session["log"]), "--rig", str(rig_file), "--out",
                 str(tmp_path / "e.yaml")]) == 2
    assert "no calibration of this rig is made by 'gazerig calibrate eyeball'" in capsys.readouterr().err
    assert main([*args, "--topics", "/slam/image", "/glasses/scene", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "missing --board" in capsys.readouterr().err


@pytest.mark.external
def test_the_stereo_extrinsic_is_consistent_across_views(chessboard, tmp_path, capsys):
    out = tmp_path / "stereo.yaml"
    assert main(["calibrate", "extrinsics", str(chessboard / "left*.jpg"), str(chessboard / "right*.jpg"),
                 "--board", "chessboard:9x6:0.025", "--names", "left", "right", "--out", str(out),
                 "--report", str(tmp_path / "report")]) == 0
    assert "T_left_right from 13 simultaneous views" in capsys.readouterr().out
    doc = read_calibration(out)
    (entry,) = doc["transforms"]
    assert (entry["to"], entry["from"]) == ("left", "right")
    # OpenCV's stereo sample: the right camera ~3.33 squares (83 mm) to the left camera's +x, nearly parallel
    assert entry["translation_m"][0] == pytest.approx(0.0833, abs=0.002)
    residuals = doc["residuals"]
    assert doc["inputs"]["simultaneous_views"] == 13
    assert residuals["rotation_rms_deg"] < 0.5 and residuals["translation_rms_m"] < 0.003  # the spread is reported
    # the views scatter a few times what the corners predict: the intrinsics, calibrated from the same views, err too
    assert 1.0 < residuals["scatter_ratio"] < 5.0


def _views(times_ms):
    return [View(str(t), f"v{t}", np.zeros((2, 2), np.uint8), int(t * 1e6)) for t in times_ms]


def test_log_views_pair_by_time_within_the_gap():
    a = _views([0, 100, 200, 300])
    b = _views([3, 104, 230, 301, 302])
    assert pair_views(a, b, max_gap_ns=10_000_000) == [(0, 0), (1, 1), (3, 3)]
    assert pair_views(a, b, max_gap_ns=2_000_000) == [(3, 3)]
    files_a = [View("7", "left07.jpg", a[0].image), View("8", "left08.jpg", a[0].image)]
    files_b = [View("8", "right08.jpg", a[0].image)]
    assert pair_views(files_a, files_b, max_gap_ns=1) == [(1, 0)]
