"""gazerig import eqvio: the CSV's IMU samples, feature tracks and calibrations, as a log the VIO reads."""

from __future__ import annotations

import json

import numpy as np
import pytest

from acquire import messages as m
from acquire.errors import ConfigError
from acquire.log_reader import LogReader
from calibrate.files import log_calibrations
from estimate.vio.estimator import imu_camera_from_log
from estimate.vio.eqvio_import import import_eqvio
from estimate.vio.inputs import gtsam_eqvio_csv, read_eqvio_csv
from rigs.cli import main


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    log = tmp_path_factory.mktemp("eqvio") / "euroc.mcap"
    report = import_eqvio(gtsam_eqvio_csv(), log)
    return report, read_eqvio_csv(gtsam_eqvio_csv())


def test_the_log_holds_what_the_csv_holds(imported):
    report, inputs = imported
    with LogReader(report.out_log) as reader:
        imu = list(reader.messages(["/slam/imu"]))
        features = list(reader.messages(["/slam/features"]))
        (calibration,) = [msg.record for msg in reader.messages(["/slam/calibration"])]
        metadata = reader.metadata()
        attachments = {a.name: a.data for a in reader.attachments()}
    assert report.messages == {"/slam/calibration": 1, "/slam/imu": 6001, "/slam/features": 601}
    assert [msg.log_time_ns for msg in imu] == inputs.t_imu_ns.tolist()
    np.testing.assert_array_equal([msg.record.gyro_rad_s for msg in imu], inputs.gyro_rad_s)
    np.testing.assert_array_equal([msg.record.accel_m_s2 for msg in imu], inputs.accel_m_s2)
    # the tracks as pixels of the undistorted pinhole: back through K they are the CSV's coordinates
    assert isinstance(calibration, m.CameraCalibration) and calibration.distortion_model == "plumb_bob"
    K = np.asarray(calibration.K).reshape(3, 3)
    assert K[0, 0] == pytest.approx(458.654) and K[1, 2] == pytest.approx(248.375)
    for msg, frame in zip(features, inputs.frames):
        assert msg.log_time_ns == frame.t_ns
        np.testing.assert_array_equal(msg.record.ids, frame.ids)
        np.testing.assert_allclose((msg.record.uv_px - K[:2, 2]) / np.diag(K)[:2], frame.xy_norm, atol=1e-12)
    assert report.features == sum(len(f.ids) for f in inputs.frames) == 13316
    # the camera-IMU calibration travels in the log, as a recording's rig calibrations do
    assert set(log_calibrations(attachments)) == {"imu_camera"}
    T_imu_cam, t_offset_s, imu_frame, camera_frame = imu_camera_from_log(attachments)
    np.testing.assert_allclose(T_imu_cam, inputs.T_imu_cam, atol=1e-12)
    assert (t_offset_s, imu_frame, camera_frame) == (0.0, "imu0", "cam0")
    assert metadata["eqvio"]["camera_fx"] == "458.654" and metadata["import"]["device"] == "slam"


def test_the_calibration_the_vio_needs_is_found_or_asked_for(imported):
    report, _ = imported
    with LogReader(report.out_log) as reader:
        attachments = {a.name: a.data for a in reader.attachments()}
    assert imu_camera_from_log(attachments, "imu_camera")[2] == "imu0"
    with pytest.raises(ConfigError, match="carries: imu_camera"):
        imu_camera_from_log(attachments, "slam_camera_imu")
    with pytest.raises(ConfigError, match="neither the log nor its rig carries one"):
        imu_camera_from_log({})
    two = {**attachments, "calibration/other/other.yaml": attachments["calibration/imu_camera/imu_camera.yaml"]}
    with pytest.raises(ConfigError, match="2 imu-camera calibrations .*vio.imu_camera=NAME"):
        imu_camera_from_log(two)


def test_the_command_reports_and_refuses_to_overwrite(tmp_path, capsys):
    log = tmp_path / "euroc.mcap"
    assert main(["import", "eqvio", str(gtsam_eqvio_csv()), "--out", str(log), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages"]["/slam/imu"] == 6001 and report["end_ns"] - report["start_ns"] == pytest.approx(30e9, 1e-3)
    assert main(["import", "eqvio", str(gtsam_eqvio_csv()), "--out", str(log)]) == 2
    assert "--force" in capsys.readouterr().err
    not_eqvio = tmp_path / "nope.csv"
    not_eqvio.write_text("a,b\n1,2\n")
    assert main(["import", "eqvio", str(not_eqvio), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "not an eqvio processed CSV" in capsys.readouterr().err
