"""One camera's pose in another from simultaneous views of one board: ``gazerig calibrate extrinsics``.

The SLAM 3D gaze rig's step (seed-1 Eq. 2, ``T_s_e = T_s_c @ T_c_e``): a chessboard seen at once by
two cameras on one rigid mount (the SLAM camera and the glasses' scene camera) gives, per view,
``T_a_b = T_a_board @ inv(T_b_board)``; the result is the average over every simultaneous view
(:func:`calibrate.chains.camera_camera_extrinsics`) with the views' spread.

Views pair by the digits of their file names (``left07.jpg`` with ``right07.jpg``) or, from a
session log, by log time within ``max_gap_s`` (two devices' frames never share a nanosecond). Each
camera's intrinsics come from the views, the log's own ``CameraCalibration`` record, or a file
(:mod:`calibrate.board_poses`).

Two uncertainties go into the file, one standard deviation per axis of the error ``(phi, rho)``
of :mod:`calibrate.pose_uncertainty` (rotation vector and translation, in camera ``a``):

- ``corner_noise``: what the corners' reprojection residuals predict, propagated from each board
  pose's Gauss-Newton covariance through the chain and the mean (intrinsics taken as exact);
- ``view_scatter``: the per-view transforms' sample standard deviation over ``sqrt(n)``.

Their ratio says whether the views agree as well as the corners allow; far worse (the
per-view transforms scatter by degrees or centimetres) means the cameras moved relative to each
other, which is refused with what to record instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acquire.errors import CalibrationError, ConfigError
from calibrate.averaging import TransformAverage
from calibrate.board_poses import CameraIntrinsics, board_poses, intrinsics_of_entry, resolve_intrinsics
from calibrate.boards import BoardSpec, parse_board
from calibrate.chains import camera_camera_extrinsics
from calibrate.files import calibration_document, transform_entry, write_calibration
from calibrate.intrinsics import MODELS
from calibrate.pose_uncertainty import board_pose_covariance, mean_pose_sd, pose_error, relative_pose_covariance
from calibrate.report import Report
from calibrate.views import View, load_views

__all__ = ["CameraViews", "ExtrinsicCalibration", "pair_views", "camera_views", "extrinsics"]

WHAT_TO_RECORD = ("hold the board still in 10+ poses (tilted, near and far) where both cameras see all of it, "
                  "with the two cameras fixed to each other")
#: Views scatter this many times more than their corners predict (and by more than the floors below)
#: only when the cameras moved relative to each other: refused.
MAX_SCATTER_RATIO = 10.0
MIN_MOVED_DEG, MIN_MOVED_M = 1.0, 0.01


@dataclass(frozen=True)
class CameraViews:
    """One camera's views with the board's pose in each (``poses[i]``: ``(T_cam_board, 6x6 covariance)``)."""

    name: str
    views: list[View]
    intrinsics: CameraIntrinsics
    intrinsics_source: str  # views | log | the file
    entry: dict  # the calibration file's camera entry
    poses: dict[int, tuple[np.ndarray, np.ndarray]]
    rejected: dict[str, str]
    rms_px: float


@dataclass(frozen=True)
class ExtrinsicCalibration:
    """``T_a_b`` (camera ``b`` into camera ``a``) with its uncertainties (module docstring)."""

    names: tuple[str, str]
    average: TransformAverage
    pairs: list[tuple[str, str]]  # the views used, by name (camera a's, camera b's)
    rotation_sd_deg: np.ndarray  # (3,) corner-noise prediction
    translation_sd_m: np.ndarray  # (3,)
    scatter_rotation_sd_deg: np.ndarray  # (3,) from the views' scatter
    scatter_translation_sd_m: np.ndarray  # (3,)
    scatter_ratio: float  # RMS over views of the Mahalanobis distance per degree of freedom, square-rooted
    cameras: tuple[CameraViews, CameraViews]

    @property
    def T(self) -> np.ndarray:
        return self.average.T

    @property
    def spread(self):
        return self.average.spread

    @property
    def n_used(self) -> int:
        return self.average.n_used


def camera_views(name: str, views: list[View], board: BoardSpec, *, model: str, intrinsics: str | None,
                 log: str | None) -> CameraViews:
    """The board's pose (and its covariance) in each view of one camera."""
    if model not in MODELS:
        raise ConfigError(f"model {model!r}: one of {', '.join(MODELS)}")
    frame = next((v.frame for v in views if v.frame), name)
    known = resolve_intrinsics(intrinsics, log=log, frame=frame)
    found, entry, detections = board_poses(views, board, intrinsics=known, model=model)
    intr = known or intrinsics_of_entry(name, entry)
    poses, rejected, rms = {}, {}, []
    for i, (T, why, view_rms) in enumerate(found):
        if T is None:
            rejected[views[i].name] = why
            continue
        d = detections[i]
        cov, _ = board_pose_covariance(T, d.object_points, d.image_points, intr.K, intr.D, intr.model)
        poses[i] = (T, cov)
        rms.append(view_rms)
    return CameraViews(name, views, intr, str(intrinsics or "views"), entry, poses, rejected,
                       float(np.sqrt(np.mean(np.square(rms)))) if rms else float("nan"))


def pair_views(a: list[View], b: list[View], max_gap_ns: int) -> list[tuple[int, int]]:
    """Index pairs of simultaneous views: by log time within ``max_gap_ns`` (mutual nearest), else by key."""
    if all(v.t_ns is not None for v in a + b):
        t_b = np.array([v.t_ns for v in b], np.int64)
        t_a = np.array([v.t_ns for v in a], np.int64)
        pairs = []
        for i, t in enumerate(t_a):
            j = int(np.argmin(np.abs(t_b - t)))
            if abs(int(t_b[j]) - int(t)) <= max_gap_ns and int(np.argmin(np.abs(t_a - t_b[j]))) == i:
                pairs.append((i, j))
        return pairs
    by_key = {v.key: j for j, v in enumerate(b)}
    return sorted(((i, by_key[v.key]) for i, v in enumerate(a) if v.key in by_key), key=lambda p: _natural(a[p[0]].key))


def _natural(key: str):
    return (0, int(key)) if key.isdigit() else (1, key)


def _one_or_two(values, what: str) -> tuple[str, str]:
    values = tuple(values) if isinstance(values, (list, tuple)) else (values,)
    if len(values) == 1:
        return values[0], values[0]
    if len(values) != 2:
        raise ConfigError(f"{what}: one value for both cameras or one per camera, got {len(values)}")
    return values[0], values[1]


def extrinsics(source_a: str, source_b: str | None, board: str, *, names: tuple[str, str],
               model: str | tuple[str, ...] = "plumb_bob", topics: tuple[str, str] = ("", ""),
               intrinsics: str | tuple[str, ...] = "views", max_gap_s: float = 0.02, out: str | Path,
               report_dir: str | Path | None = None, overwrite: bool = False) -> ExtrinsicCalibration:
    """``T_a_b`` from simultaneous board views (module docstring); writes ``out`` (and a report).

    ``source_b`` None reads both cameras' ``topics`` from the log ``source_a``. ``model`` and
    ``intrinsics`` take one value for both cameras or one per camera.
    """
    source_b = source_b or source_a
    if not max_gap_s > 0:
        raise ConfigError(f"max_gap_s must be > 0, got {max_gap_s}")
    models, intrinsics_from = _one_or_two(model, "model"), _one_or_two(intrinsics, "intrinsics")
    board_spec = parse_board(board)
    cams = tuple(camera_views(names[k], load_views(src, topics[k]), board_spec, model=models[k],
                              intrinsics=intrinsics_from[k], log=src if str(src).endswith(".mcap") else None)
                 for k, src in enumerate((source_a, source_b)))
    a, b = cams
    pairs = [(i, j) for i, j in pair_views(a.views, b.views, int(round(max_gap_s * 1e9)))
             if i in a.poses and j in b.poses]
    if not pairs:
        raise CalibrationError(f"no simultaneous views of {names[0]} and {names[1]} with the board found in both "
                               f"({len(a.poses)} and {len(b.poses)} views with the board; views pair by the digits of "
                               f"the file names, left01 with right01, or by log time within {max_gap_s * 1e3:.0f} ms); "
                               f"{WHAT_TO_RECORD}")
    T_a_board = np.stack([a.poses[i][0] for i, _ in pairs])
    T_b_board = np.stack([b.poses[j][0] for _, j in pairs])
    average = camera_camera_extrinsics(T_a_board, T_b_board)
    covs = np.stack([relative_pose_covariance(a.poses[i][0], a.poses[i][1], b.poses[j][0], b.poses[j][1])
                     for i, j in pairs])
    result = _with_uncertainty(names, average, covs, T_a_board, T_b_board, pairs, cams)
    _check_rigid(result)
    _write(result, source_a, source_b, topics, board, models, out, overwrite)
    if report_dir is not None:
        _report(result).write(report_dir)
    return result


def _with_uncertainty(names, average, covs, T_a_board, T_b_board, pairs, cams) -> ExtrinsicCalibration:
    a, b = cams
    errors = np.stack([pose_error(Ta @ np.linalg.inv(Tb), average.T) for Ta, Tb in zip(T_a_board, T_b_board)])
    n = len(pairs)
    mahalanobis = [float(e @ np.linalg.solve(c, e)) for e, c in zip(errors, covs)]
    rot_sd, trans_sd = mean_pose_sd(covs)
    scatter = errors.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full(6, np.nan)
    return ExtrinsicCalibration(
        names, average, [(a.views[i].name, b.views[j].name) for i, j in pairs], np.degrees(rot_sd), trans_sd,
        np.degrees(scatter[:3]), scatter[3:], float(np.sqrt(np.mean(mahalanobis) / 6.0)), cams)


def _check_rigid(result: ExtrinsicCalibration) -> None:
    spread = result.spread
    if result.n_used > 1 and result.scatter_ratio > MAX_SCATTER_RATIO and (
            spread.rotation_rms_deg > MIN_MOVED_DEG or spread.translation_rms_m > MIN_MOVED_M):
        a, b = result.names
        raise CalibrationError(
            f"T_{a}_{b} differs between the views by {spread.rotation_rms_deg:.2f} deg / "
            f"{spread.translation_rms_m * 1e3:.1f} mm RMS, {result.scatter_ratio:.0f} times what the corners allow: "
            f"{a} and {b} moved relative to each other (or a board was found wrongly); {WHAT_TO_RECORD}")


def _write(result: ExtrinsicCalibration, source_a, source_b, topics, board, models, out, overwrite) -> None:
    a, b = result.cameras
    spread = result.spread
    name_a, name_b = result.names
    doc = calibration_document(
        "extrinsics",
        inputs={"sources": [str(source_a), str(source_b)], "topics": list(topics), "board": board,
                "models": list(models), "intrinsics": {a.name: a.intrinsics_source, b.name: b.intrinsics_source},
                "simultaneous_views": result.n_used, "views_used": [list(p) for p in result.pairs]},
        transforms=[transform_entry(name_a, name_b, result.T,
                                    f"T_{name_a}_{name_b} from {result.n_used} simultaneous board views")],
        cameras={a.name: a.entry, b.name: b.entry},
        uncertainties={f"T_{name_a}_{name_b}": {
            "frame": f"errors (rotation vector, translation) in {name_a}",
            "corner_noise": {"rotation_sd_deg": result.rotation_sd_deg, "translation_sd_m": result.translation_sd_m},
            "view_scatter": {"rotation_sd_deg": result.scatter_rotation_sd_deg,
                             "translation_sd_m": result.scatter_translation_sd_m}}},
        residuals={"rotation_rms_deg": spread.rotation_rms_deg, "rotation_max_deg": spread.rotation_max_deg,
                   "translation_rms_m": spread.translation_rms_m, "translation_max_m": spread.translation_max_m,
                   "scatter_ratio": result.scatter_ratio, "baseline_m": float(np.linalg.norm(result.T[:3, 3])),
                   "rms_px": {a.name: a.rms_px, b.name: b.rms_px},
                   "rejected": {a.name: a.rejected, b.name: b.rejected}})
    write_calibration(out, doc, overwrite=overwrite)


def _report(result: ExtrinsicCalibration) -> Report:
    a, b = result.names
    spread = result.spread
    report = Report(f"Extrinsics T_{a}_{b}")
    report.text(f"{result.n_used} simultaneous views; baseline {np.linalg.norm(result.T[:3, 3]) * 1000:.2f} mm; "
                f"per-view spread: rotation RMS {spread.rotation_rms_deg:.3f} deg (max {spread.rotation_max_deg:.3f}), "
                f"translation RMS {spread.translation_rms_m * 1000:.2f} mm (max {spread.translation_max_m * 1000:.2f}). "
                f"The views scatter {result.scatter_ratio:.1f} times what the corner noise predicts (1 when the corners "
                f"are the only error; intrinsic errors raise it).\n")
    report.table(["uncertainty (1 sd)", "rotation x y z (deg)", "translation x y z (mm)"],
                 [["corner noise", _triple(result.rotation_sd_deg), _triple(result.translation_sd_m * 1e3)],
                  ["view scatter", _triple(result.scatter_rotation_sd_deg),
                   _triple(result.scatter_translation_sd_m * 1e3)]])
    labels = [pa for pa, _ in result.pairs]
    report.bars("rotation_spread", "each view's rotation from the mean (deg)", labels, spread.rotation_deg, "deg")
    report.bars("translation_spread", "each view's translation from the mean (mm)", labels,
                spread.translation_m * 1000, "mm")
    rejected = [[c.name, view, why] for c in result.cameras for view, why in c.rejected.items()]
    if rejected:
        report.table(["camera", "rejected view", "why"], rejected)
    return report


def _triple(values) -> str:
    return " ".join(f"{v:.4f}" for v in values)
