"""calibrate.boards: board text, object points, chessboard and ChArUco detection.

ChArUco truth comes from ``CharucoBoard.generateImage``'s own layout (square ``s`` px after a
``margin`` px border, so inner corner ``(j, i)`` sits at ``margin + (j + 1) s - 0.5`` in
pixel-centre coordinates); a synthetic image with perfect edges puts sub-pixel corners within
~0.05 px, so 0.1 px is the bound.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from acquire.errors import ConfigError
from calibrate.boards import BoardDetection, BoardSpec, detect_board, parse_board

CHARUCO = "charuco:5x7:0.04:0.03:DICT_4X4_50"


def test_parse_chessboard_and_charuco():
    b = parse_board("chessboard:9x6:0.025")
    assert (b.kind, b.cols, b.rows, b.square_m, b.n_corners) == ("chessboard", 9, 6, 0.025, 54)
    c = parse_board(" ChArUco : 5x7 : 0.04 : 0.03 : dict_4x4_50 ")
    assert (c.kind, c.cols, c.rows, c.square_m, c.marker_m, c.dictionary) == ("charuco", 5, 7, 0.04, 0.03, "DICT_4X4_50")
    assert c.corner_grid == (4, 6) and c.n_corners == 24
    assert parse_board(str(b)) == b and parse_board(str(c)) == c


@pytest.mark.parametrize("text, match", [
    ("chessboard:9x6", "3 ':'-separated fields"),
    ("chessboard:9by6:0.025", "COLSxROWS"),
    ("chessboard:9x6:25", r"\(0, 2\] metres"),
    ("chessboard:9x6:-0.02", r"\(0, 2\] metres"),
    ("chessboard:9x6:abc", "number of metres"),
    ("chessboard:1x6:0.025", ">= 2 inner corners"),
    ("circles:4x11:0.02", "unknown kind"),
    ("charuco:5x7:0.04:0.03", "5 ':'-separated fields"),
    ("charuco:5x7:0.04:0.05:DICT_4X4_50", "marker_m must be in"),
    ("charuco:5x7:0.04:0.03:DICT_9X9_1", "not an OpenCV ArUco dictionary"),
    ("charuco:12x12:0.04:0.03:DICT_4X4_50", "needs 72 markers"),
    (42, "text like"),
])
def test_bad_board_text_says_what_to_write(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_board(text)


def test_object_points_follow_opencv_order():
    b = parse_board("chessboard:9x6:0.025")
    p = b.object_points()
    assert p.shape == (54, 3) and np.all(p[:, 2] == 0)
    assert np.allclose(p[1], [0.025, 0, 0]) and np.allclose(p[9], [0, 0.025, 0]) and np.allclose(p[-1], [0.2, 0.125, 0])
    # a ChArUco board's ids are OpenCV's; its corners are OpenCV's shifted to the first inner corner
    c = parse_board(CHARUCO)
    opencv = c.charuco_board().getChessboardCorners()
    assert np.allclose(c.object_points(), opencv - opencv[0])
    assert np.allclose(c.object_points([5, 0]), c.object_points()[[5, 0]])
    with pytest.raises(ConfigError, match="corner ids"):
        c.object_points([24])


def _charuco_image(spec: BoardSpec, square_px: int = 80, margin_px: int = 30) -> np.ndarray:
    size = (spec.cols * square_px + 2 * margin_px, spec.rows * square_px + 2 * margin_px)
    return spec.charuco_board().generateImage(size, marginSize=margin_px)


def test_charuco_detected_where_the_generator_drew_it():
    spec = parse_board(CHARUCO)
    square, margin = 80, 30
    image = _charuco_image(spec, square, margin)
    detection, reason = detect_board(image, spec)
    assert detection is not None, reason
    assert reason == "found 24 of 24 corners" and detection.image_size == (image.shape[1], image.shape[0])
    assert np.array_equal(np.sort(detection.ids), np.arange(24))
    j, i = detection.ids % 4, detection.ids // 4
    truth = np.stack([margin + (j + 1) * square - 0.5, margin + (i + 1) * square - 0.5], axis=1)
    assert np.abs(detection.image_points - truth).max() < 0.1
    assert np.allclose(detection.object_points, spec.object_points(detection.ids))
    # colour input (RGB) gives the same corners
    colour, _ = detect_board(np.dstack([image] * 3), spec)
    assert np.allclose(colour.image_points, detection.image_points)


def test_charuco_partly_hidden_keeps_the_corners_it_sees():
    spec = parse_board(CHARUCO)
    image = _charuco_image(spec)
    image[: image.shape[0] // 2] = 255  # the top half of the board covered
    detection, _ = detect_board(image, spec)
    assert detection is not None and 6 <= len(detection.ids) < 24
    assert np.allclose(detection.object_points, spec.object_points(detection.ids))
    assert (detection.image_points[:, 1] > image.shape[0] // 2 - 40).all()


def test_no_board_gives_none_and_the_reason():
    blank = np.full((480, 640), 128, np.uint8)
    detection, reason = detect_board(blank, parse_board(CHARUCO))
    assert detection is None and "only 0 ChArUco corners" in reason and "need at least 6" in reason
    detection, reason = detect_board(blank, "chessboard:9x6:0.025")
    assert detection is None and "no 9x6 chessboard found" in reason
    with pytest.raises(ConfigError, match="grey"):
        detect_board(np.zeros((480, 640, 2), np.uint8), "chessboard:9x6:0.025")
    with pytest.raises(ConfigError, match="BoardDetection needs"):
        BoardDetection(np.zeros((3, 2)), np.zeros((2, 3)), np.arange(3), (640, 480))


def test_a_grid_found_with_corners_off_the_image_is_no_detection(monkeypatch):
    """The exhaustive chessboard search can fit a grid smaller than the board's whose corners fall off the
    image (seen on a 5x3 search of a 7x4 board's view); cornerSubPix would raise on them."""
    grid = np.stack(np.meshgrid(np.arange(5) * 40.0 - 20.0, np.arange(3) * 40.0 + 100.0), axis=-1).reshape(-1, 1, 2)
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda *a, **k: (True, grid.astype(np.float32)))
    detection, reason = detect_board(np.full((480, 640), 128, np.uint8), "chessboard:5x3:0.1")
    assert detection is None and "corners outside the image" in reason


def test_rendered_chessboard_corners_are_sub_pixel():
    """A chessboard drawn with exact (area-averaged) edges (cv2.resize INTER_AREA of a 10x image),
    black outside corner 0 as in the board frame."""
    board = parse_board("chessboard:9x6:0.025")
    scale, square, x0, y0 = 10, 30, 100.0, 80.0
    big = np.full((480 * scale, 640 * scale), 255, np.uint8)
    for r in range(board.rows + 1):
        for c in range(board.cols + 1):
            if (r + c) % 2 == 0:
                u0, v0 = int((x0 + (c - 1) * square) * scale), int((y0 + (r - 1) * square) * scale)
                big[v0: v0 + square * scale, u0: u0 + square * scale] = 0
    image = cv2.resize(big, (640, 480), interpolation=cv2.INTER_AREA)
    detection, reason = detect_board(image, board)
    assert detection is not None, reason
    j, i = board.object_points()[:, 0] / 0.025, board.object_points()[:, 1] / 0.025
    truth = np.stack([x0 + j * square - 0.5, y0 + i * square - 0.5], axis=1)
    assert np.linalg.norm(detection.image_points - truth, axis=1).max() < 0.1  # and in board order
    # turned upside down, corner 0 is still the one beside the black outer square
    turned, _ = detect_board(image[::-1, ::-1], board)
    assert np.linalg.norm(turned.image_points - ([639, 479] - truth), axis=1).max() < 0.1
