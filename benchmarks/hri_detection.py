"""How fast the HRI feature detection runs on Kinect frames, and how well its landmarks hold at a Kinect's
distances (estimate/hri/detection.py).

Frames: matplotlib's Grace Hopper portrait scaled so that its Haar face box is the width of a ~0.18 m face
that a Kinect v1 (fx 525 px) sees at 1.5, 2.25 and 3 m, on a 640 x 480 grey frame, with a little noise per
frame. Printed per distance: milliseconds a frame on one core for the whole detection (Haar frontal + profile
both ways, dlib's HOG detector and 68-point model on the upscaled crop, pupils) on the whole frame, and as
``hri_features`` runs it (a face of the last frame's size about it first); the ratio of the latter to the
baseline; and, as it runs, the share of frames with landmarks and the landmarks' median and 95th-percentile
distance (frame pixels) from the full-resolution portrait's landmarks scaled down. The baseline, measured in the same run on the
same frames, is the Haar frontal-face cascade alone on the whole frame (what finding the face costs without the
rough pose and the landmarks). Asserts nothing.

    python benchmarks/hri_detection.py [--frames 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads its BLAS

import cv2  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from estimate.face_detection import cascade  # noqa: E402
from estimate.hri.detection import IBUG_68, detect_face_rgbd  # noqa: E402

FX_PX = 525.0
FACE_M = 0.18  # a Haar face box's width on the head


def kinect_frames(gray: np.ndarray, box_px: float, count: int, rng: np.random.Generator):
    full = detect_face_rgbd(gray)
    k = box_px / full.box_px[2]
    small = cv2.resize(gray, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    frame = np.full((480, 640), 128, np.uint8)
    h, w = min(small.shape[0], 480), min(small.shape[1], 640)
    oy, ox = (480 - h) // 2, (640 - w) // 2
    frame[oy:oy + h, ox:ox + w] = small[:h, :w]
    truth = {label: (v + 0.5) * k - 0.5 + (ox, oy) for label, v in full.landmarks_px.items()}  # pixel centres
    for _ in range(count):
        noisy = np.clip(frame + rng.normal(0, 2.0, frame.shape), 0, 255).astype(np.uint8)
        yield noisy, truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    gray = cv2.imread(str(Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"), cv2.IMREAD_GRAYSCALE)
    rng = np.random.default_rng(args.seed)
    frontal = cascade("haarcascade_frontalface_default.xml")
    detect_face_rgbd(gray)  # load the models before timing
    print(f"{'distance':>9} {'ms/frame':>9} {'tracked ms':>11} {'baseline ms':>12} {'ratio':>6} {'landmarks':>10} "
          f"{'median px':>10} {'p95 px':>7}")
    for distance_m in (1.5, 2.25, 3.0):
        frames = list(kinect_frames(gray, FX_PX * FACE_M / distance_m, args.frames, rng))
        t0 = time.perf_counter()
        for frame, _ in frames:
            detect_face_rgbd(frame)
        ms = (time.perf_counter() - t0) / len(frames) * 1e3
        t0 = time.perf_counter()
        faces, near = [], None
        for frame, _ in frames:  # as hri_features runs: the last frame's face searched about first
            faces.append(detect_face_rgbd(frame, near=near))
            near = faces[-1].box_px if faces[-1] is not None else None
        tracked_ms = (time.perf_counter() - t0) / len(frames) * 1e3
        t0 = time.perf_counter()
        for frame, _ in frames:
            frontal.detectMultiScale(frame, scaleFactor=1.1, minNeighbors=4, minSize=(20, 20))
        baseline_ms = (time.perf_counter() - t0) / len(frames) * 1e3
        errors = [np.linalg.norm(face.landmarks_px[label] - truth[label])
                  for face, (_, truth) in zip(faces, frames) if face is not None and face.landmarks_px
                  for label in IBUG_68]
        found = sum(1 for face in faces if face is not None and face.landmarks_px) / len(faces)
        median, p95 = (np.median(errors), np.percentile(errors, 95)) if errors else (np.nan, np.nan)
        ratio = tracked_ms / baseline_ms
        print(f"{distance_m:>8.2f}m {ms:>9.1f} {tracked_ms:>11.1f} {baseline_ms:>12.1f} {ratio:>5.2f}x "
              f"{found:>9.0%} {median:>10.2f} {p95:>7.2f}")


if __name__ == "__main__":
    main()
