"""A camera's intrinsics (from a calibration file, the log's own record, or the views) and the board's pose per view.

Where a procedure needs the board's pose in a camera (extrinsics, tracker chains, camera-IMU), the
intrinsics come from one of three places, named by the ``intrinsics`` option:

- ``views``: calibrated from the same board views (:func:`calibrate.intrinsics.calibrate_intrinsics`);
- ``log``: the ``CameraCalibration`` record the camera's driver wrote into the session log (the
  device's factory calibration: RealSense, OAK, Tobii scene camera, Kinect) for the image's frame;
- a path: a calibration file written by ``gazerig calibrate intrinsics``.

With known intrinsics each view's pose is solved by ``cv2.solvePnP`` (:func:`board_pose_pnp`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquire.errors import CalibrationError, ConfigError
from acquire.frames import make_transform
from calibrate.boards import BoardSpec, detect_boards
from calibrate.files import read_calibration
from calibrate.intrinsics import MODELS

__all__ = ["CameraIntrinsics", "MODELS", "read_intrinsics", "log_intrinsics", "resolve_intrinsics",
           "intrinsics_of_entry", "board_pose_pnp", "board_poses"]

CAMERA_CALIBRATION_SCHEMA = "foxglove.CameraCalibration"


@dataclass(frozen=True)
class CameraIntrinsics:
    name: str
    K: np.ndarray
    D: np.ndarray
    model: str
    image_size: tuple[int, int]


def read_intrinsics(path: str | Path, camera: str = "") -> CameraIntrinsics:
    """A camera's intrinsics from a calibration file's ``cameras:`` (``camera``, or its only one)."""
    doc = read_calibration(path)
    cameras = doc.get("cameras") or {}
    if not cameras:
        raise ConfigError(f"{path}: holds no cameras: write one with gazerig calibrate intrinsics")
    if camera and camera in cameras:
        name = camera
    elif len(cameras) == 1:
        name = next(iter(cameras))
    else:
        raise ConfigError(f"{path}: holds cameras {sorted(cameras)}; none is {camera!r} (name the camera with its frame)")
    c = cameras[name]
    try:
        K = np.asarray(c["K"], dtype=float).reshape(3, 3)
        D = np.asarray(c.get("D", []), dtype=float).reshape(-1)
        model = str(c.get("distortion_model", "plumb_bob"))
        size = (int(c["width"]), int(c["height"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: camera {name!r} needs width, height, K (9 numbers), D: {exc}") from None
    if model not in MODELS:
        raise ConfigError(f"{path}: camera {name!r} has distortion_model {model!r}; plumb_bob or kannala_brandt")
    return CameraIntrinsics(name, K, D, model, size)

def log_intrinsics(log: str | Path, frame: str) -> CameraIntrinsics:
    """The first ``CameraCalibration`` record in ``log`` for ``frame`` (any topic), as intrinsics."""
    from acquire.log_reader import LogReader

    seen: list[str] = []
    with LogReader(log) as reader:
        topics = [t for t, c in reader.topics.items()
                  if (s := reader.schema_of(c)) is not None and s.name == CAMERA_CALIBRATION_SCHEMA]
        for msg in reader.messages(topics) if topics else ():
            r = msg.record
            if r is None or r.frame_id != frame:
                seen.append(getattr(r, "frame_id", "?"))
                continue
            if r.distortion_model not in MODELS:
                raise ConfigError(f"{log}: {msg.topic}: camera {frame!r} has distortion_model {r.distortion_model!r}; "
                                  f"calibrate its intrinsics (gazerig calibrate intrinsics) and pass the file")
            return CameraIntrinsics(frame, np.asarray(r.K, float).reshape(3, 3), np.asarray(r.D, float).reshape(-1),
                                    r.distortion_model, (int(r.width), int(r.height)))
    found = f"it has them for {', '.join(sorted(set(seen)))}" if seen else "it has none"
    raise ConfigError(f"{log}: no CameraCalibration record for camera {frame!r} ({found}); calibrate its intrinsics "
                      f"(gazerig calibrate intrinsics) and pass the file, or use 'views'")


def resolve_intrinsics(source: str | Path | None, *, log: str | Path | None, frame: str) -> CameraIntrinsics | None:
    """The intrinsics ``source`` names (module docstring); None for ``views`` (calibrate from them)."""
    if source in (None, "", "views"):
        return None
    if source == "log":
        if log is None or not str(log).endswith(".mcap"):
            raise ConfigError("intrinsics 'log' reads the camera's CameraCalibration from a session log; these "
                              "views are image files: pass a calibration file, or 'views'")
        return log_intrinsics(log, frame)
    if not Path(source).is_file():
        raise ConfigError(f"intrinsics {str(source)!r}: not a file; give 'views', 'log' or a calibration file from "
                          f"gazerig calibrate intrinsics")
    return read_intrinsics(source, frame)


def intrinsics_of_entry(name: str, entry: dict) -> CameraIntrinsics:
    """A calibration file's camera entry (``width height distortion_model K D``) as intrinsics."""
    return CameraIntrinsics(name, np.asarray(entry["K"], float).reshape(3, 3), np.asarray(entry["D"], float).reshape(-1),
                            str(entry["distortion_model"]), (int(entry["width"]), int(entry["height"])))


def board_pose_pnp(detection, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, float]:
    """``(T_cam_board, reprojection RMS px)`` of one detection by ``cv2.solvePnP`` (iterative LM)."""
    import cv2
    from scipy.spatial.transform import Rotation

    obj = np.asarray(detection.object_points, np.float64)
    img = np.asarray(detection.image_points, np.float64).reshape(-1, 1, 2)
    if intrinsics.model == "kannala_brandt":  # undistort to normalised coordinates, then a unit pinhole
        img_n = cv2.fisheye.undistortPoints(img, intrinsics.K, intrinsics.D[:4])
        K, D = np.eye(3), np.zeros(5)
    else:
        img_n, K, D = img, intrinsics.K, intrinsics.D
    ok, rvec, tvec = cv2.solvePnP(obj, img_n, K, D, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("cv2.solvePnP found no board pose")
    if intrinsics.model == "kannala_brandt":
        proj, _ = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, intrinsics.K, intrinsics.D[:4])
    else:
        proj, _ = cv2.projectPoints(obj, rvec, tvec, intrinsics.K, intrinsics.D)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    return make_transform(Rotation.from_rotvec(rvec.reshape(3)).as_matrix(), tvec.reshape(3)), rms


def board_poses(views, board: BoardSpec, *, intrinsics: CameraIntrinsics | None, model: str,
                max_pnp_rms_px: float = 2.0, wanted=None):
    """Per view ``(T_cam_board or None, reason, reprojection RMS)`` and the camera's intrinsics entry.

    With ``intrinsics`` given only the ``wanted`` views (a bool per view; all by default) are searched
    for the board; without, every view is (they all help the intrinsic calibration).
    """
    from calibrate.intrinsics import calibrate_intrinsics

    wanted = [True] * len(views) if wanted is None or intrinsics is None else list(wanted)
    searched = [i for i, w in enumerate(wanted) if w]
    detections: list = [None] * len(views)
    for i, (d, _) in zip(searched, detect_boards([views[i].image for i in searched], board)):
        detections[i] = d
    out: list[tuple[np.ndarray | None, str, float]] = [(None, "no board detected", float("nan"))] * len(views)
    if intrinsics is None:
        cal = calibrate_intrinsics(detections, model)
        for r in cal.rejected:
            out[r.index] = (None, f"intrinsics: {r.reason}", float("nan"))
        for i, T, rms in zip(cal.views, cal.T_cam_board, cal.per_view_rms_px):
            out[i] = (T, "", float(rms))
        width, height = cal.image_size
        entry = {"width": width, "height": height, "distortion_model": cal.model, "K": cal.K.reshape(-1),
                 "D": cal.D.reshape(-1), "rms_px": cal.rms_px, "std": dict(cal.std)}
        return out, entry, detections
    for i, d in enumerate(detections):
        if d is None:
            continue
        if tuple(d.image_size) != tuple(intrinsics.image_size):
            out[i] = (None, f"image size {d.image_size[0]}x{d.image_size[1]} is not the intrinsics' "
                            f"{intrinsics.image_size[0]}x{intrinsics.image_size[1]}", float("nan"))
            continue
        try:
            T, rms = board_pose_pnp(d, intrinsics)
        except CalibrationError as exc:
            out[i] = (None, str(exc), float("nan"))
            continue
        out[i] = (T, "", rms) if rms <= max_pnp_rms_px else (
            None, f"board pose reprojects with RMS {rms:.2f} px > {max_pnp_rms_px} px", rms)
    entry = {"width": intrinsics.image_size[0], "height": intrinsics.image_size[1],
             "distortion_model": intrinsics.model, "K": intrinsics.K.reshape(-1), "D": intrinsics.D}
    return out, entry, detections


