"""Fixtures of the calibration tests."""

import pytest


@pytest.fixture
def chessboard(shared_data):
    """OpenCV's 13 real stereo chessboard pairs (``../shared/data/chessboard``: left01.jpg ... right14.jpg)."""
    folder = shared_data / "chessboard"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    return folder
