"""A camera's intrinsics from board images (a folder, a glob or a session log's topic): ``gazerig calibrate intrinsics``.

The math lives in :mod:`calibrate.boards` and :mod:`calibrate.intrinsics`; this module gathers the
views, calls it, and writes :mod:`calibrate.files` / :mod:`calibrate.report`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from acquire.errors import ConfigError
from calibrate.boards import BoardSpec, detect_boards, parse_board
from calibrate.files import calibration_document, write_calibration
from calibrate.intrinsics import MODELS, IntrinsicCalibration, calibrate_intrinsics
from calibrate.report import Report, coverage_image
from calibrate.views import View, load_views


def calibrate_views(views: list[View], board: BoardSpec | str, model: str) -> tuple[IntrinsicCalibration, list]:
    """Detect the board in every view and calibrate; also the detections (None where not found)."""
    if model not in MODELS:
        raise ConfigError(f"model {model!r}: one of {', '.join(MODELS)}")
    board = parse_board(board) if isinstance(board, str) else board
    detections = [d for d, _ in detect_boards([view.image for view in views], board)]
    return calibrate_intrinsics(detections, model), detections


def camera_entry(calibration: IntrinsicCalibration) -> dict:
    width, height = calibration.image_size
    return {"width": width, "height": height, "distortion_model": calibration.model,
            "K": calibration.K.reshape(-1), "D": calibration.D.reshape(-1)}


def intrinsics(source: str, board: str, *, camera: str, model: str = "plumb_bob", topic: str = "",
               out: str | Path, report_dir: str | Path | None = None, overwrite: bool = False) -> IntrinsicCalibration:
    """Calibrate ``camera`` from the board views of ``source``; write the calibration file (and report)."""
    views = load_views(source, topic)
    result, detections = calibrate_views(views, board, model)
    names = [views[i].name for i in result.views]
    doc = calibration_document(
        "intrinsics", inputs={"source": source, "topic": topic, "board": board, "model": model,
                              "views": len(views), "views_used": len(result.views)},
        cameras={camera: camera_entry(result)}, uncertainties={camera: dict(result.std)},
        residuals={"rms_px": result.rms_px, "per_view_rms_px": dict(zip(names, result.per_view_rms_px)),
                   "rejected": {views[r.index].name: r.reason for r in result.rejected},
                   "coverage": result.coverage})
    write_calibration(out, doc, overwrite=overwrite)
    if report_dir is not None:
        _intrinsics_report(camera, result, views, detections).write(report_dir)
    return result


def _intrinsics_report(camera: str, result: IntrinsicCalibration, views: list[View], detections: list) -> Report:
    report = Report(f"Intrinsics of {camera}")
    report.text(f"{len(result.views)} of {len(views)} views used; RMS reprojection error {result.rms_px:.3f} px; "
                f"image coverage {result.coverage:.0%} of a {result.coverage_grid[0]}x{result.coverage_grid[1]} grid.\n")
    report.table(["parameter", "value", "std"], [[k, float(v), float(result.std.get(k, float("nan")))] for k, v in
                                                 zip(("fx", "fy", "cx", "cy"), (result.fx, result.fy, result.cx,
                                                                                result.cy))])
    names = [views[i].name for i in result.views]
    median = float(np.median(result.per_view_rms_px))
    report.bars("view_errors", "reprojection RMS per view (px); the line is 3x the median", names,
                result.per_view_rms_px, "px", reference=3 * median)
    if result.rejected:
        report.table(["rejected view", "why"], [[views[r.index].name, r.reason] for r in result.rejected])
    corners = [detections[i].image_points for i in result.views]
    width, height = result.image_size
    report.image("coverage", "where the board's corners fell in the image",
                 coverage_image(np.concatenate(corners) if corners else np.empty((0, 2)), width, height))
    return report
