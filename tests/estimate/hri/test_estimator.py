"""The hri_gaze estimator through gazerig replay on a simulated HRI session, and what it says of bad input."""

from __future__ import annotations

import numpy as np
import pytest

from acquire.log_reader import LogReader
from rigs.cli import main


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hri")
    log = folder / "h.mcap"
    assert main(["simulate", "hri_kinect", "--out", str(log), "--duration", "6", "--seed", "4"]) == 0
    return log


def gaze_of(log, tmp_path, *options) -> list:
    out = tmp_path / "gaze.mcap"
    assert main(["replay", str(log), "--estimator", "hri_gaze", *[x for o in options for x in ("--option", o)],
                 "--out", str(out), "--force"]) == 0
    with LogReader(out) as reader:
        return list(reader.records(["/hri/gaze"]))


def test_every_landmark_frame_gets_a_gaze_ray_with_its_cone(session, tmp_path):
    gaze = gaze_of(session, tmp_path)
    with LogReader(session) as reader:
        faces = list(reader.records(["/kinect/face"]))
    assert len(gaze) == len(faces) and all(g.valid for g in gaze)
    g = gaze[-1]
    assert np.linalg.norm(g.direction) == pytest.approx(1) and 0 < g.cone_deg < 90
    assert 2.5 < g.distance_m < 3.3 and g.context.startswith("far/")  # the first station is 3 m away
    assert g.origin_m[2] == pytest.approx(g.distance_m, abs=0.2)  # the sellion, in the Kinect's frame
    assert any("rough_pose" in x.submodels for x in gaze) and all("feature_pose" in x.submodels for x in gaze)


def test_one_submodel_alone_and_bad_options(session, tmp_path, capsys):
    alone = gaze_of(session, tmp_path, "hri_gaze.submodels=feature_pose")
    assert all(g.submodels == "feature_pose" for g in alone)
    out = tmp_path / "x.mcap"
    assert main(["replay", str(session), "--estimator", "hri_gaze", "--option", "hri_gaze.submodels=eyes",
                 "--out", str(out)]) == 2
    assert "submodels='eyes': some of prediction, rough_pose, feature_pose, eye_gaze" in capsys.readouterr().err


def test_frames_without_depth_are_answered_from_the_prediction_or_said_to_lack_it(tmp_path):
    from acquire.log_writer import LogWriter
    from acquire.messages import CameraCalibration, FaceDetection, Keypoints

    log = tmp_path / "nodepth.mcap"
    with LogWriter(log) as writer:
        writer.write("/kinect/calibration", CameraCalibration(1, "kinect", 640, 480, "plumb_bob", (0.0,) * 5,
                                                              (525, 0, 320, 0, 525, 240, 0, 0, 1)))
        for k in range(3):
            t = 10 + k * 33_000_000
            writer.write("/kinect/face_detection", FaceDetection(t, t, "kinect", 300, 200, 40, 40, "frontal", 0.9, True))
            writer.write("/kinect/face", Keypoints(t, t, "kinect", [0, 1], [[310.0, 215.0], [330.0, 215.0]],
                                                   [float("nan"), float("nan")], ("pupil_right", "pupil_left")))
    gaze = gaze_of(log, tmp_path)
    assert [g.valid for g in gaze] == [False] * 3 and "no facial landmark with depth" in gaze[0].reason


def test_landmarks_before_any_intrinsics_are_a_clear_error(tmp_path, capsys):
    from acquire.log_writer import LogWriter
    from acquire.messages import CameraCalibration, Keypoints

    log = tmp_path / "nocal.mcap"
    with LogWriter(log) as writer:  # the depth camera's intrinsics are not the colour camera's the landmarks are in
        writer.write("/kinect/calibration", CameraCalibration(1, "kinect_depth", 640, 480, "plumb_bob", (0.0,) * 5,
                                                              (580, 0, 320, 0, 580, 240, 0, 0, 1)))
        writer.write("/kinect/face", Keypoints(5, 5, "kinect", [0], [[310.0, 215.0]], [1.5], ("nose_tip",)))
    assert main(["replay", str(log), "--estimator", "hri_gaze", "--out", str(tmp_path / "o.mcap")]) != 0
    assert "(frame 'kinect') came before that camera's intrinsics on /kinect/calibration" in capsys.readouterr().err
