"""seed-3's comparison on the simulated lab: the hybrid model against its two baselines, and its recalibration.

The data are :func:`drivers.sim.hmgt_protocol.draw_wearings`' (subjects, wearings, calibration and
test fixations at each depth). Every method calibrates on the same fixations, those at
``calibration_depths_m`` (seed-3 ran its baselines with planes at 0.3 and 0.5 m), each point
denoised the same way (:func:`calibrate.hmgt.denoise_fixation`):

* ``proposed``: the hybrid model (:mod:`calibrate.hmgt`) with the eyeball centre the pinhole
  procedure measured;
* ``proposed_one_plane``: the same from the middle depth's points alone (0.4 m): with the centre
  measured, one plane is enough, which halves the calibration (seed-3's 114 s against 168 s);
* ``joint``: ref. [9], the centre and the regression together (:func:`calibrate.hmgt_baselines.fit_joint`);
* ``two_surfaces``: ref. [19] (:func:`calibrate.hmgt_baselines.fit_two_surfaces`).

Each is measured on the test fixations at every depth by the scene angular error (seed-3 Eq. 26):
per eye, where its line of sight meets the target's depth; and binocular, the lines' closest
point. Twice: against the targets, as seed-3 measures in its lab (the subject's own fixation error
included: ``fixation_sd_deg`` of scatter per point, a floor every method shares), and against where
each eye actually looked (its true visual axis on the target's plane; for the binocular point, the
closest point of both true axes), which only a simulation knows: the tracker's own error.

The recalibration: each later wearing's single target (fixated with the head turning) recalibrates
the subject's first-wearing model (:func:`calibrate.hmgt.recalibrate`), measured against that
wearing's own primary calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibrate import hmgt
from calibrate.hmgt_baselines import fit_joint, fit_two_surfaces
from drivers.sim.hmgt_protocol import FixationSet, ProtocolSettings, Wearing, draw_wearings

EYES = ("left", "right")
METHODS = ("proposed", "proposed_one_plane", "joint", "two_surfaces")
BASELINES = ("joint", "two_surfaces")
OUTLIER_DEG = 1.5


@dataclass
class Scores:
    """Scene angular errors (deg) of one model on one wearing's test fixations at one depth."""

    per_eye_deg: np.ndarray  # (N,) the mean of both eyes' per point, against the targets
    binocular_deg: np.ndarray  # (N,) NaN where the axes do not converge
    per_eye_to_gaze_deg: np.ndarray  # (N,) as per_eye_deg, against where each eye looked
    binocular_to_gaze_deg: np.ndarray  # (N,) against the closest point of the true axes


@dataclass
class ComparisonResult:
    settings: ProtocolSettings
    calibration_depths_m: tuple[float, ...]
    wearings: list[Wearing]
    scores: dict[str, list[dict[float, Scores]]] = field(default_factory=dict)  # method -> per wearing -> depth
    recalibrated: list[tuple[int, dict[float, Scores]]] = field(default_factory=list)  # (wearing index, scores)
    not_recalibrated: list[tuple[int, dict[float, Scores]]] = field(default_factory=list)


def _medians(fixations: FixationSet, eye: str) -> tuple[np.ndarray, np.ndarray]:
    """Each fixation's denoised pupil centre (NaN when dropped) and which were kept."""
    uv = np.full((len(fixations.targets_m), 2), np.nan)
    for k, frames in enumerate(fixations.frames_px[eye]):
        point = hmgt.denoise_fixation(frames)
        if point is not None:
            uv[k] = point.uv_px
    return uv, np.isfinite(uv[:, 0])


def _rays(w: Wearing, eye: str, uv: np.ndarray) -> np.ndarray:
    return hmgt.pupil_directions(uv, w.K, w.T_scene_eye_cam[eye][:3, :3])


def _calibration_set(w: Wearing, depths) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Per eye, per calibration depth: (pupil centres, targets) of the fixations kept by both eyes' denoising."""
    out = {eye: [] for eye in EYES}
    for d in depths:
        fixations = w.calibration[d]
        medians = {eye: _medians(fixations, eye) for eye in EYES}
        kept = medians["left"][1] & medians["right"][1]
        for eye in EYES:
            out[eye].append((medians[eye][0][kept], fixations.targets_m[kept]))
    return out


def fit_method(method: str, w: Wearing, depths) -> dict:
    """The method's per-eye model calibrated on wearing ``w``'s fixations at ``depths``."""
    data = _calibration_set(w, depths)
    models = {}
    for eye in EYES:
        uv = np.concatenate([u for u, _ in data[eye]])
        P = np.concatenate([p for _, p in data[eye]])
        if method.startswith("proposed"):
            models[eye] = hmgt.fit_polynomial(_rays(w, eye, uv), w.measured_centres_m[eye], P,
                                              outlier_deg=OUTLIER_DEG).polynomial
        elif method == "joint":
            models[eye] = fit_joint(uv, P, w.nominal_centres_m[eye])
        else:
            models[eye] = fit_two_surfaces(data[eye])
    return models


def _lines(method: str, model, w: Wearing, eye: str, uv: np.ndarray, centre: np.ndarray):
    if method.startswith("proposed"):
        return model.origin(centre), model.axes(_rays(w, eye, uv), centre)
    return model.lines(uv)


def score(method: str, models: dict, w: Wearing, fixations: FixationSet, centres: dict) -> Scores:
    """Scene angular errors of ``models`` on ``fixations`` (fixations either eye's denoising dropped: NaN), against
    the targets and against where the eyes looked (module docstring)."""
    P = fixations.true_targets_m
    medians = {eye: _medians(fixations, eye) for eye in EYES}
    kept = medians["left"][1] & medians["right"][1]
    per_eye, to_gaze, lines, true_lines = [], [], {}, {}
    for eye in EYES:
        origins, axes = _lines(method, models[eye], w, eye, medians[eye][0][kept], centres[eye])
        lines[eye] = (np.broadcast_to(origins, axes.shape), axes)
        per_eye.append(hmgt.scene_angular_errors_deg(hmgt.point_at_depth(origins, axes, P[kept, 2]), P[kept]))
        looked = fixations.fixated_m[eye][kept]
        to_gaze.append(hmgt.scene_angular_errors_deg(hmgt.point_at_depth(origins, axes, looked[:, 2]), looked))
        true_axes = looked - w.centres_m[eye]
        true_lines[eye] = (np.broadcast_to(w.centres_m[eye], looked.shape),
                           true_axes / np.linalg.norm(true_axes, axis=1, keepdims=True))
    points = _closest_points(lines["left"], lines["right"])
    true_points = _closest_points(true_lines["left"], true_lines["right"])
    out = [np.full(len(P), np.nan) for _ in range(4)]
    out[0][kept], out[2][kept] = np.mean(per_eye, axis=0), np.mean(to_gaze, axis=0)
    out[1][kept] = hmgt.scene_angular_errors_deg(points, P[kept])
    out[3][kept] = hmgt.scene_angular_errors_deg(points, true_points)
    return Scores(*out)


def _closest_points(left, right) -> np.ndarray:
    """Midpoints of the common perpendiculars of line pairs with per-line origins (NaN where they diverge)."""
    out = np.full(left[0].shape, np.nan)
    for k in range(len(out)):
        points, valid = hmgt.gaze_points(left[0][k], left[1][k:k + 1], right[0][k], right[1][k:k + 1])
        if valid[0]:
            out[k] = points[0]
    return out


def _recalibrated(first: dict, w: Wearing) -> dict:
    """The first wearing's proposed models recalibrated from wearing ``w``'s single target."""
    out = {}
    for eye in EYES:
        frames = w.recalibration.frames_px[eye]  # (directions, frames, 2)
        uv = frames.reshape(-1, 2)
        targets = np.repeat(w.recalibration.targets_m, frames.shape[1], axis=0)
        out[eye] = hmgt.recalibrate(first[eye], _rays(w, eye, uv), first["centres"][eye], targets,
                                    eye_camera_centre=w.T_scene_eye_cam[eye][:3, 3]).polynomial
    return out


def run(settings: ProtocolSettings = ProtocolSettings(), calibration_depths_m=(0.3, 0.5),
        on_wearing=None) -> ComparisonResult:
    """Draw the wearings and run every method and the recalibration on them (module docstring)."""
    wearings = draw_wearings(settings)
    result = ComparisonResult(settings, tuple(calibration_depths_m), wearings, {m: [] for m in METHODS})
    first_models: dict[int, dict] = {}
    one_plane = (sorted(settings.depths_m)[len(settings.depths_m) // 2],)
    for index, w in enumerate(wearings):
        for method in METHODS:
            models = fit_method(method, w, one_plane if method == "proposed_one_plane" else calibration_depths_m)
            centres = w.measured_centres_m
            result.scores[method].append({d: score(method, models, w, w.test[d], centres) for d in settings.depths_m})
            if method == "proposed" and w.wearing == 0:
                first_models[w.subject] = {**models, "centres": centres}
        first = first_models.get(w.subject)
        if w.wearing > 0 and first is not None:
            recal = _recalibrated(first, w)
            result.recalibrated.append((index, {d: score("proposed", recal, w, w.test[d], first["centres"])
                                                for d in settings.depths_m}))
            result.not_recalibrated.append((index, {d: score("proposed", first, w, w.test[d], first["centres"])
                                                    for d in settings.depths_m}))
        if on_wearing is not None:
            on_wearing(index, w)
    return result


def pooled(scores: list[dict[float, Scores]], depth: float, which: str = "per_eye_deg") -> np.ndarray:
    """Every test point's error at ``depth`` over the given wearings' scores (NaN dropped)."""
    values = np.concatenate([getattr(s[depth], which) for s in scores]) if scores else np.zeros(0)
    return values[np.isfinite(values)]


KINDS = ("per_eye_deg", "binocular_deg", "per_eye_to_gaze_deg", "binocular_to_gaze_deg")


def summary(result: ComparisonResult) -> dict:
    """The headline figures: mean and sd per method and depth (per eye and binocular, against the targets and
    against where the eyes looked), the ratio of the proposed method to the best baseline, and the recalibration
    against the same wearings' primary calibration (both per eye, both references)."""
    out = {"depths_m": list(result.settings.depths_m), "calibration_depths_m": list(result.calibration_depths_m),
           "subjects": result.settings.subjects, "wearings": result.settings.wearings, "methods": {}}
    for method in METHODS:
        out["methods"][method] = {str(d): {kind: {"mean_deg": float(v.mean()), "sd_deg": float(v.std())}
                                           for kind in KINDS for v in [pooled(result.scores[method], d, kind)]}
                                  for d in result.settings.depths_m}
    for key, kind in (("ratio_to_best_baseline", "per_eye_deg"), ("ratio_to_best_baseline_to_gaze",
                                                                   "per_eye_to_gaze_deg")):
        out[key] = {str(d): float(pooled(result.scores["proposed"], d, kind).mean()
                                  / min(pooled(result.scores[m], d, kind).mean() for m in BASELINES))
                    for d in result.settings.depths_m}
    if result.recalibrated:
        later = [i for i, _ in result.recalibrated]
        primary = [result.scores["proposed"][i] for i in later]
        for key, kind in (("recalibration", "per_eye_deg"), ("recalibration_to_gaze", "per_eye_to_gaze_deg")):
            out[key] = {
                str(d): {"recalibrated_deg": float(pooled([s for _, s in result.recalibrated], d, kind).mean()),
                         "primary_deg": float(pooled(primary, d, kind).mean()),
                         "not_recalibrated_deg": float(pooled([s for _, s in result.not_recalibrated], d,
                                                              kind).mean())}
                for d in result.settings.depths_m}
            for row in out[key].values():
                row["ratio_to_primary"] = row["recalibrated_deg"] / row["primary_deg"]
    return out
