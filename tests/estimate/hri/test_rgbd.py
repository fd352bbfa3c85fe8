"""From a Kinect's colour and registered depth to /hri/gaze through ``gazerig replay --estimator hri_features
--estimator hri_gaze``, on a real photograph put in Kinect frames with a made-up head-shaped depth (the portrait
looks into the camera), and what bad input gets. (A turned face's depth cannot be made up without the pose it
should show, so the turned photos are tested on the rough pose class alone: test_detection.py.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("dlib", reason="needs gazerig[hri]")

from acquire.log_reader import LogReader  # noqa: E402
from acquire.log_writer import LogWriter  # noqa: E402
from acquire.messages import CameraCalibration, Image, PixelEncoding  # noqa: E402
from estimate.hri.detection import detect_face_rgbd  # noqa: E402
from rigs.cli import main  # noqa: E402
from tests.estimate.hri.conftest import in_frame, on_kinect_frame, portrait_bgr  # noqa: E402

FX_PX = 525.0  # the Kinect v1 colour camera's focal length at 640 x 480
EYE_DISTANCE_M = 0.063
FRAME_NS = 33_333_333


def kinect_rgbd(photo_bgr: np.ndarray, face_box_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The photo scaled so that its Haar face box is ``face_box_px`` wide, on a 640 x 480 frame, and a depth image
    (mm) of a wall 1 m behind a head-sized ellipsoid about the face whose distance gives the eyes 63 mm apart."""
    gray = cv2.cvtColor(photo_bgr, cv2.COLOR_BGR2GRAY)
    face = detect_face_rgbd(gray)
    k = face_box_px / face.box_px[2]
    frame_bgr, offset = on_kinect_frame(photo_bgr, k)
    rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
    p = {label: in_frame(v, k, offset) for label, v in face.landmarks_px.items()}
    eyes_px = np.linalg.norm((p["eye_outer_left"] + p["eye_inner_left"]) / 2
                             - (p["eye_outer_right"] + p["eye_inner_right"]) / 2)
    z_m = FX_PX * EYE_DISTANCE_M / eyes_px
    centre = (p["nasion"] + p["chin"]) / 2
    radius_px = 0.09 * FX_PX / z_m  # a head's half-width
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    r2 = ((u - centre[0]) ** 2 + ((v - centre[1]) / 1.3) ** 2) / radius_px ** 2
    depth_m = np.where(r2 < 1, z_m + 0.09 - 0.09 * np.sqrt(np.clip(1 - r2, 0, 1)), z_m + 1.0)
    return rgb, np.round(depth_m * 1e3).astype(np.uint16)


def write_session(path: Path, rgb: np.ndarray | None, depth: np.ndarray | None, *, frames: int = 4,
                  depth_frame: str = "kinect", depth_after_ns: int = -2_000_000, depth_step_mm: int = 0) -> Path:
    """``frames`` colour frames at 30 Hz, each with a depth frame ``depth_after_ns`` after it (before it by
    default), frame k's depth ``depth_step_mm`` x k farther."""
    with LogWriter(path) as writer:
        writer.write("/kinect/calibration", CameraCalibration(1, "kinect", 640, 480, "plumb_bob", (0.0,) * 5,
                                                              (FX_PX, 0, 319.5, 0, FX_PX, 239.5, 0, 0, 1)))
        records = []
        for k in range(frames):
            t = 10_000_000 + k * FRAME_NS
            if depth is not None:
                d = Image(t + depth_after_ns, t, depth_frame, PixelEncoding.DEPTH16, depth + depth_step_mm * k, 1e-3)
                records.append(("/kinect/depth", d))
            if rgb is not None:
                records.append(("/kinect/color", Image(t, t, "kinect", PixelEncoding.RGB8, rgb)))
        for topic, record in sorted(records, key=lambda r: r[1].t_ns):
            writer.write(topic, record)
    return path


def replay(log: Path, tmp_path: Path, *estimators: str) -> dict[str, list]:
    out = tmp_path / "out.mcap"
    args = ["replay", str(log), *[x for e in estimators for x in ("--estimator", e)], "--out", str(out), "--force"]
    assert main(args) == 0
    with LogReader(out) as reader:
        records = {}
        for msg in reader.messages():
            records.setdefault(msg.topic, []).append(msg.record)
    return records


def test_a_face_looking_into_the_kinect_gets_a_gaze_near_the_camera(tmp_path):
    rgb, depth = kinect_rgbd(portrait_bgr(), 70)
    out = replay(write_session(tmp_path / "s.mcap", rgb, depth), tmp_path, "hri_features", "hri_gaze")
    detections, faces, gaze = out["/kinect/face_detection"], out["/kinect/face"], out["/hri/gaze"]
    assert len(detections) == len(faces) == len(gaze) == 4
    assert all(d.valid and d.pose == "frontal" and isinstance(d.w_px, float) for d in detections)
    f = faces[-1]
    assert len(f.ids) == 13 and np.all(np.isfinite(f.depth_m))
    assert {f.labels[i] for i in f.ids} >= {"nose_tip", "pupil_left", "pupil_right", "mouth_left", "mouth_right"}
    g = gaze[-1]
    assert g.valid and g.features == 5 and "eye_gaze" in g.submodels, g.reason
    assert 1.0 < g.distance_m < 2.5
    assert abs(g.theta_deg) < 15 and abs(g.phi_deg) < 15  # she looks into the lens
    assert g.origin_m[2] == pytest.approx(np.median(f.depth_m), abs=0.1)


def test_each_colour_frame_takes_the_depth_frame_nearest_it_even_one_after_it(tmp_path):
    rgb, depth = kinect_rgbd(portrait_bgr(), 70)
    for after_ns in (-5_000_000, 5_000_000):
        log = write_session(tmp_path / f"d{after_ns}.mcap", rgb, depth, frames=4, depth_after_ns=after_ns,
                            depth_step_mm=100)
        faces = replay(log, tmp_path, "hri_features")["/kinect/face"]
        assert len(faces) == 4
        nose = [f.depth_m[list(f.ids).index(f.labels.index("nose_tip"))] for f in faces]
        assert np.diff(nose) == pytest.approx(0.1, abs=5e-3)  # frame k's own depth, k x 100 mm farther


def test_a_colour_topic_of_depth_images_is_refused(tmp_path, capsys):
    _, depth = kinect_rgbd(portrait_bgr(), 70)
    log = tmp_path / "wrong.mcap"
    with LogWriter(log) as writer:
        writer.write("/kinect/color", Image(5, 5, "kinect", PixelEncoding.DEPTH16, depth, 1e-3))
    assert main(["replay", str(log), "--estimator", "hri_features", "--out", str(tmp_path / "o.mcap")]) != 0
    assert "/kinect/color holds 16UC1 images; it reads rgb8, mono8 or compressed" in capsys.readouterr().err


def test_a_session_without_colour_or_without_a_face_is_warned_of(tmp_path, caplog):
    import logging

    sim = tmp_path / "sim.mcap"
    assert main(["simulate", "hri_kinect", "--out", str(sim), "--duration", "1", "--seed", "1"]) == 0
    with caplog.at_level(logging.WARNING, logger="estimate.hri.estimator"):
        replay(sim, tmp_path, "hri_features")
        assert "no colour image on /kinect/color: a simulated hri_kinect session carries its landmarks" in caplog.text
        replay(write_session(tmp_path / "b.mcap", np.full((480, 640, 3), 90, np.uint8), None), tmp_path,
               "hri_features")
        assert "no face in any of 4 colour frames on /kinect/color" in caplog.text


def test_frames_without_a_face_or_without_depth_say_so(tmp_path):
    blank = np.full((480, 640, 3), 90, np.uint8)
    out = replay(write_session(tmp_path / "b.mcap", blank, None), tmp_path, "hri_features", "hri_gaze")
    assert len(out["/kinect/face_detection"]) == len(out["/kinect/face"]) == len(out["/hri/gaze"]) == 4
    assert not any(d.valid for d in out["/kinect/face_detection"])
    assert all(len(f.ids) == 0 for f in out["/kinect/face"])
    assert all(not g.valid and "no facial landmark with depth yet" in g.reason for g in out["/hri/gaze"])
    rgb, _ = kinect_rgbd(portrait_bgr(), 70)
    out = replay(write_session(tmp_path / "n.mcap", rgb, None), tmp_path, "hri_features")
    assert len(out["/kinect/face"]) == 4  # every frame, the last given at the replay's end
    assert all(len(f.ids) == 13 and np.all(np.isnan(f.depth_m)) for f in out["/kinect/face"])


def test_depth_in_its_own_frame_is_refused_with_what_to_set(tmp_path, capsys):
    rgb, depth = kinect_rgbd(portrait_bgr(), 70)
    log = write_session(tmp_path / "u.mcap", rgb, depth, depth_frame="kinect_depth")
    assert main(["replay", str(log), "--estimator", "hri_features", "--out", str(tmp_path / "o.mcap")]) != 0
    err = capsys.readouterr().err
    assert "registered to the colour camera" in err and "registration: true" in err


def test_a_face_sized_box_at_the_wrong_depth_is_no_face(tmp_path):
    rgb, depth = kinect_rgbd(portrait_bgr(), 70)
    far = np.full_like(depth, 9000)  # 9 m: a 70 px box there is 1.2 m wide
    out = replay(write_session(tmp_path / "f.mcap", rgb, far, frames=1), tmp_path, "hri_features")
    assert not out["/kinect/face_detection"][0].valid
