"""gazerig calibrate intrinsics on OpenCV's real chessboard images and on ChArUco views, and its errors."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibrate.boards import parse_board
from calibrate.files import read_calibration
from rigs.cli import main


@pytest.mark.external
def test_intrinsics_of_the_left_camera_with_its_report(chessboard, tmp_path, capsys):
    out, report = tmp_path / "left.yaml", tmp_path / "report"
    assert main(["calibrate", "intrinsics", str(chessboard / "left*.jpg"), "--board", "chessboard:9x6:0.025",
                 "--camera", "left", "--out", str(out), "--report", str(report)]) == 0
    assert "13 views, RMS 0.19" in capsys.readouterr().out
    doc = read_calibration(out)
    left = doc["cameras"]["left"]
    assert (left["width"], left["height"], left["distortion_model"]) == (640, 480, "plumb_bob")
    K = np.array(left["K"]).reshape(3, 3)
    assert K[0, 0] == pytest.approx(532.8, abs=1.5) and K[1, 2] == pytest.approx(233.9, abs=1.5)
    assert doc["residuals"]["rms_px"] == pytest.approx(0.196, abs=0.01)
    assert set(doc["residuals"]["per_view_rms_px"]) == {f"left{n:02d}.jpg" for n in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11,
                                                                                    12, 13, 14)}
    text = (report / "report.md").read_text(encoding="utf-8")
    assert "13 of 13 views used" in text and (report / "view_errors.png").is_file() and (report / "coverage.png").is_file()


def test_no_images_and_too_few_views_are_one_line_errors(tmp_path, capsys):
    assert main(["calibrate", "intrinsics", str(tmp_path / "none*.png"), "--board", "chessboard:9x6:0.025",
                 "--out", str(tmp_path / "x.yaml")]) == 2
    assert "no images there" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "blank1.png"), np.full((120, 160), 255, np.uint8))
    code = main(["calibrate", "intrinsics", str(tmp_path / "blank*.png"), "--board", "chessboard:9x6:0.025",
                 "--out", str(tmp_path / "x.yaml")])
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "view" in err
    assert not (tmp_path / "x.yaml").exists()
    assert main(["calibrate", "intrinsics", str(tmp_path), "--board", "chessboard:9:0.025",
                 "--out", str(tmp_path / "x.yaml")]) == 2
    assert "chessboard" in capsys.readouterr().err


def _charuco_views(folder, spec, K, n=12, seed=4):
    """Views of a ChArUco board through a distortion-free pinhole K: its generated image warped by
    the homography K [r1 r2 t] of a random tilted pose, 0.5-0.8 m away."""
    square_px, margin_px = 120, 40
    size = (spec.cols * square_px + 2 * margin_px, spec.rows * square_px + 2 * margin_px)
    board = spec.charuco_board().generateImage(size, marginSize=margin_px)
    # board metres -> board image pixels: corner j (x = j s) sits at margin + (j + 1) square - 0.5
    offset = margin_px + square_px - 0.5
    A = np.array([[square_px / spec.square_m, 0, offset], [0, square_px / spec.square_m, offset], [0, 0, 1.0]])
    centre = np.array([(spec.cols - 2) * spec.square_m / 2, (spec.rows - 2) * spec.square_m / 2, 0.0])
    rng = np.random.default_rng(seed)
    for k in range(n):
        R = Rotation.from_euler("xyz", [*rng.uniform(-30, 30, 2), rng.uniform(-20, 20)], degrees=True).as_matrix()
        t = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.5, 0.8)]) - R @ centre
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ np.linalg.inv(A)
        view = cv2.warpPerspective(board, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=128)
        cv2.imwrite(str(folder / f"view{k:02d}.png"), view)


def test_charuco_intrinsics_from_a_folder(tmp_path, capsys):
    spec = parse_board("charuco:5x7:0.04:0.03:DICT_4X4_50")
    K = np.array([[520.0, 0.0, 322.0], [0.0, 520.0, 241.0], [0.0, 0.0, 1.0]])
    _charuco_views(tmp_path, spec, K)
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", "intrinsics", str(tmp_path), "--board", str(spec), "--out", str(out)]) == 0
    assert "12 views" in capsys.readouterr().out
    doc = read_calibration(out)
    fitted = np.array(doc["cameras"]["camera"]["K"]).reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]]
    std = np.array([doc["uncertainties"]["camera"][k] for k in ("fx", "fy", "cx", "cy")])
    errors = fitted - K[[0, 1, 0, 1], [0, 1, 2, 2]]
    assert np.all(np.abs(errors) < np.minimum(3 * std, 3.0)), (errors, std)  # within the reported sigmas, and 3 px
    assert doc["residuals"]["rms_px"] < 0.3
