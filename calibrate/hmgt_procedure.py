"""The HMGT gaze calibration from a session log: target fixations -> per-eye gaze polynomials (seed-3 §2.4-2.6).

What is recorded (the ``calibration``, ``validation``, ``recalibration`` and ``test`` phases of
:mod:`drivers.sim.hmgt`, and the lab protocol it simulates): the robot holds the gaze target (the
NDI tool ``gaze_point``) still at each calibration point while the subject fixates it; the
headset's Tracker-0 is tracked throughout and each eye camera gives a pupil centre per frame
(``Keypoints`` on ``/<eye device>/pupil``). With the eyeball centres (``gazerig calibrate
eyeball``, in Tracker-0's frame) and the scene camera's pose on Tracker-0 (``gazerig calibrate
tracker``), every fixation gives, in the scene camera's frame, the target ``P``, both eyeball
centres ``E`` and both pupil directions ``V_pc`` (:mod:`calibrate.hmgt`).

How fixations are found (rules from the data, so they work on real logs without ground truth):

1. the gaze point is *held* where its speed in the NDI's frame stays under ``target_speed_m_s``
   for at least ``min_fixation_s``; the first ``settle_s`` of each hold (the saccade latency, the
   saccade and the eye settling) and its last ``trim_s`` are left out;
2. holds that overlap a pinhole alignment (:func:`calibrate.eyeball_procedure.find_alignments`)
   belong to the eyeball-centre procedure and are skipped; a hold during which the head turned
   (the target's direction from the head spreads over more than ``max_head_turn_deg``) is not a
   calibration or test point, but it may be the recalibration's: one target fixated while the
   head turns about it, so the eyes sweep the field around it (as single-marker calibrations do);
3. each eye's pupil centre over the fixation is denoised (seed-3 §2.5.2: the median and the radius
   test, :func:`calibrate.hmgt.denoise_fixation`); a fixation missing either eye is dropped;
4. the headset was *off* where neither eye camera saw a pupil for ``headset_off_s`` (a blink lasts
   ~0.15 s): that splits the log into wearings (and a hold running on across it into two). The
   primary calibration uses the first wearing's still fixations, the last ``validation_points`` of
   them held out to measure it; a recalibration uses a later wearing's first ``points`` fixations,
   every frame of them (the head may turn), and measures itself on the wearing's still fixations
   after them.

The scene angular error (seed-3 Eq. 26, :func:`calibrate.hmgt.scene_angular_errors_deg`) is
reported per eye (the axis meeting the target's depth plane) and binocular (the axes' closest
point).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from acquire.errors import CalibrationError, ConfigError
from acquire.frames import invert_transform, invert_transforms, transform_points, transform_to_dict
from calibrate import hmgt
from calibrate.eyeball_procedure import (AlignmentRule, find_alignments, read_tracks, resample_positions,
                                         speeds_m_s)
from calibrate.files import calibration_document, read_calibration, read_transform, write_calibration
from calibrate.report import Report

EYES = ("left", "right")


@dataclass(frozen=True)
class FixationRule:
    target_speed_m_s: float = 0.01  # in the NDI's frame: the robot holds the target
    window_s: float = 0.2
    min_fixation_s: float = 0.8
    settle_s: float = 0.45  # ~0.2 s saccadic latency + the saccade + settling (drivers.sim.hmgt's timing)
    trim_s: float = 0.1
    max_head_turn_deg: float = 3.0  # seated sway turns the head ~1 deg; the board phase's turns are +-18
    radius_px: float = 2.0  # the radius test about the median pupil centre (seed-3 §2.5.2)
    min_valid_share: float = 0.5
    headset_off_s: float = 1.0
    off_margin_s: float = 0.2  # holds end this long before the pupils vanish: the hands reach the headset first


@dataclass
class Fixation:
    index: int
    t0_ns: int
    t1_ns: int
    wearing: int
    head_turn_deg: float  # how far the target's direction from the head spread over the fixation
    still: bool  # the head held still (head_turn_deg within the rule): a calibration, validation or test point
    target_tracker0_m: np.ndarray  # (3,) the mean target in Tracker-0's frame over the fixation
    pupils: dict[str, hmgt.DenoisedFixation | None]
    samples: dict[str, tuple[np.ndarray, np.ndarray]]  # eye -> every frame with a pupil: (uv_px (M, 2), target (M, 3))

    @property
    def complete(self) -> bool:
        return all(self.pupils.get(eye) is not None for eye in EYES)


@dataclass(frozen=True)
class Headset:
    """What the fit needs besides the fixations: the eyeball centres and the eye cameras, in the scene camera's
    frame."""

    T_scene_cam_tracker0: np.ndarray
    centres_tracker0_m: dict[str, np.ndarray]
    K: dict[str, np.ndarray]
    R_scene_cam_eye_cam: dict[str, np.ndarray]
    eye_camera_centres_m: dict[str, np.ndarray | None]  # in the scene camera's frame, when T_sc_ec is known

    def centre(self, eye: str) -> np.ndarray:
        return transform_points(self.T_scene_cam_tracker0, self.centres_tracker0_m[eye])

    def pupil_directions(self, eye: str, uv_px) -> np.ndarray:
        return hmgt.pupil_directions(uv_px, self.K[eye], self.R_scene_cam_eye_cam[eye])

    def targets(self, fixations: list[Fixation]) -> np.ndarray:
        return transform_points(self.T_scene_cam_tracker0, np.array([f.target_tracker0_m for f in fixations]))


@dataclass
class LogFixations:
    fixations: list[Fixation]
    start_ns: int  # the first head-tracker frame (the report's times count from it)
    headset_off: list[tuple[int, int]] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)  # why holds were not fixations

    def points(self, wearing: int) -> list[Fixation]:
        """The wearing's still, complete fixations: calibration, validation and test points."""
        return [f for f in self.fixations if f.wearing == wearing and f.still and f.complete]

    def in_wearing(self, wearing: int) -> list[Fixation]:
        return [f for f in self.fixations if f.wearing == wearing]


# --- reading the log ----------------------------------------------------------------------------------


def _pupil_samples(reader, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t_ns (M,), uv_px (M, 2))`` of a pupil topic, NaN rows for the frames without a pupil."""
    from acquire.messages import Keypoints

    t, uv = [], []
    for msg in reader.messages([topic]):
        record = msg.record
        if not isinstance(record, Keypoints):
            raise ConfigError(f"{reader.path}: {topic} holds {msg.schema_name} records, not Keypoints (pupil centres)")
        t.append(msg.log_time_ns)
        uv.append(record.uv_px[0] if len(record.uv_px) else (np.nan, np.nan))
    if not t:
        raise CalibrationError(f"{reader.path}: no pupil centres on {topic}: record the eye cameras' pupils")
    return np.asarray(t, dtype=np.int64), np.asarray(uv, dtype=float)


def _intrinsics(reader, topic: str) -> np.ndarray:
    from acquire.messages import CameraCalibration

    for msg in reader.messages([topic]):
        if isinstance(msg.record, CameraCalibration):
            return np.asarray(msg.record.K, dtype=float).reshape(3, 3)
    raise CalibrationError(f"{reader.path}: no CameraCalibration on {topic}: the eye camera's intrinsics are needed")


def read_pupils(log: str | Path, eye_devices: dict[str, str], *, pupil_topic: str = "pupil",
                pupils_log: str | Path | None = None) -> tuple[dict, dict]:
    """``({eye: (t_ns, uv_px)}, {eye: K})`` from ``/<device>/<pupil_topic>`` (in ``pupils_log`` when given: a
    ``gazerig replay --estimator pupil`` output) and ``/<device>/calibration``."""
    from acquire.log_reader import LogReader

    def check(reader, topics, where):
        missing = [t for t in topics if t not in reader.topics]
        if missing:
            raise ConfigError(f"{where}: no {', '.join(missing)} in the log; name the eye cameras' devices with "
                              f"--eye-devices LEFT,RIGHT (and their pupils with --pupil-topic, --pupils)")

    with LogReader(log) as reader:
        check(reader, [f"/{d}/calibration" for d in eye_devices.values()], log)
        K = {eye: _intrinsics(reader, f"/{d}/calibration") for eye, d in eye_devices.items()}
    with LogReader(pupils_log or log) as reader:
        topics = {eye: f"/{d}/{pupil_topic}" for eye, d in eye_devices.items()}
        check(reader, list(topics.values()), pupils_log or log)
        return {eye: _pupil_samples(reader, topic) for eye, topic in topics.items()}, K


def _headset_off(pupils: dict, min_s: float) -> list[tuple[int, int]]:
    """Spans where neither eye saw a pupil for at least ``min_s`` (the headset was off the head)."""
    t = np.unique(np.concatenate([p[0] for p in pupils.values()]))
    seen = np.zeros(len(t), dtype=bool)
    for t_eye, uv in pupils.values():
        seen[np.searchsorted(t, t_eye[np.isfinite(uv[:, 0])])] = True
    edges = np.flatnonzero(np.diff(np.concatenate([[1], seen.astype(np.int8), [1]])))
    spans = [(int(t[a]), int(t[b - 1])) for a, b in zip(edges[::2], edges[1::2])]
    return [(a, b) for a, b in spans if (b - a) / 1e9 >= min_s]


def find_fixations(tracks: dict, pupils: dict, rule: FixationRule = FixationRule(),
                   alignment_rule: AlignmentRule = AlignmentRule()) -> LogFixations:
    """The target fixations of the log (module docstring, steps 1-4)."""
    t, T_ndi_head = tracks["head"]
    gaze_ndi, ok = resample_positions(t, tracks["gaze_point"][0], tracks["gaze_point"][1][:, :3, 3],
                                      int(alignment_rule.max_gap_s * 1e9))
    held = ok & (speeds_m_s(t, gaze_ndi, rule.window_s) < rule.target_speed_m_s)
    aligned = [(a.t0_ns, a.t1_ns) for a in find_alignments(tracks, alignment_rule)]
    off = _headset_off(pupils, rule.headset_off_s)
    margin = int(rule.off_margin_s * 1e9)
    for a, b in off:  # a hold that runs on while the headset is off is two: one per wearing
        held &= (t < a - margin) | (t > b)
    T_head_ndi = invert_transforms(T_ndi_head)
    target_head = np.einsum("nij,nj->ni", T_head_ndi[:, :3, :3], gaze_ndi) + T_head_ndi[:, :3, 3]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], held.astype(np.int8), [0]])))
    found, skipped = [], {"short": 0, "pinhole alignment": 0}
    for start, stop in zip(edges[::2], edges[1::2]):
        lo, hi = t[start] + int(rule.settle_s * 1e9), t[stop - 1] - int(rule.trim_s * 1e9)
        if (t[stop - 1] - t[start]) / 1e9 < rule.min_fixation_s or hi <= lo:
            skipped["short"] += 1
            continue
        if any(a <= t[stop - 1] and t[start] <= b for a, b in aligned):
            skipped["pinhole alignment"] += 1
            continue
        k = np.flatnonzero((t >= lo) & (t <= hi))
        directions = target_head[k] / np.linalg.norm(target_head[k], axis=1, keepdims=True)
        mean = directions.mean(axis=0) / np.linalg.norm(directions.mean(axis=0))
        turn = float(np.degrees(np.arccos(np.clip(directions @ mean, -1.0, 1.0))).max())
        denoised, samples = {}, {}
        for eye, (t_eye, uv) in pupils.items():
            inside = (t_eye >= lo) & (t_eye <= hi)
            denoised[eye] = hmgt.denoise_fixation(uv[inside], radius_px=rule.radius_px,
                                                  min_valid_share=rule.min_valid_share) if inside.any() else None
            seen = inside & np.isfinite(uv[:, 0])
            samples[eye] = (uv[seen], np.column_stack([np.interp(t_eye[seen] - t[0], t[k] - t[0], target_head[k, c])
                                                       for c in range(3)]))
        wearing = sum(1 for _, b in off if b < lo)
        found.append(Fixation(len(found), int(lo), int(hi), wearing, turn, turn <= rule.max_head_turn_deg,
                              target_head[k].mean(axis=0), denoised, samples))
    return LogFixations(found, int(t[0]), off, skipped)


def read_headset(eyeball_file: str | Path, scene_camera_file: str | Path, K: dict[str, np.ndarray], *,
                 head: str = "tracker0", scene_camera: str = "scene_cam",
                 eye_cameras_file: str | Path | None = None) -> Headset:
    """The eyeball centres (``gazerig calibrate eyeball``), ``T_<head>_<scene_camera>`` (``gazerig calibrate
    tracker``) and optionally each ``T_<scene_camera>_eye_cam_<eye>`` (the headset's drawing; without it the
    eye cameras' rotation is taken as identity, which the polynomial absorbs)."""
    doc = read_calibration(eyeball_file)
    centres = (doc.get("values") or {}).get("eyeball_centres_m") or {}
    missing = [eye for eye in EYES if eye not in centres]
    if doc.get("kind") != "eyeball" or missing:
        raise CalibrationError(f"{eyeball_file}: no {' and '.join(missing) or 'eyeball'} eyeball centre(s) in it "
                               f"(kind {doc.get('kind')!r}): measure both eyes with gazerig calibrate eyeball")
    frame = doc["values"].get("frame", head)
    if frame != head:
        raise CalibrationError(f"{eyeball_file}: the centres are in {frame!r}'s frame, the head tracker is {head!r}")
    T_head_scene = read_transform(scene_camera_file, head, scene_camera, what="scene camera on the head tracker")
    R, c = {eye: np.eye(3) for eye in EYES}, dict.fromkeys(EYES)
    if eye_cameras_file is not None:
        for eye in EYES:
            T = read_transform(eye_cameras_file, scene_camera, f"eye_cam_{eye}", what=f"{eye} eye camera")
            R[eye], c[eye] = T[:3, :3], T[:3, 3]
    return Headset(invert_transform(T_head_scene), {eye: hmgt.eyeball_centre(centres[eye], f"{eye} eyeball centre")
                                                   for eye in EYES}, K, R, c)


# --- fitting and measuring ----------------------------------------------------------------------------


@dataclass
class EyeFit:
    fit: hmgt.PolynomialFit
    centre_scene_m: np.ndarray


@dataclass
class Evaluation:
    """Scene angular errors (deg, seed-3 Eq. 26) per fixation: each eye's and the binocular point's."""

    labels: list[str]
    per_eye_deg: dict[str, np.ndarray]
    binocular_deg: np.ndarray  # NaN where the axes do not converge

    @property
    def mean_deg(self) -> float:
        return float(np.nanmean(self.binocular_deg)) if len(self.binocular_deg) else float("nan")

    @property
    def sd_deg(self) -> float:
        return float(np.nanstd(self.binocular_deg)) if len(self.binocular_deg) else float("nan")


def evaluate(models: dict[str, hmgt.GazePolynomial], headset: Headset, fixations: list[Fixation],
             labels: list[str] | None = None) -> Evaluation:
    """The scene angular errors of ``models`` on ``fixations``."""
    labels = labels or [f"fixation {f.index}" for f in fixations]
    if not fixations:
        return Evaluation(labels, {eye: np.zeros(0) for eye in EYES}, np.zeros(0))
    P = headset.targets(fixations)
    axes, origins, per_eye = {}, {}, {}
    for eye in EYES:
        V = headset.pupil_directions(eye, np.array([f.pupils[eye].uv_px for f in fixations]))
        axes[eye], origins[eye] = models[eye].axes(V, headset.centre(eye)), models[eye].origin(headset.centre(eye))
        per_eye[eye] = hmgt.scene_angular_errors_deg(hmgt.point_at_depth(origins[eye], axes[eye], P[:, 2]), P)
    points, _ = hmgt.gaze_points(origins["left"], axes["left"], origins["right"], axes["right"])
    return Evaluation(labels, per_eye, hmgt.scene_angular_errors_deg(points, P))


def fit_eyes(headset: Headset, fixations: list[Fixation], outlier_deg: float | None) -> dict[str, EyeFit]:
    P = headset.targets(fixations)
    out = {}
    for eye in EYES:
        V = headset.pupil_directions(eye, np.array([f.pupils[eye].uv_px for f in fixations]))
        out[eye] = EyeFit(hmgt.fit_polynomial(V, headset.centre(eye), P, outlier_deg=outlier_deg), headset.centre(eye))
    return out


@dataclass
class HmgtCalibration:
    headset: Headset
    log_fixations: LogFixations
    calibration: list[Fixation]
    validation: list[Fixation]
    eyes: dict[str, EyeFit]
    validation_errors: Evaluation


def _tracks_and_pupils(log, trackers: str, head: str, pinhole: str, gaze_point: str, eye_devices: tuple[str, str],
                       rule: FixationRule, pupil_topic: str = "pupil",
                       pupils_log: str | Path | None = None) -> tuple[LogFixations, dict]:
    prefix = trackers.rstrip("/")
    tracks = read_tracks(log, {"head": f"{prefix}/{head}", "pinhole": f"{prefix}/{pinhole}",
                               "gaze_point": f"{prefix}/{gaze_point}"})
    pupils, K = read_pupils(log, dict(zip(EYES, eye_devices)), pupil_topic=pupil_topic, pupils_log=pupils_log)
    return find_fixations(tracks, pupils, rule), K


def calibrate_hmgt(log: str | Path, *, eyeball: str | Path, scene_camera: str | Path,
                   eye_cameras: str | Path | None = None, validation_points: int = 0, outlier_deg: float | None = 1.5,
                   trackers: str = "/trackers", head: str = "tracker0", pinhole: str = "pinhole",
                   gaze_point: str = "gaze_point", eye_devices: tuple[str, str] = ("eye_left", "eye_right"),
                   pupil_topic: str = "pupil", pupils_log: str | Path | None = None,
                   rule: FixationRule = FixationRule()) -> HmgtCalibration:
    """The primary calibration: both eyes' polynomials from the first wearing's fixations (module docstring)."""
    found, K = _tracks_and_pupils(log, trackers, head, pinhole, gaze_point, eye_devices, rule, pupil_topic, pupils_log)
    headset = read_headset(eyeball, scene_camera, K, head=head, eye_cameras_file=eye_cameras)
    first = found.points(0)
    if validation_points < 0 or validation_points >= len(first):
        raise CalibrationError(f"{log}: {len(first)} target fixations in the first wearing, {validation_points} of "
                               f"them to hold out for validation: hold out fewer (--validation-points)")
    calibration, validation = first[:len(first) - validation_points], first[len(first) - validation_points:]
    if len(calibration) < hmgt.MIN_POINTS:
        raise CalibrationError(f"{log}: {len(calibration)} usable calibration fixations (skipped: {found.skipped}), "
                               f"the polynomial needs at least {hmgt.MIN_POINTS}: have the robot hold each target "
                               f"still for at least {rule.min_fixation_s + rule.settle_s:.1f} s while it is fixated")
    eyes = fit_eyes(headset, calibration, outlier_deg)
    models = {eye: e.fit.polynomial for eye, e in eyes.items()}
    return HmgtCalibration(headset, found, calibration, validation, eyes, evaluate(models, headset, validation))


# --- the calibration file -----------------------------------------------------------------------------


def _eye_values(model: hmgt.GazePolynomial, headset: Headset, eye: str) -> dict:
    shift = model.eye_shift
    return {"beta": model.beta, "rotation_vector": model.rotation_vector, "eyeball_centre_m": headset.centre(eye),
            "eyeball_centre_tracker0_m": headset.centres_tracker0_m[eye], "K": headset.K[eye].ravel(),
            "R_scene_cam_eye_cam": headset.R_scene_cam_eye_cam[eye].ravel(),
            "eye_camera_centre_m": headset.eye_camera_centres_m[eye],
            "eye_shift_m": shift.shift_m if shift is not None else None,
            "pupil_radius_m": shift.pupil_radius_m if shift is not None else None,
            "eye_shift_refracting": shift.refracting if shift is not None else None}


def headset_from_values(values: dict, where: str) -> Headset:
    """The :class:`Headset` an ``hmgt`` file was made with (its values, :func:`write_hmgt`)."""
    from acquire.frames import transform_from_dict

    try:
        eyes = values["eyes"]
        return Headset(transform_from_dict(values["T_scene_cam_tracker0"], f"{where}: T_scene_cam_tracker0"),
                       {eye: np.asarray(eyes[eye]["eyeball_centre_tracker0_m"], dtype=float).reshape(3)
                        for eye in EYES},
                       {eye: np.asarray(eyes[eye]["K"], dtype=float).reshape(3, 3) for eye in EYES},
                       {eye: np.asarray(eyes[eye]["R_scene_cam_eye_cam"], dtype=float).reshape(3, 3) for eye in EYES},
                       {eye: None if eyes[eye].get("eye_camera_centre_m") is None else
                        np.asarray(eyes[eye]["eye_camera_centre_m"], dtype=float).reshape(3) for eye in EYES})
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{where}: the headset geometry is incomplete ({exc}): recalibrate with gazerig "
                               f"calibrate hmgt") from None


def _errors(evaluation: Evaluation) -> dict:
    return {"mean_deg": evaluation.mean_deg, "sd_deg": evaluation.sd_deg,
            "per_point_deg": dict(zip(evaluation.labels, evaluation.binocular_deg)),
            "per_eye_mean_deg": {eye: float(np.nanmean(e)) if len(e) else float("nan")
                                 for eye, e in evaluation.per_eye_deg.items()}}


def read_models(path: str | Path) -> tuple[dict[str, hmgt.GazePolynomial], dict]:
    """The per-eye gaze polynomials of an ``hmgt`` calibration file, and its values."""
    return models_from_document(read_calibration(path), str(path))


def models_from_document(doc: dict, where: str) -> tuple[dict[str, hmgt.GazePolynomial], dict]:
    """The per-eye gaze polynomials of an ``hmgt`` calibration document (read from ``where``), and its values."""
    values = doc.get("values") or {}
    if doc.get("kind") != "hmgt" or any(eye not in (values.get("eyes") or {}) for eye in EYES):
        raise CalibrationError(f"{where}: not an hmgt calibration with both eyes (kind {doc.get('kind')!r}): "
                               f"make one with gazerig calibrate hmgt")
    try:
        models = {eye: _model(values["eyes"][eye]) for eye in EYES}
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{where}: a gaze polynomial is malformed ({exc}): recalibrate") from None
    return models, values


def _model(eye: dict) -> hmgt.GazePolynomial:
    shift = None
    if eye.get("eye_shift_m") is not None:
        shift = hmgt.EyeShift(np.asarray(eye["eye_shift_m"], dtype=float).reshape(3),
                              np.asarray(eye["eye_camera_centre_m"], dtype=float).reshape(3),
                              float(eye["pupil_radius_m"]), bool(eye.get("eye_shift_refracting", False)))
    return hmgt.GazePolynomial(np.asarray(eye["beta"], dtype=float).reshape(3, 10),
                               np.asarray(eye["rotation_vector"], dtype=float).reshape(3), shift)


def write_hmgt(out: str | Path, *, inputs: dict, models: dict[str, hmgt.GazePolynomial], headset: Headset,
               residuals: dict, overwrite: bool) -> Path:
    doc = calibration_document(
        "hmgt", inputs=inputs,
        values={"frame": "scene_cam", "terms": list(hmgt.TERMS),
                "model": "V_gaze = beta psi(R(rotation_vector) V_pc), normalised; the axis starts at eyeball_centre_m "
                         "(seed-3 Eqs. 1, 13, 25)",
                "T_scene_cam_tracker0": transform_to_dict(headset.T_scene_cam_tracker0),
                "eyes": {eye: _eye_values(models[eye], headset, eye) for eye in EYES}},
        residuals=residuals)
    return write_calibration(out, doc, overwrite=overwrite)


def hmgt_calibration(log: str | Path, *, out: str | Path, report_dir: str | Path | None = None,
                     overwrite: bool = False, **kwargs) -> HmgtCalibration:
    """Run :func:`calibrate_hmgt`, write the calibration file (kind ``hmgt``) and the report."""
    result = calibrate_hmgt(log, **kwargs)
    labels = [f"calibration_{k}" for k in range(len(result.calibration))]
    residuals = {"calibration": {eye: {"mean_deg": e.fit.mean_error_deg,
                                       "lls_mean_deg": float(e.fit.lls_errors_deg.mean()),
                                       "per_point_deg": dict(zip(labels, e.fit.errors_deg)),
                                       "dropped_as_outliers": [lab for lab, k in zip(labels, e.fit.kept) if not k]}
                                 for eye, e in result.eyes.items()},
                 "validation": _errors(result.validation_errors)}
    inputs = {"log": str(log), **{k: (str(v) if isinstance(v, Path) else v) for k, v in kwargs.items() if k != "rule"},
              "rule": vars(kwargs.get("rule", FixationRule())), "fixations": len(result.log_fixations.fixations),
              "calibration_points": len(result.calibration), "validation_points": len(result.validation)}
    write_hmgt(out, inputs=inputs, models={eye: e.fit.polynomial for eye, e in result.eyes.items()},
               headset=result.headset, residuals=residuals, overwrite=overwrite)
    if report_dir is not None:
        _report(result).write(report_dir)
    return result


def _report(result: HmgtCalibration) -> Report:
    found = result.log_fixations
    report = Report("HMGT gaze calibration (seed-3 hybrid model)")
    report.text(f"{len(found.fixations)} target fixations found in {1 + len(found.headset_off)} wearing(s), "
                f"{sum(not f.still for f in found.fixations)} of them with the head turning; "
                f"{len(result.calibration)} calibrate, {len(result.validation)} validate. Holds skipped: "
                + ", ".join(f"{n} {why}" for why, n in found.skipped.items()) + ".\n")
    report.table(["eye", "LLS mean deg", "LM mean deg", "max deg", "outliers dropped"],
                 [[eye, float(e.fit.lls_errors_deg.mean()), e.fit.mean_error_deg,
                   float(e.fit.errors_deg[e.fit.kept].max()), int((~e.fit.kept).sum())]
                  for eye, e in result.eyes.items()])
    v = result.validation_errors
    if len(v.labels):
        report.text(f"Validation (held out, seed-3 Eq. 26 scene angular error): binocular {v.mean_deg:.3f} +- "
                    f"{v.sd_deg:.3f} deg.\n")
        report.table(["point", "left deg", "right deg", "binocular deg"],
                     [[lab, v.per_eye_deg["left"][k], v.per_eye_deg["right"][k], v.binocular_deg[k]]
                      for k, lab in enumerate(v.labels)])
    labels = [f"c{k}" for k in range(len(result.calibration))]
    report.bars("calibration_errors", "each calibration point's angular error, left eye (deg)", labels,
                result.eyes["left"].fit.errors_deg, "deg")
    return report


# --- recalibration after slippage (seed-3 §2.6) -------------------------------------------------------


@dataclass
class HmgtRecalibration:
    headset: Headset
    log_fixations: LogFixations
    wearing: int
    points: list[Fixation]  # the recalibration fixations
    test: list[Fixation]  # the wearing's other fixations
    eyes: dict[str, hmgt.Recalibration]
    before: Evaluation  # the old models on the test fixations
    after: Evaluation  # the recalibrated ones


def recalibrate_hmgt(log: str | Path, *, calibration: str | Path, points: int = 1, wearing: int | None = None,
                     trackers: str = "/trackers", head: str = "tracker0", pinhole: str = "pinhole",
                     gaze_point: str = "gaze_point", eye_devices: tuple[str, str] = ("eye_left", "eye_right"),
                     pupil_topic: str = "pupil", pupils_log: str | Path | None = None,
                     rule: FixationRule = FixationRule()) -> HmgtRecalibration:
    """Recalibrate ``calibration``'s models from the first ``points`` fixations of a wearing (the last by default)."""
    models, values = read_models(calibration)
    headset = headset_from_values(values, str(calibration))
    found, _ = _tracks_and_pupils(log, trackers, head, pinhole, gaze_point, eye_devices, rule, pupil_topic,
                                  pupils_log)
    last = max((f.wearing for f in found.fixations), default=0)
    wearing = last if wearing is None else wearing
    fixations = found.in_wearing(wearing)
    if points < 1 or len(fixations) < points:
        raise CalibrationError(f"{log}: {len(fixations)} target fixations in wearing {wearing} (of {last + 1}); the "
                               f"recalibration needs {max(points, 1)}: fixate a target after putting the headset on")
    chosen = fixations[:points]
    test = [f for f in found.points(wearing) if f.t0_ns > chosen[-1].t1_ns]
    eyes = {}
    for eye in EYES:
        uv = np.concatenate([f.samples[eye][0] for f in chosen])
        if len(uv) < 2:
            raise CalibrationError(f"{log}: the {eye} eye camera saw no pupil during the recalibration fixation(s)")
        targets = transform_points(headset.T_scene_cam_tracker0, np.concatenate([f.samples[eye][1] for f in chosen]))
        eyes[eye] = hmgt.recalibrate(models[eye], headset.pupil_directions(eye, uv), headset.centre(eye), targets,
                                     eye_camera_centre=headset.eye_camera_centres_m[eye])
    labels = [f"test_{k}" for k in range(len(test))]
    return HmgtRecalibration(headset, found, wearing, chosen, test, eyes, evaluate(models, headset, test, labels),
                             evaluate({eye: r.polynomial for eye, r in eyes.items()}, headset, test, labels))


def hmgt_recalibration(log: str | Path, *, calibration: str | Path, out: str | Path,
                       report_dir: str | Path | None = None, overwrite: bool = False,
                       **kwargs) -> HmgtRecalibration:
    """Run :func:`recalibrate_hmgt` and write the recalibrated file (kind ``hmgt``) and the report."""
    result = recalibrate_hmgt(log, calibration=calibration, **kwargs)
    residuals = {"recalibration": {eye: {"before_deg": r.errors_before_deg, "after_deg": r.errors_deg}
                                   for eye, r in result.eyes.items()},
                 "test_before": _errors(result.before), "test": _errors(result.after)}
    inputs = {"log": str(log), "recalibrated_from": str(calibration), "wearing": result.wearing,
              **{k: (str(v) if isinstance(v, Path) else v) for k, v in kwargs.items() if k not in ("rule", "wearing")},
              "rule": vars(kwargs.get("rule", FixationRule())), "test_points": len(result.test)}
    write_hmgt(out, inputs=inputs, models={eye: r.polynomial for eye, r in result.eyes.items()},
               headset=result.headset, residuals=residuals, overwrite=overwrite)
    if report_dir is not None:
        _recalibration_report(result).write(report_dir)
    return result


def _recalibration_report(result: HmgtRecalibration) -> Report:
    report = Report("HMGT recalibration after slippage (seed-3 §2.6)")
    report.text(f"Wearing {result.wearing}: {len(result.points)} recalibration fixation(s), {len(result.test)} test "
                f"fixation(s).\n")
    report.table(["eye", "eye shift mm", "V_r deg", "recalibration error before deg", "after deg"],
                 [[eye, float(np.linalg.norm(r.polynomial.eye_shift.shift_m) * 1e3) if r.polynomial.eye_shift else 0.0,
                   float(np.degrees(np.linalg.norm(r.polynomial.rotation_vector))), float(r.errors_before_deg.mean()),
                   float(r.errors_deg.mean())] for eye, r in result.eyes.items()])
    if result.test:
        report.text(f"Test (seed-3 Eq. 26 scene angular error, binocular): {result.before.mean_deg:.3f} +- "
                    f"{result.before.sd_deg:.3f} deg before, {result.after.mean_deg:.3f} +- {result.after.sd_deg:.3f} "
                    f"deg after.\n")
        report.table(["point", "before deg", "after deg"],
                     [[lab, result.before.binocular_deg[k], result.after.binocular_deg[k]]
                      for k, lab in enumerate(result.after.labels)])
    return report
