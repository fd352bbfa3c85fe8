"""Camera-IMU time offset and rotation from a recorded session: ``gazerig calibrate imu-camera``.

Reads the gyro (``ImuSample`` records) and the camera's orientation from a session log, either

- a pose topic (``TrackedPose`` or ``FrameTransform`` of the camera, ``T_<world>_<cam>``: from a
  board, an external tracker or a SLAM system; poses with ``tracking_valid`` false are skipped), or
- an image topic with a board and the camera's intrinsics: the board's pose per image by
  ``cv2.solvePnP`` (:func:`calibrate.board_poses.board_pose_pnp`), the board held still;

and runs :func:`calibrate.imu_camera.calibrate_imu_camera` on the log times of both. It writes
``T_<imu>_<cam>`` (the rotation; the translation is zero: rates do not observe it) and
``t_offset_s`` with their 1-sigma uncertainties and the sign convention
``t_imu = t_cam + t_offset_s`` (the instant the camera stamps ``t_cam`` the IMU stamps
``t_cam + t_offset_s``; to put a camera stamp on the IMU's time line add ``t_offset_s``), and a
report: the angular speeds before and after alignment, the speed cross-correlation, and a
histogram of the residuals of ``omega_imu = R_imu_cam omega_cam + b``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from acquire.errors import CalibrationError, ConfigError
from calibrate.files import calibration_document, transform_entry, write_calibration
from calibrate.imu_camera import (WHAT_TO_RECORD, ImuCameraCalibration, calibrate_imu_camera,
                                  camera_angular_velocity)
from calibrate.report import HEIGHT, MARGIN, WIDTH, Report

__all__ = ["read_gyro", "imu_camera_calibration", "line_plot"]

CONVENTION = ("t_imu = t_cam + t_offset_s: the instant the camera stamps t_cam, the IMU stamps t_cam + t_offset_s "
              "(add t_offset_s to a camera stamp to put it on the IMU's time line)")


def read_gyro(log: str | Path, topic: str) -> tuple[np.ndarray, np.ndarray, str]:
    """``(t_ns (N,), gyro_rad_s (N, 3), imu frame)`` of the ImuSample records on ``topic`` (log times)."""
    from acquire.log_reader import LogReader
    from acquire.messages import ImuSample

    t, g, frame = [], [], ""
    with LogReader(log) as reader:
        if topic not in reader.topics:
            raise ConfigError(f"{log}: no topic {topic!r}; it has {', '.join(sorted(reader.topics))}")
        for msg in reader.messages([topic]):
            r = msg.record
            if not isinstance(r, ImuSample):
                raise ConfigError(f"{log}: {topic} holds {type(r).__name__ if r is not None else msg.schema_name} "
                                  f"records, not ImuSample")
            if t and msg.log_time_ns <= t[-1]:
                continue
            t.append(msg.log_time_ns), g.append(r.gyro_rad_s)
            frame = frame or r.frame_id
    if len(t) < 10:
        raise CalibrationError(f"{log}: {topic} holds {len(t)} IMU samples; {WHAT_TO_RECORD}")
    return np.asarray(t, np.int64), np.asarray(g, np.float64).reshape(-1, 3), frame or "imu"


def _orientations_from_poses(log: str, topic: str) -> tuple[np.ndarray, np.ndarray, str, int]:
    from calibrate.tracker_procedure import read_pose_track

    track = read_pose_track(log, topic)
    keep = track.valid
    return track.t_ns[keep], track.T[keep], track.body or "camera", int((~keep).sum())


def _orientations_from_board(log: str, topic: str, board: str, intrinsics: str) -> tuple[np.ndarray, np.ndarray, str, int]:
    from acquire.frames import invert_transforms
    from calibrate.boards import parse_board
    from calibrate.board_poses import board_poses, resolve_intrinsics
    from calibrate.views import image_frame, load_views

    views = load_views(log, topic)
    frame = image_frame(log, topic)
    intr = resolve_intrinsics(intrinsics, log=log, frame=frame)
    if intr is None:
        raise ConfigError("the imu-camera procedure needs the camera's intrinsics: --intrinsics FILE or 'log'")
    poses, _, _ = board_poses(views, parse_board(board), intrinsics=intr, model="")
    ok = [i for i, (T, _, _) in enumerate(poses) if T is not None]
    if len(ok) < 10:
        raise CalibrationError(f"the board was found in {len(ok)} of {len(views)} images on {topic}; keep the whole "
                               f"board in view while you {WHAT_TO_RECORD}")
    t = np.array([int(views[i].key) for i in ok], np.int64)
    T_board_cam = invert_transforms(np.stack([poses[i][0] for i in ok]))  # the still board is the world
    return t, T_board_cam, frame, len(views) - len(ok)


def imu_camera_calibration(log: str | Path, *, imu_topic: str, poses_topic: str = "", camera_topic: str = "",
                           board: str = "", intrinsics: str | Path | None = None, imu_frame: str = "",
                           camera_frame: str = "", max_offset_s: float = 0.2, out: str | Path,
                           report_dir: str | Path | None = None, overwrite: bool = False) -> ImuCameraCalibration:
    """The camera-IMU time offset and rotation from ``log`` (module docstring); writes ``out`` (and a report)."""
    log = str(log)
    if bool(poses_topic) == bool(camera_topic):
        raise ConfigError("give the camera's orientation either as --poses TOPIC (TrackedPose / FrameTransform) or "
                          "as --camera-topic TOPIC with --board and --intrinsics")
    if camera_topic and not (board and intrinsics):
        raise ConfigError("--camera-topic needs --board (the still board's spec) and --intrinsics FILE "
                          "(from gazerig calibrate intrinsics)")
    if not log.endswith(".mcap"):
        raise ConfigError(f"{log}: the imu-camera procedure reads a session log (.mcap)")
    t_imu, gyro, imu_name = read_gyro(log, imu_topic)
    if poses_topic:
        t_cam, T_world_cam, cam_name, dropped = _orientations_from_poses(log, poses_topic)
        source = {"poses_topic": poses_topic}
    else:
        t_cam, T_world_cam, cam_name, dropped = _orientations_from_board(log, camera_topic, board, str(intrinsics))
        source = {"camera_topic": camera_topic, "board": board, "intrinsics": str(intrinsics)}
    imu_name, cam_name = imu_frame or imu_name, camera_frame or cam_name
    if len(t_cam) < 10:
        raise CalibrationError(f"{len(t_cam)} valid camera orientations ({dropped} without tracking); {WHAT_TO_RECORD}")
    cal = calibrate_imu_camera(t_cam, T_world_cam, t_imu, gyro, max_offset_s=max_offset_s)

    summary = cal.summary()
    doc = calibration_document(
        "imu-camera",
        inputs={"log": log, "imu_topic": imu_topic, **source, "camera_orientations": int(len(t_cam)),
                "camera_orientations_dropped": dropped, "imu_samples": int(len(t_imu)), "max_offset_s": max_offset_s},
        transforms=[transform_entry(imu_name, cam_name, cal.T_imu_cam,
                                    f"rotation R_{imu_name}_{cam_name} from angular rates; translation not estimated "
                                    f"(not observable from rotation), written as zero")],
        values={"t_offset_s": cal.t_offset_s, "t_offset_convention": CONVENTION,
                "t_offset_coarse_s": cal.t_offset_coarse_s, "gyro_bias_rad_s": cal.gyro_bias_rad_s,
                "translation_estimated": False},
        uncertainties={"t_offset_s": cal.t_offset_std_s, "rotation_deg": cal.rotation_std_deg,
                       "note": "1-sigma from the Gauss-Newton covariance of the joint refinement; rotation_deg "
                               "about the worst-determined axis"},
        residuals={k: summary[k] for k in ("residual_rms_rad_s", "n_intervals", "n_inliers", "correlation_peak",
                                           "correlation_width_s", "correlation_second_peak")})
    write_calibration(out, doc, overwrite=overwrite)
    if report_dir is not None:
        _report(cal, t_cam, T_world_cam, t_imu, gyro, imu_name, cam_name).write(report_dir)
    return cal


# --------------------------------------------------------------------------------------------
# the report


_COLOURS = ((180, 120, 40), (60, 60, 200), (40, 160, 40))  # BGR: blue, red, green
_INK, _GRID = (40, 40, 40), (225, 225, 225)


def line_plot(x: np.ndarray, series: list[tuple[str, np.ndarray]], x_unit: str, y_unit: str) -> np.ndarray:
    """Curves ``series`` [(label, y)] over ``x`` as a BGR image in the style of :mod:`calibrate.report`."""
    img = np.full((HEIGHT, WIDTH, 3), 255, np.uint8)
    x = np.asarray(x, float)
    ys = [np.asarray(y, float) for _, y in series]
    finite = np.concatenate([y[np.isfinite(y)] for y in ys] or [np.zeros(1)])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    lo, hi = (lo, hi) if hi > lo else (lo - 1.0, hi + 1.0)
    x_lo, x_hi = (float(x.min()), float(x.max())) if x.size and x.max() > x.min() else (0.0, 1.0)
    x0, x1, y0, y1 = MARGIN, WIDTH - 20, HEIGHT - MARGIN, 20
    for k in range(5):
        y = int(y0 - (y0 - y1) * k / 4)
        cv2.line(img, (x0, y), (x1, y), _GRID, 1)
        cv2.putText(img, f"{lo + (hi - lo) * k / 4:.3g}", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, _INK, 1,
                    cv2.LINE_AA)
        xv = int(x0 + (x1 - x0) * k / 4)
        cv2.putText(img, f"{x_lo + (x_hi - x_lo) * k / 4:.3g}", (xv, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35, _INK,
                    1, cv2.LINE_AA)
    cv2.putText(img, y_unit, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _INK, 1, cv2.LINE_AA)
    cv2.putText(img, x_unit, (x1 - 60, HEIGHT - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _INK, 1, cv2.LINE_AA)
    for k, ((label, _), y) in enumerate(zip(series, ys)):
        colour = _COLOURS[k % len(_COLOURS)]
        ok = np.isfinite(y)
        px = np.stack([x0 + (x[ok] - x_lo) / (x_hi - x_lo) * (x1 - x0), y0 - (y[ok] - lo) / (hi - lo) * (y0 - y1)], 1)
        if len(px) > 1:
            cv2.polylines(img, [np.round(px).astype(np.int32).reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA)
        cv2.putText(img, label, (x0 + 10 + 200 * k, y1 + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    cv2.line(img, (x0, y0), (x1, y0), _INK, 1)
    return img


def _report(cal: ImuCameraCalibration, t_cam_ns, T_world_cam, t_imu_ns, gyro, imu: str, cam: str) -> Report:
    from scipy.spatial.transform import Rotation

    report = Report(f"Camera-IMU calibration: T_{imu}_{cam} and the time offset")
    rv = Rotation.from_matrix(cal.R_imu_cam).as_rotvec(degrees=True)
    report.text(f"t_offset_s = {cal.t_offset_s * 1e3:+.3f} ms +- {cal.t_offset_std_s * 1e3:.3f} ms (1 sigma; "
                f"{CONVENTION}); the speed correlation alone gave {cal.t_offset_coarse_s * 1e3:+.2f} ms (peak r = "
                f"{cal.correlation_peak:.3f}).\n\nR_{imu}_{cam} as a rotation vector [{rv[0]:.3f}, {rv[1]:.3f}, "
                f"{rv[2]:.3f}] deg, +- {cal.rotation_std_deg:.3f} deg; the translation is not estimated (zero). Gyro "
                f"bias {np.round(cal.gyro_bias_rad_s, 4).tolist()} rad/s; residual RMS "
                f"{cal.residual_rms_rad_s:.4f} rad/s over {int(cal.inliers.sum())} of {len(cal.inliers)} intervals.\n")
    origin = int(t_cam_ns[0])
    t_cam = (np.asarray(t_cam_ns) - origin) * 1e-9
    w_cam = camera_angular_velocity(t_cam, Rotation.from_matrix(np.asarray(T_world_cam)[:, :3, :3]))
    mid, speed_cam = 0.5 * (t_cam[:-1] + t_cam[1:]), np.linalg.norm(w_cam, axis=1)
    t_imu = (np.asarray(t_imu_ns) - origin) * 1e-9
    ok = np.all(np.isfinite(gyro), axis=1)
    speed_imu = np.linalg.norm(gyro[ok] - cal.gyro_bias_rad_s, axis=1)
    # a 3 s window where the camera turns fastest, so the curves' shift shows
    window = 3.0
    start = float(mid[np.argmax(np.convolve(speed_cam, np.ones(15), "same"))]) - window / 2
    start = float(np.clip(start, mid[0], max(mid[0], mid[-1] - window)))
    grid = np.linspace(start, start + window, 600)
    cam_curve = np.interp(grid, mid, speed_cam)
    before = np.interp(grid, t_imu[ok], speed_imu)
    after = np.interp(grid + cal.t_offset_s, t_imu[ok], speed_imu)  # t_imu = t_cam + t_offset_s
    report.image("speed_before", "angular speed of camera and gyro on their own stamps (before alignment)",
                 line_plot(grid, [("camera", cam_curve), ("gyro", before)], "s", "rad/s"))
    report.image("speed_after", "the gyro's speed shifted by t_offset_s onto the camera's time line (after)",
                 line_plot(grid, [("camera", cam_curve), ("gyro shifted", after)], "s", "rad/s"))
    report.image("correlation", "speed cross-correlation r over the lags searched (t_offset_s, s)",
                 line_plot(cal.correlation_lags_s, [("r", cal.correlation)], "lag s", "r"))
    report.histogram("residuals", "residual norm |omega_imu - (R omega_cam + b)| per interval (rad/s)",
                     np.linalg.norm(cal.residuals_rad_s, axis=1), "rad/s")
    return report
