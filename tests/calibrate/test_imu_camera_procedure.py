"""gazerig calibrate imu-camera on a log written with LogWriter: gyro ImuSamples and camera TrackedPoses.

The motion, gyro and camera orientations come from tests/calibrate/test_imu_camera.py's generator
(a drivers.sim HeadTrajectory, simulate_imu with the ZR300's noise and a known bias, 0.05 deg of
rotation noise per 30 Hz camera frame; ``t_imu = t_cam + offset_s``) and so do its noise-derived
sigmas; the log puts both on one session clock (epoch-scale nanoseconds).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from acquire import messages as m
from acquire.log_writer import LogWriter
from calibrate.files import read_calibration
from rigs.cli import main

_spec = importlib.util.spec_from_file_location("_imu_camera_case", Path(__file__).with_name("test_imu_camera.py"))
_case = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_case)
make_case, expected_sigmas, rotation_error_deg = _case.make_case, _case.expected_sigmas, _case.rotation_error_deg

EPOCH_NS = 1_767_225_600_000_000_000


def write_log(path, t_cam, R_world_cam, t_imu, gyro, *, lost=()):
    with LogWriter(path, flush_interval_s=1e6) as writer:
        for t, w in zip(t_imu, gyro):
            writer.write("/slam/imu", m.ImuSample(EPOCH_NS + int(t), int(t), "imu", tuple(w), (0.0, 0.0, 9.81)))
        for k, (t, q) in enumerate(zip(t_cam, R_world_cam.as_quat())):
            writer.write("/cam/pose", m.TrackedPose(EPOCH_NS + int(t), int(t), "world", "cam", (0.1, 0.2, 0.3),
                                                    tuple(q), k not in lost))


@pytest.mark.parametrize("offset_s, seed", [(0.020, 5), (-0.035, 6)])
def test_offset_and_rotation_from_a_log(offset_s, seed, tmp_path, capsys):
    t_cam, R_wc, t_imu, gyro, truth = make_case(seed, offset_s)
    log, out, report = tmp_path / "session.mcap", tmp_path / "imu_cam.yaml", tmp_path / "report"
    write_log(log, t_cam, R_wc, t_imu, gyro, lost={10, 11, 200})
    assert main(["calibrate", "imu-camera", str(log), "--imu-topic", "/slam/imu", "--poses", "/cam/pose",
                 "--out", str(out), "--report", str(report)]) == 0
    assert "t_imu = t_cam + t_offset_s" in capsys.readouterr().out
    _, sigma_t, sigma_r = expected_sigmas(truth)
    doc = read_calibration(out)
    assert doc["kind"] == "imu-camera" and doc["inputs"]["camera_orientations_dropped"] == 3
    values, unc = doc["values"], doc["uncertainties"]
    assert values["t_offset_convention"].startswith("t_imu = t_cam + t_offset_s")
    assert values["t_offset_s"] == pytest.approx(offset_s, abs=5 * sigma_t + 1e-5)
    assert 0.5 * sigma_t < unc["t_offset_s"] < 2 * sigma_t  # the reported 1-sigma matches the injected noise
    (entry,) = doc["transforms"]
    assert (entry["to"], entry["from"]) == ("imu", "cam") and entry["translation_m"] == [0.0, 0.0, 0.0]
    R = Rotation.from_quat(entry["rotation_xyzw"]).as_matrix()
    assert rotation_error_deg(R, truth["R_imu_cam"]) < np.rad2deg(5 * sigma_r)
    assert 0 < unc["rotation_deg"] < np.rad2deg(3 * sigma_r)
    np.testing.assert_allclose(values["gyro_bias_rad_s"], _case.BIAS, atol=2e-3)
    text = (report / "report.md").read_text(encoding="utf-8")
    assert "t_offset_s = " in text
    for name in ("speed_before", "speed_after", "correlation", "residuals"):
        assert (report / f"{name}.png").is_file()


def test_degenerate_logs_are_one_line_errors(tmp_path, capsys):
    t_cam, R_wc, t_imu, gyro, _ = make_case(7, 0.01, axes=(1.0, 0.0, 0.0))  # yaw only
    log = tmp_path / "yaw.mcap"
    write_log(log, t_cam, R_wc, t_imu, gyro)
    args = ["calibrate", "imu-camera", str(log), "--imu-topic", "/slam/imu", "--out", str(tmp_path / "x.yaml")]
    assert main([*args, "--poses", "/cam/pose"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "one axis only" in err and "rotate the rig" in err
    assert main(args) == 2  # no camera orientation source
    assert "--poses" in capsys.readouterr().err
    assert main([*args, "--camera-topic", "/cam/image"]) == 2  # an image topic needs a board and intrinsics
    assert "--intrinsics" in capsys.readouterr().err
    assert main([*args, "--poses", "/slam/imu"]) == 2
    assert "not TrackedPose or FrameTransform" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


SLAM3D_IMU_CAMERA = """\
scenario: slam3d_imu_camera_fast
base: slam3d_imu_camera
description: the camera-IMU recording, 12 s with the camera at 20 Hz, for a fast test
duration_s: 12
parameters:
  camera_rate_hz: 20.0
"""


@pytest.fixture(scope="module")
def imu_camera_log(tmp_path_factory):
    import json

    from acquire.log_reader import LogReader
    from drivers.sim.catalog import simulate_session

    folder = tmp_path_factory.mktemp("slam3d_imu_camera")
    (folder / "scenario.yaml").write_text(SLAM3D_IMU_CAMERA, encoding="utf-8")
    log = folder / "imu_camera.mcap"
    simulate_session(str(folder / "scenario.yaml"), log, seed=1)
    with LogReader(log) as reader:
        truth = {k: json.loads(v) for k, v in reader.metadata()["ground_truth"].items()}
    return log, truth


@pytest.mark.slow
def test_the_slam3d_rigs_procedure_from_board_images(imu_camera_log, tmp_path, capsys):
    """The rig waved before a still board (drivers.sim.slam3d_imu_camera): the fisheye's board poses by
    PnP with its logged factory intrinsics, against the gyro; --rig supplies every option."""
    from rigs.model import load_rig

    log, truth = imu_camera_log
    assert main(["rigs", "show", "slam3d", "--yaml"]) == 0
    rig_file = tmp_path / "my_slam3d.yaml"
    rig_file.write_text(capsys.readouterr().out, encoding="utf-8")
    assert main(["calibrate", "imu-camera", str(log), "--rig", str(rig_file)]) == 0
    assert "the rig's calibration slam_camera_imu" in capsys.readouterr().out
    doc = read_calibration(tmp_path / "calibration" / "slam3d" / "slam_camera_imu.yaml")
    values, unc = doc["values"], doc["uncertainties"]
    assert doc["inputs"]["camera_topic"] == "/slam/image" and doc["inputs"]["intrinsics"] == "log"
    assert values["t_offset_s"] == pytest.approx(truth["t_offset_s"], abs=4 * unc["t_offset_s"])
    assert unc["t_offset_s"] < 1e-3  # a millisecond from 12 s of head turns at 20 Hz
    (entry,) = doc["transforms"]
    assert (entry["to"], entry["from"]) == ("slam_imu", "slam_cam")
    R_imu_cam = Rotation.from_matrix(np.linalg.inv(np.array(truth["mounting"]["T_slam_cam_slam_imu"]))[:3, :3])
    error_deg = rotation_error_deg(Rotation.from_quat(entry["rotation_xyzw"]).as_matrix(), R_imu_cam)
    assert error_deg < 4 * unc["rotation_deg"] and unc["rotation_deg"] < 0.3
    assert "slam_camera_imu" not in load_rig(rig_file).missing_calibrations()


@pytest.mark.slow
def test_fisheye_intrinsics_from_the_same_recording(imu_camera_log, tmp_path, capsys):
    """240 views of the board at 0.9 m: Kannala-Brandt intrinsics to a fraction of a pixel of the simulated camera."""
    from drivers.sim.cameras import KannalaBrandtCamera

    log, _ = imu_camera_log
    out = tmp_path / "slam_cam.yaml"
    assert main(["calibrate", "intrinsics", str(log), "--topic", "/slam/image", "--model", "kannala_brandt",
                 "--board", "chessboard:9x6:0.06", "--camera", "slam_cam", "--out", str(out)]) == 0
    assert "slam_cam kannala_brandt, 240 views" in capsys.readouterr().out
    camera, cal = KannalaBrandtCamera(), read_calibration(out)["cameras"]["slam_cam"]
    K = np.array(cal["K"]).reshape(3, 3)
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [camera.fx, camera.fy, camera.cx, camera.cy],
                               atol=0.5)
