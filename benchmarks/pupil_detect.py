"""How fast and how well the pupil estimator finds the pupil in IR eye images (estimate/pupil.py).

Renders the simulated lab's ray-traced eye images (drivers.sim.eye_camera.render_eye_image, 320 x
240 mono8, 3 grey levels of noise) for drawn subjects looking over seed-3's calibration range
(yaw +-30, pitch -30..25 deg), half of them with the upper lid open (4.5 mm above the eyeball
centre, following the gaze) and half with it past the pupil's centre (0.2-1.5 mm below it), and runs
estimate.pupil.detect_pupil on each. Printed: milliseconds a frame on one core (all, and the clear ones), the centre's error
against the refracted outline's ellipse centre (pupil_ellipse_image) on the clear frames, the
share of clear frames accepted and of lid-covered frames rejected (confidence < MIN_CONFIDENCE).
The baseline, measured in the same run on the same frames, is the simulator's own threshold-and-
contour detector (drivers.sim.eye_camera.detect_pupil: no sub-pixel edges, no confidence).
Asserts nothing.

    python benchmarks/pupil_detect.py [--frames 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy loads its BLAS

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from drivers.sim.eye_camera import HeadsetGeometry, detect_pupil as threshold_detector  # noqa: E402
from drivers.sim.eye_camera import pupil_ellipse_image, render_eye_image  # noqa: E402
from drivers.sim.eyes import EyeModel  # noqa: E402
from drivers.sim.hmgt import direction_head  # noqa: E402
from estimate.pupil import detect_pupil  # noqa: E402


def frames(count: int, rng: np.random.Generator):
    """``(image, truth_uv_px, covered)`` for ``count`` drawn subjects, eyes, gazes and lids."""
    geometry, out = HeadsetGeometry(), []
    for k in range(count):
        eye, side = EyeModel.draw(rng), ("left", "right")[k % 2]
        axis = direction_head(rng.uniform(-30, 30), rng.uniform(-30, 25))
        covered = k % 4 >= 2
        lid_m = 0.0045 + 0.012 * axis[1] if not covered else eye.eyeball_radius_m * axis[1] - rng.uniform(2e-4, 1.5e-3)
        truth = pupil_ellipse_image(eye, side, axis, geometry)[0]
        out.append((render_eye_image(eye, side, axis, geometry, rng, noise_sd=3.0, upper_lid_m=lid_m), truth, covered))
    return out


def _timed(detector, images) -> tuple[list, float]:
    t0 = time.process_time()
    found = [detector(image) for image in images]
    return found, (time.process_time() - t0) / len(images) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(1)  # one core: OpenCV's own thread pool would spread the filters over both
    data = frames(args.frames, np.random.default_rng(args.seed))
    images = [image for image, _, _ in data]
    detect_pupil(images[0]), threshold_detector(images[0])  # imports and first-call costs out of the timing
    found, ms = _timed(detect_pupil, images)
    baseline, baseline_ms = _timed(threshold_detector, images)
    _, clear_ms = _timed(detect_pupil, [image for image, _, covered in data if not covered])

    clear = [(f, t) for f, (_, t, covered) in zip(found, data) if not covered]
    accepted = [np.linalg.norm(f.centre_uv_px - t) for f, t in clear if f is not None and not f.occluded]
    rejected = [f is None or f.occluded for f, (_, _, covered) in zip(found, data) if covered]
    baseline_clear = [np.linalg.norm(b[0] - t) for b, (_, t, covered) in zip(baseline, data)
                      if not covered and b is not None]
    print(f"{len(data)} frames, 320 x 240, half with the upper lid over more than half the pupil")
    print(f"estimate.pupil.detect_pupil: {ms:.1f} ms a frame on one core (baseline {baseline_ms:.1f} ms, "
          f"ratio {ms / baseline_ms:.1f}x); {clear_ms:.1f} ms on the clear frames (the RANSAC stops early)")
    print(f"  clear frames accepted {len(accepted)} of {len(clear)}; centre error median "
          f"{np.median(accepted):.2f} px, worst {np.max(accepted):.2f} px (goal 0.5)")
    print(f"  lid-covered frames rejected {np.mean(rejected):.0%} of {len(rejected)}")
    print(f"baseline (threshold and contour, no confidence): clear frames' centre error median "
          f"{np.median(baseline_clear):.2f} px, worst {np.max(baseline_clear):.2f} px; it rejects nothing")


if __name__ == "__main__":
    main()
