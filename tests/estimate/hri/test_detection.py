"""Facial features on real photographs: matplotlib's Grace Hopper portrait (frontal), Debian's opencv-doc
sample photos of faces turned to either side (installed by ``make test``), and pupils and depths on made-up
patches whose answers are known."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("dlib", reason="needs gazerig[hri]")

from estimate.hri.detection import (IBUG_68, MIN_EYE_PX, detect_face_rgbd, landmark_depths_m,  # noqa: E402
                                    pupil_px, rough_pose_face)
from tests.estimate.hri.conftest import in_frame, on_kinect_frame, portrait_bgr  # noqa: E402

OPENCV_DOC = Path("/usr/share/doc/opencv-doc")


def portrait_gray() -> np.ndarray:
    return cv2.cvtColor(portrait_bgr(), cv2.COLOR_BGR2GRAY)


def kinect_frame(gray: np.ndarray, face_px: float) -> tuple[np.ndarray, float, tuple]:
    """``gray`` scaled so that its Haar face box is ``face_px`` wide, on a 640 x 480 grey frame: the frame, the
    scale and the pasted image's offset."""
    k = face_px / rough_pose_face(gray)[0][2]
    frame, offset = on_kinect_frame(gray, k)
    return frame, k, offset


def opencv_doc_photo(path: str) -> np.ndarray:
    file = OPENCV_DOC / path
    if not file.exists():
        pytest.skip(f"{file} is missing: apt-get install opencv-doc (make test does)")
    return cv2.imread(str(file), cv2.IMREAD_GRAYSCALE)


def test_a_frontal_portrait_gives_every_labelled_landmark_in_the_subjects_sides():
    face = detect_face_rgbd(portrait_gray())
    assert face.pose == "frontal" and face.score > 5
    p = face.landmarks_px
    assert set(p) == set(IBUG_68) | {"pupil_left", "pupil_right"}
    # facing the camera the subject's right is the image's left
    assert p["eye_outer_right"][0] < p["eye_inner_right"][0] < p["nose_tip"][0] < p["eye_inner_left"][0] \
        < p["eye_outer_left"][0]
    assert p["mouth_right"][0] < p["nose_tip"][0] < p["mouth_left"][0]
    assert p["nasion"][1] < p["nose_tip"][1] < p["mouth_left"][1] < p["chin"][1]
    for side in ("left", "right"):  # she looks into the camera: each pupil near the middle of its eye
        outer, inner, pupil = p[f"eye_outer_{side}"], p[f"eye_inner_{side}"], p[f"pupil_{side}"]
        along = np.dot(pupil - outer, inner - outer) / np.dot(inner - outer, inner - outer)
        assert 0.3 < along < 0.7
        assert abs(pupil[1] - (outer[1] + inner[1]) / 2) < 0.25 * np.linalg.norm(inner - outer)


@pytest.mark.parametrize("face_px", [31, 52])  # the Haar box of a face (~0.18 m) a Kinect sees at 3 m and 1.8 m
def test_landmarks_hold_at_a_kinects_distances(face_px):
    gray = portrait_gray()
    full = detect_face_rgbd(gray).landmarks_px
    frame, k, offset = kinect_frame(gray, face_px)
    small = detect_face_rgbd(frame)
    assert small is not None and small.pose == "frontal"
    errors = [np.linalg.norm(small.landmarks_px[label] - in_frame(full[label], k, offset)) for label in IBUG_68]
    assert np.median(errors) < 1.0 and max(errors) < 3  # pixels of the small frame
    p = small.landmarks_px
    for side in ("left", "right"):
        eye_px = np.linalg.norm(p[f"eye_outer_{side}"] - p[f"eye_inner_{side}"])
        assert (f"pupil_{side}" in p) == (eye_px >= MIN_EYE_PX)
        if f"pupil_{side}" in p:
            assert np.linalg.norm(p[f"pupil_{side}"] - in_frame(full[f"pupil_{side}"], k, offset)) < 1.5


@pytest.mark.parametrize("photo, side", [("examples/data/messi5.jpg", "left"),  # looks down to his left
                                         ("opencv4/html/227943776_1.jpg", "right")])  # turned to his right
def test_the_rough_pose_class_names_the_side_a_real_face_is_turned_to(photo, side):
    found = rough_pose_face(opencv_doc_photo(photo))
    assert found is not None and found[1] in (side, f"{side}_frontal")


def test_a_plausibility_check_passes_over_a_hit_and_no_hit_is_none():
    gray = portrait_gray()
    assert rough_pose_face(gray, plausible=lambda box: False) is None
    assert detect_face_rgbd(np.full((240, 320), 90, np.uint8)) is None


def eye_patch(pupil_xy: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A bright almond eye with a dark disc (r 4 px) at ``pupil_xy`` and its six-point contour."""
    image = np.full((40, 60), 200, np.uint8)
    contour = np.array([[10, 20], [22, 13], [38, 13], [50, 20], [38, 27], [22, 27]], float)
    cv2.fillPoly(image, [contour.astype(np.int32)], 235)
    shift = 16  # cv2 draws at 1/16 px
    cv2.circle(image, (round(pupil_xy[0] * shift), round(pupil_xy[1] * shift)), 4 * shift, 30, -1, cv2.LINE_AA, 4)
    return image, contour


@pytest.mark.parametrize("pupil", [(30.0, 20.0), (24.5, 19.0), (36.3, 21.2)])
def test_the_pupil_is_the_dark_blobs_centre(pupil):
    image, contour = eye_patch(pupil)
    assert pupil_px(image, contour) == pytest.approx(np.array(pupil), abs=0.35)


def test_an_eye_too_small_has_no_pupil():
    image, contour = eye_patch((30.0, 20.0))
    tiny = contour[0] + (contour - contour[0]) * (MIN_EYE_PX * 0.9 / 40)  # corners 0.9 MIN_EYE_PX apart
    assert pupil_px(image, tiny) is None


def test_depths_are_window_medians_of_valid_pixels_at_the_depth_images_scale():
    depth = np.zeros((240, 320), np.uint16)
    depth[100:110, 150:160] = 1500
    depth[104, 154] = 3000  # an outlier the median ignores
    depth[50:52, 50:51] = 2000  # two valid pixels only: no depth
    depth[0:3, 0:3] = 1200  # a corner
    uv = np.array([[309.0, 209.0], [101.0, 101.0], [600.0, 20.0], [0.4, 0.4], [-9.0, -9.0], [700.0, 100.0]])
    z = landmark_depths_m(depth, 1e-3, uv, (640, 480))  # colour pixels of a 640 x 480 image
    assert z[0] == pytest.approx(1.5) and math.isnan(z[1]) and math.isnan(z[2])
    assert z[3] == pytest.approx(1.2) and math.isnan(z[4]) and math.isnan(z[5])  # points off the image have none


def test_without_dlib_the_error_names_the_install(monkeypatch):
    import builtins

    from acquire.errors import ConfigError
    from estimate.hri import detection

    real_import = builtins.__import__

    def no_dlib(name, *args, **kwargs):
        if name == "dlib":
            raise ImportError("no dlib", name="dlib")
        return real_import(name, *args, **kwargs)

    detection._dlib_models.cache_clear()
    monkeypatch.setattr(builtins, "__import__", no_dlib)
    try:
        with pytest.raises(ConfigError, match=r"dlib is missing\): pip install 'gazerig\[hri\]'"):
            detection.check_landmark_model()
    finally:
        monkeypatch.undo()
        detection._dlib_models.cache_clear()


def test_the_last_faces_neighbourhood_is_searched_first_and_the_frame_after_it(monkeypatch):
    from estimate.hri import detection

    frame, _, _ = kinect_frame(portrait_gray(), 70)
    frame = np.roll(frame, (60, 150), axis=(0, 1))  # the face off the frame's middle: the crop is offset
    whole = detect_face_rgbd(frame)
    searched = []
    real = detection.rough_pose_face
    monkeypatch.setattr(detection, "rough_pose_face", lambda gray, **kw: searched.append(gray.shape) or real(gray, **kw))
    about = detect_face_rgbd(frame, near=whole.box_px)
    assert searched == [(3 * whole.box_px[3], 3 * whole.box_px[2])]  # the crop answered, the frame was not searched
    assert about.pose == whole.pose and np.allclose(about.box_px, whole.box_px, atol=4)
    # a box a cascade step apart moves dlib's crop: its landmarks move by the detector's own jitter
    moved_px = [np.linalg.norm(about.landmarks_px[k] - whole.landmarks_px[k]) for k in whole.landmarks_px]
    assert np.median(moved_px) < 0.5 and max(moved_px) < 0.05 * whole.box_px[2]
    searched.clear()
    moved = detect_face_rgbd(frame, near=(10, 10, 70, 70))  # where the face is not
    assert searched == [(150, 150), frame.shape] and moved.box_px == whole.box_px  # the crop: (0, 0) to (150, 150)


def test_a_profiles_one_haar_eye_is_the_eye_it_shows(monkeypatch):
    from estimate.hri import detection

    box, eye = (100, 100, 100, 100), np.array([130.0, 140.0])
    gray = np.zeros((300, 300), np.uint8)
    monkeypatch.setattr(detection, "find_eyes", lambda gray, box: (eye, None))
    assert set(detection._haar_eye_regions(gray, box, "right")) == {"left"}  # turned to their right: the left eye
    assert set(detection._haar_eye_regions(gray, box, "left")) == {"right"}
    assert set(detection._haar_eye_regions(gray, box, "frontal")) == {"right"}  # facing: the image's left eye
    monkeypatch.setattr(detection, "find_eyes", lambda gray, box: (eye, eye + (40, 0)))
    assert detection._haar_eye_regions(gray, box, "right") == {}  # two eyes in profile: which is which is unknown
    regions = detection._haar_eye_regions(gray, box, "left_frontal")
    assert set(regions) == {"left", "right"} and regions["right"].mean(axis=0) == pytest.approx(eye)


@pytest.mark.parametrize("face_px", [None, 52])
def test_a_face_without_landmarks_gets_its_pupils_from_the_haar_eye_regions(face_px, monkeypatch):
    from estimate.hri import detection

    gray = portrait_gray()
    full = detect_face_rgbd(gray).landmarks_px
    frame, k, offset = (gray, 1.0, (0, 0)) if face_px is None else kinect_frame(gray, face_px)
    monkeypatch.setattr(detection, "_landmarks_68", lambda gray, box: None)  # as for a face dlib does not confirm
    face = detect_face_rgbd(frame)
    assert set(face.landmarks_px) == {"pupil_left", "pupil_right"}
    for side in ("left", "right"):  # near the pupils found in dlib's contours: a tenth of the eye, or 1.5 px
        eye_px = np.linalg.norm(full[f"eye_outer_{side}"] - full[f"eye_inner_{side}"]) * k
        error_px = np.linalg.norm(face.landmarks_px[f"pupil_{side}"] - in_frame(full[f"pupil_{side}"], k, offset))
        assert error_px < max(1.5, 0.1 * eye_px)
