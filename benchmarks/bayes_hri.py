"""The HRI hierarchy (estimate/hri): its memory and speed on the paper's supports, and its errors on the simulated
HRI protocol in the layout of seed-4's Tables 4-7.

Printed, measured in this run:

* the naive joint's size on the supports (states x 8 bytes, before any observation variable; the paper reports
  ~49 GB for its naive joint) beside the hierarchy's peak memory for one frame (tracemalloc) -- goal 200 MB;
* frames a second for the whole hierarchy on one core (goal 30), beside the same frames with the feature
  submodel's compiled loop replaced by the pure-numpy brute force on the coarse grid (baseline: how much
  the separable inference saves, per state);
* over the subjects (the simulated hri_kinect protocol: three stops at 3, 2.25 and 1.5 m, at each the head
  turned +-25 deg yaw and +-15 pitch while the eyes hold the robot, otherwise fixating the robot and wall
  targets from 0.95 to 2.05 m high), the mean absolute error of theta (yaw) and phi (pitch) against the true
  gaze for each submodel alone, the context-weighted mixture and the mixture with uniform weights: with
  hand-labelled-equivalent landmarks (Tables 4-5) and with an off-the-shelf detector's (Tables 6-7).

Asserts nothing. About 30 s a subject and kind of landmarks at the default 50 s sessions, one frame in 6.

``--stripes 0.4,0.9,1.4,1.9,2.25`` puts the wall targets from near the floor to near the ceiling: the gaze's pitch
then varies (it stays within a few degrees of level with the scenario's), which tests whether pitch is estimated.

    python benchmarks/bayes_hri.py [--subjects 11] [--duration 50] [--every 6] [--landmarks both] [--stripes H,..]
                                   [--fit-weights]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import tracemalloc

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.frames import invert_transform, transform_points
from drivers.sim.catalog import generate_session, load_scenario
from estimate.hri.features import face_frame
from estimate.hri.hierarchy import HEAD_POSE_FEATURES, FaceFrame, GazeHierarchy
from estimate.hri.mixture import SUBMODELS, WEIGHTS
from estimate.hri.supports import Supports

CONFIGS = {**{name: (name,) for name in SUBMODELS}, "mixture": SUBMODELS, "uniform weights": SUBMODELS}
UNIFORM = {context: (0.25, 0.25, 0.25, 0.25) for context in WEIGHTS}


def _T(record) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(record.quat_xyzw).as_matrix()
    T[:3, 3] = record.translation_m
    return T


def subject_frames(seed: int, duration_s: float, every: int, landmarks: str = "labelled",
                   stripes_m: tuple[float, ...] | None = None):
    """The session's landmark frames (one in ``every``) with the true gaze angles (theta, phi) from the sellion; a
    frame without landmarks keeps the last head ROI (the prediction and the detector's class answer it, as in
    the hri_gaze estimator). ``stripes_m``: the wall targets' heights instead of the scenario's."""
    scenario = dataclasses.replace(load_scenario("hri_kinect").scenario, landmarks=landmarks)
    if stripes_m:
        scenario = dataclasses.replace(scenario, stripe_heights_m=tuple(stripes_m))
    session = generate_session(scenario, seed=seed, duration_s=duration_s)
    gt = session.ground_truth
    T_kinect_world = invert_transform(np.array(gt["T_world_kinect"]))
    nasion_head = np.array(gt["face_landmarks_head"]["nasion"])
    by_topic: dict[str, list] = {}
    for _, topic, record in session.records:
        by_topic.setdefault(topic, []).append(record)
    heads, fixations = by_topic["/gt/head"], by_topic["/gt/fixation"]
    head_t, fix_t = np.array([h.t_ns for h in heads]), np.array([f.t_ns for f in fixations])
    detections = {d.t_ns: d for d in by_topic["/kinect/face_detection"]}
    calibration = by_topic["/kinect/calibration"][0]
    frames, roi = [], None
    for keypoints in by_topic["/kinect/face"][::every]:
        head = heads[min(int(np.searchsorted(head_t, keypoints.t_ns)), len(heads) - 1)]
        fixation = fixations[max(int(np.searchsorted(fix_t, keypoints.t_ns, side="right")) - 1, 0)]
        se = transform_points(T_kinect_world @ _T(head), nasion_head)
        d = transform_points(T_kinect_world, np.array(fixation.translation_m)) - se
        d /= np.linalg.norm(d)
        truth = (np.degrees(np.arctan2(d[0], -d[2])), np.degrees(np.arcsin(d[1])))
        detection = detections.get(keypoints.t_ns)
        rough = detection.pose if detection is not None and detection.valid else None
        frame = face_frame(keypoints, calibration, rough_pose=rough)
        if frame is None and roi is not None:
            frame = FaceFrame(roi, rough_pose=rough, distance_m=float(np.linalg.norm(roi)) * 1e-3)
        if frame is not None:
            roi = frame.roi_centre_mm
            frames.append((frame, truth))
    return frames


def run(frames, use, weights) -> np.ndarray:
    hierarchy = GazeHierarchy(weights=weights, use=use)
    errors = []
    for frame, (theta, phi) in frames:
        e = hierarchy.step(frame).estimate
        errors.append((abs(e.theta_deg - theta), abs(e.phi_deg - phi)))
    return np.array(errors)


def memory_and_speed(frames) -> None:
    s = Supports.paper()
    print(f"supports {' x '.join(map(str, s.shape))} = {s.states:,} states; a float64 joint table "
          f"{s.states * 8 / 1e9:.2f} GB before any observation variable (the paper's naive joint: ~49 GB)")
    import psutil

    rss0 = psutil.Process().memory_info().rss
    hierarchy = GazeHierarchy()
    hierarchy.step(frames[0][0])  # compile the loop before measuring
    tracemalloc.start()
    hierarchy.step(frames[1][0])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    for frame, _ in frames[:20]:
        hierarchy.step(frame)
    rss_mb = (psutil.Process().memory_info().rss - rss0) / 1e6
    t0 = time.perf_counter()
    for frame, _ in frames:
        hierarchy.step(frame)
    per_frame_s = (time.perf_counter() - t0) / len(frames)
    print(f"hierarchy: peak {peak / 1e6:.1f} MB allocated for a frame, the process {rss_mb:.0f} MB larger after 20 "
          f"frames (numba's compiler included; goal <= 200 MB); {1 / per_frame_s:.0f} frames/s on one core "
          f"(goal >= 30), {per_frame_s * 1e3:.1f} ms a frame")
    from estimate.hri.inference import brute_force_posterior, feature_posterior
    from estimate.hri.submodels import prediction_prior

    coarse = Supports.coarse()
    frame = frames[0][0]
    prior = prediction_prior(coarse, None, frame.roi_centre_mm)
    head = [f for f in frame.features if f.name in HEAD_POSE_FEATURES]
    t0 = time.perf_counter()
    brute_force_posterior(coarse, prior, head)
    brute_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    feature_posterior(coarse, prior, head)
    fast_s = time.perf_counter() - t0
    print(f"feature head pose on the coarse grid ({coarse.states:,} states): brute force {brute_s * 1e3:.0f} ms, "
          f"separable {fast_s * 1e3:.1f} ms (baseline, same run: {brute_s / fast_s:.0f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--subjects", type=int, default=11)
    parser.add_argument("--duration", type=float, default=50.0)
    parser.add_argument("--every", type=int, default=6)
    parser.add_argument("--landmarks", choices=("both", "labelled", "detector"), default="both")
    parser.add_argument("--stripes", type=lambda text: tuple(float(v) for v in text.split(",")), default=None,
                        help="the wall targets' heights, m, comma-separated (default the scenario's 0.95-2.05 m)")
    parser.add_argument("--fit-weights", action="store_true",
                        help="fit the mixture's weights on 6 other subjects (seeds 100-105) and print the table")
    args = parser.parse_args()
    wall0 = time.perf_counter()
    if args.fit_weights:
        from estimate.hri.weights_fit import fit_weights

        weights, counts = fit_weights([subject_frames(seed, args.duration, args.every) for seed in range(100, 106)])
        for context in WEIGHTS:
            print(f"    {context!r}: {weights[context]},  # {counts.get(context, 0)} frames")
        return
    kinds = ("labelled", "detector") if args.landmarks == "both" else (args.landmarks,)
    titles = {"labelled": ("Tables 4-5", "hand-labelled equivalent: every visible landmark, 1 px of noise",
                           "21.05 / 10.03"),
              "detector": ("Tables 6-7", "an off-the-shelf detector's: 2 px, landmarks and whole faces lost more "
                           "often farther away", "36.04 / 10.69")}
    for n, kind in enumerate(kinds):
        sessions = [subject_frames(seed, args.duration, args.every, kind, args.stripes)
                    for seed in range(args.subjects)]
        if n == 0:
            memory_and_speed(sessions[0])
        table, what, paper = titles[kind]
        print(f"\n{table} layout: mean absolute error, deg, {args.subjects} subjects; landmarks {what} (with the "
              f"Kinect's depth noise)")
        truth = np.abs(np.array([angles for frames in sessions for _, angles in frames])).mean(axis=0)
        print(f"  (the true gaze's mean |theta| / |phi| from looking into the camera: {truth[0]:.1f} / "
              f"{truth[1]:.1f})")
        print(f"  {'submodel':>16s}  {'theta':>7s}  {'phi':>7s}")
        for name, use in CONFIGS.items():
            errors = np.vstack([run(frames, use, UNIFORM if name == "uniform weights" else None)
                                for frames in sessions])
            theta, phi = errors.mean(axis=0)
            note = {"prediction": "  (alone it sees nothing: the prior, looking into the camera)",
                    "rough_pose": "  (no pitch in a face detector's class)"}.get(name, "")
            print(f"  {name:>16s}  {theta:7.2f}  {phi:7.2f}{note}")
        print(f"  (seed-4: {paper} deg)")
    print(f"\nwall time {time.perf_counter() - wall0:.0f} s")


if __name__ == "__main__":
    main()
