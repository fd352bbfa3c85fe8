"""The hierarchy live: the simulated hri_kinect rig recorded with hri_gaze as a live estimator, its gaze rays in
the session's log beside the landmarks they came from; and a real Kinect's driver (on OpenNI2's Dummy device)
recorded with hri_features feeding hri_gaze."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from acquire.log_reader import LogReader
from rigs.cli import main

REPO = Path(__file__).resolve().parents[3]


def test_a_live_kinect_session_writes_a_gaze_ray_per_landmark_frame(tmp_path):
    log = tmp_path / "live.mcap"
    assert main(["record", "hri_kinect", "--simulate", "--duration", "3", "--out", str(log), "--quiet",
                 "--estimator", "hri_gaze"]) == 0
    with LogReader(log) as reader:
        faces = list(reader.records(["/kinect/face"]))
        gaze = list(reader.records(["/hri/gaze"]))
    assert len(faces) > 30 and len(gaze) == len(faces)
    assert sorted(g.t_ns for g in gaze) == sorted(f.t_ns for f in faces)
    assert all(g.valid and g.frame_id == "kinect" for g in gaze)
    assert any("rough_pose" in g.submodels for g in gaze)  # the face detector's class arrived live too



def kinect_rig(tmp_path, **settings) -> str:
    """A rig of one real Kinect on OpenNI2's Dummy device (Debian's libopenni2-0): 320 x 240 frames, no face."""
    values = {"uri": "Dummy", **settings}
    text = ", ".join(f"{k}: {str(v).lower() if isinstance(v, bool) else v}" for k, v in values.items())
    rig = tmp_path / "kinect.yaml"
    rig.write_text(f"rig: kinect_only\ndevices:\n  kinect:\n    driver: kinect\n    settings: {{{text}}}\n")
    return str(rig)


def record(rig: str, log, *estimators: str) -> None:
    """``gazerig record`` in its own process: the Dummy device opens once per process (drivers/openni/camera.py)."""
    args = [sys.executable, "-m", "rigs.cli", "record", rig, "--duration", "1.5", "--out", str(log), "--quiet",
            *[x for e in estimators for x in ("--estimator", e)]]
    proc = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr


def test_a_real_kinects_frames_go_through_the_detector_and_the_hierarchy_live(tmp_path):
    log = tmp_path / "dummy.mcap"
    record(kinect_rig(tmp_path, depth=False), log, "hri_features", "hri_gaze")
    with LogReader(log) as reader:
        colour = list(reader.records(["/kinect/color"]))
        detections = list(reader.records(["/kinect/face_detection"]))
        faces = list(reader.records(["/kinect/face"]))
        gaze = list(reader.records(["/hri/gaze"]))
    assert len(colour) >= 10 and len(detections) == len(faces) == len(gaze) == len(colour)
    assert not any(d.valid for d in detections) and all(len(f.ids) == 0 for f in faces)  # the Dummy shows no face
    assert all(not g.valid and "no facial landmark with depth" in g.reason for g in gaze)


def test_unregistered_depth_stops_the_detector_with_what_to_set_and_the_recording_goes_on(tmp_path):
    log = tmp_path / "unregistered.mcap"
    record(kinect_rig(tmp_path), log, "hri_features")
    with LogReader(log) as reader:
        lines = [r.message for r in reader.records(["/log"])]
        depth = list(reader.records(["/kinect/depth"]))
    assert len(depth) >= 10  # recorded to the end
    assert any("hri_features failed" in line and "registration: true" in line for line in lines)
