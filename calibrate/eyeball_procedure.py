"""The eyeball-centre procedure: pinhole alignments in a session log -> eyeball centres in the head tracker's frame.

What is recorded (the ``eyeball_centre`` phase of :mod:`drivers.sim.hmgt`, and the lab protocol it
simulates): for each eye in turn the robot holds a target (the NDI tool ``gaze_point``, origin at
the target's centre) still, and the subject holds the tracked pinhole tool (``pinhole``, origin at
the hole) so the target is seen through the hole, while the headset's ``tracker0`` is tracked too;
all three are ``TrackedPose`` records in the NDI's frame (``T_ndi_<body>``). Each alignment's visual
axis is the line gaze point -> pinhole expressed in Tracker-0's frame, ``p_tra0 = T_tra0_ndi @
p_ndi``; the lines of one eye meet at its eyeball centre (:func:`calibrate.eyeball.intersect_lines`).

How alignments are found (a rule from the data, so it works on real logs without ground truth):

1. the three tools are paired on Tracker-0's frame times (pinhole and gaze point positions
   interpolated linearly; frames with a tool missing for more than ``max_gap_s`` dropped);
2. a frame is *aligned* when the pinhole is still in Tracker-0's frame (the hand follows the head
   while holding the alignment; it still moves by the head's sway rotation, ~1-2 cm/s in the
   simulated lab, against ~0.2-0.9 m/s mid-move) below ``pinhole_speed_m_s``, and the gaze point is
   still in the NDI's frame (the robot holds it) below ``target_speed_m_s``, speeds from centred
   differences over ``window_s``; and the sight
   line points at the head: it passes within ``max_miss_m`` of Tracker-0's origin, the pinhole is
   within ``max_reach_m`` of it and nearer to it than the gaze point (this rejects the pinhole
   lying still on the table while the robot holds a target);
3. each run of aligned frames longer than ``min_alignment_s``, less ``trim_s`` at both ends, is one
   alignment; its line joins the mean gaze point and the mean pinhole over the run (both in
   Tracker-0's frame; the mean of lines through one point passes through it, and averaging removes
   the trackers' frame noise, leaving the subject's alignment error);
4. the alignments are assigned to ``eyes`` in recording order, one contiguous block per eye (the
   protocol does one eye, then the other): the split point is the one with the smallest sum of
   squared line residuals, each block having at least 2 lines. Which block is which eye comes from
   the order of ``eyes`` (the data cannot tell left from right without the head's frame).

In the simulated lab the alignments found match the ground truth's ``targets`` of the
``eyeball_centre`` phase one to one (tests/calibrate/test_eyeball.py).

The eyeball frame (seed-3 Eqs. 18-21, :func:`calibrate.eyeball.eyeball_frame`) comes from the
head movements in the same log, when there are any: the subject nods (pitch only) and shakes the
head (yaw only) for a few seconds each. :func:`single_axis_movements` finds the runs of
Tracker-0 rotation faster than ``min_speed_deg_s`` (swings about one axis joined across their
turnarounds) whose rotation stays about that axis (:func:`calibrate.eyeball.rotation_axis`, off-axis RMS under
``max_off_axis`` of the span); an axis within 30 deg of the line between the eyeball centres is
a pitch axis, one within 30 deg of square to both it and the mean visual axis a yaw axis. Turns
about two axes at once (the board phase's) are not single-axis and are left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import CalibrationError, ConfigError
from acquire.frames import invert_transforms, make_transform, transforms_from_pos_quat
from calibrate.eyeball import (EyeballFrame, LineIntersection, RotationAxis, error_region, eyeball_frame,
                               intersect_lines, max_pair_angle_deg, rotation_axis)
from calibrate.files import calibration_document, transform_entry, write_calibration
from calibrate.report import Report


@dataclass(frozen=True)
class AlignmentRule:
    pinhole_speed_m_s: float = 0.04  # in the head tracker's frame: above the head's sway, far below a hand move
    target_speed_m_s: float = 0.01  # in the NDI's frame: the robot holds the target
    window_s: float = 0.2
    max_miss_m: float = 0.15
    max_reach_m: float = 0.7
    min_alignment_s: float = 0.3
    trim_s: float = 0.15
    max_gap_s: float = 0.05


@dataclass(frozen=True)
class Alignment:
    index: int
    t0_ns: int
    t1_ns: int
    frames: int
    gaze_point_m: np.ndarray  # mean, in the head tracker's frame
    pinhole_m: np.ndarray  # mean, in the head tracker's frame
    spread_m: float  # RMS distance of the frames' pinholes from the alignment's line

    @property
    def direction(self) -> np.ndarray:
        d = self.pinhole_m - self.gaze_point_m
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class MovementRule:
    min_speed_deg_s: float = 10.0  # nodding +-15 deg at 0.5 Hz peaks at 47 deg/s; seated sway stays under 3
    window_s: float = 0.2
    merge_s: float = 0.4  # the turnarounds, where the speed passes through zero
    max_axis_change_deg: float = 20.0  # swings about axes further apart are different movements
    min_s: float = 1.5
    min_range_deg: float = 10.0
    max_off_axis: float = 0.15  # off-axis RMS over the span: nodding alone stays under 0.05


@dataclass(frozen=True)
class HeadMovement:
    kind: str  # pitch | yaw | other
    t0_ns: int
    t1_ns: int
    axis: RotationAxis  # in the head tracker's frame


@dataclass
class EyeballResult:
    head: str
    alignments: list[Alignment]
    eyes: dict[str, list[int]]  # eye -> indices into alignments
    start_ns: int = 0  # the first head-tracker frame's log time (the report's times count from it)
    centres: dict[str, LineIntersection] = field(default_factory=dict)
    movements: list[HeadMovement] = field(default_factory=list)
    frame: EyeballFrame | None = None
    frame_missing: str = ""  # why there is no eyeball frame


def _poses(reader, topic: str) -> tuple[np.ndarray, np.ndarray]:
    from acquire.messages import TrackedPose

    t, positions, quats = [], [], []
    for msg in reader.messages([topic]):
        record = msg.record
        if not isinstance(record, TrackedPose):
            raise ConfigError(f"{reader.path}: {topic} holds {msg.schema_name} records, not TrackedPose")
        if record.tracking_valid and np.isfinite(record.position_m).all():
            t.append(msg.log_time_ns)
            positions.append(record.position_m)
            quats.append(record.quat_xyzw)
    T = transforms_from_pos_quat(np.reshape(positions, (-1, 3)), np.reshape(quats, (-1, 4)))
    if len(t) < 2:
        raise CalibrationError(f"{reader.path}: {len(t)} valid poses on {topic}; record the tool tracked "
                               f"through the alignments (or name its topic)")
    t = np.asarray(t, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    t, T = t[order], T[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    return t[keep], T[keep]


def read_tracks(log: str | Path, topics: dict[str, str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{role: (t_ns, T_ndi_body)}`` for the roles ``head``, ``pinhole``, ``gaze_point``."""
    from acquire.log_reader import LogReader

    with LogReader(log) as reader:
        missing = [topic for topic in topics.values() if topic not in reader.topics]
        if missing:
            raise ConfigError(f"{log}: no {', '.join(missing)} in the log (it has {', '.join(sorted(reader.topics))});"
                              f" name the trackers' topics with --trackers/--head/--pinhole/--gaze-point")
        return {role: _poses(reader, topic) for role, topic in topics.items()}


def resample_positions(t_ref, t, p, max_gap_ns) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``p`` (N, 3) at ``t_ref``, and where that is valid (inside the range, no long gap)."""
    out = np.column_stack([np.interp(t_ref - t[0], t - t[0], p[:, k]) for k in range(3)])
    j = np.clip(np.searchsorted(t, t_ref), 1, len(t) - 1)
    gap = np.minimum(np.abs(t_ref - t[j - 1]), np.abs(t[j] - t_ref))
    return out, (t_ref >= t[0]) & (t_ref <= t[-1]) & (gap <= max_gap_ns)


def speeds_m_s(t_ns, p, window_s) -> np.ndarray:
    """Each position's speed (m/s): the displacement over the centred ``window_s`` about it, over its time."""
    t = (t_ns - t_ns[0]) / 1e9
    lo = np.searchsorted(t, t - window_s / 2)
    hi = np.clip(np.searchsorted(t, t + window_s / 2, side="right") - 1, 0, len(t) - 1)
    dt = t[hi] - t[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dt > 0, np.linalg.norm(p[hi] - p[lo], axis=1) / dt, np.inf)


def find_alignments(tracks: dict[str, tuple[np.ndarray, np.ndarray]],
                    rule: AlignmentRule = AlignmentRule()) -> list[Alignment]:
    """The alignments in the tracks (module docstring, steps 1-3)."""
    t, T_ndi_head = tracks["head"]
    gap = int(rule.max_gap_s * 1e9)
    pin_ndi, ok_pin = resample_positions(t, tracks["pinhole"][0], tracks["pinhole"][1][:, :3, 3], gap)
    gaze_ndi, ok_gaze = resample_positions(t, tracks["gaze_point"][0], tracks["gaze_point"][1][:, :3, 3], gap)
    T_head_ndi = invert_transforms(T_ndi_head)
    pin = np.einsum("nij,nj->ni", T_head_ndi[:, :3, :3], pin_ndi) + T_head_ndi[:, :3, 3]
    gaze = np.einsum("nij,nj->ni", T_head_ndi[:, :3, :3], gaze_ndi) + T_head_ndi[:, :3, 3]
    d = pin - gaze
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    miss = np.linalg.norm(pin - (pin * d).sum(axis=1, keepdims=True) * d, axis=1)  # line's distance from the origin
    aligned = (ok_pin & ok_gaze & (speeds_m_s(t, pin, rule.window_s) < rule.pinhole_speed_m_s)
               & (speeds_m_s(t, gaze_ndi, rule.window_s) < rule.target_speed_m_s) & (miss < rule.max_miss_m)
               & (np.linalg.norm(pin, axis=1) < rule.max_reach_m)
               & (np.linalg.norm(pin, axis=1) < np.linalg.norm(gaze, axis=1)))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], aligned.astype(np.int8), [0]])))
    alignments = []
    for start, stop in zip(edges[::2], edges[1::2]):
        lo, hi = t[start] + int(rule.trim_s * 1e9), t[stop - 1] - int(rule.trim_s * 1e9)
        if (t[stop - 1] - t[start]) / 1e9 < rule.min_alignment_s or hi <= lo:
            continue
        k = np.flatnonzero((t >= lo) & (t <= hi) & aligned)
        g, p = gaze[k].mean(axis=0), pin[k].mean(axis=0)
        u = (p - g) / np.linalg.norm(p - g)
        off = pin[k] - g
        spread = float(np.sqrt(np.mean(np.sum((off - (off @ u)[:, None] * u) ** 2, axis=1))))
        alignments.append(Alignment(len(alignments), int(t[k[0]]), int(t[k[-1]]), len(k), g, p, spread))
    return alignments


def _ssr(alignments: list[Alignment]) -> float:
    try:
        fit = intersect_lines([a.pinhole_m for a in alignments], [a.direction for a in alignments])
    except CalibrationError:
        return np.inf
    return float((fit.residuals_m ** 2).sum())


def assign_eyes(alignments: list[Alignment], eyes: tuple[str, ...]) -> dict[str, list[int]]:
    """Contiguous blocks of alignments per eye, in order (module docstring, step 4)."""
    n = len(alignments)
    if len(eyes) == 1:
        return {eyes[0]: list(range(n))}
    if len(eyes) != 2:
        raise ConfigError(f"eyes: one or two of left, right, got {eyes!r}")
    if n < 4:
        raise CalibrationError(f"{n} alignments found; two eyes need at least 2 each: record more alignments "
                               f"(hold each one still for at least a second)")
    split = min(range(2, n - 1), key=lambda k: _ssr(alignments[:k]) + _ssr(alignments[k:]))
    return {eyes[0]: list(range(split)), eyes[1]: list(range(split, n))}


def _angular_speed_deg_s(t_ns: np.ndarray, T: np.ndarray, window_s: float) -> np.ndarray:
    """Rotation speed at each frame: the angle between the orientations ``window_s`` apart, over the time."""
    t = (t_ns - t_ns[0]) / 1e9
    lo = np.searchsorted(t, t - window_s / 2)
    hi = np.clip(np.searchsorted(t, t + window_s / 2, side="right") - 1, 0, len(t) - 1)
    R = Rotation.from_matrix(T[:, :3, :3])
    angle = np.degrees((R[lo].inv() * R[hi]).magnitude())
    dt = t[hi] - t[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dt > 0, angle / dt, 0.0)


def single_axis_movements(t_ns: np.ndarray, T_ndi_head: np.ndarray, rule: MovementRule = MovementRule()
                          ) -> list[tuple[int, int, RotationAxis]]:
    """``(t0_ns, t1_ns, axis)`` of each run of head rotation about one axis (module docstring).

    The rotation is faster than ``min_speed_deg_s`` between turnarounds; consecutive swings (less
    than ``merge_s`` apart) join one movement while they turn about the same axis (within
    ``max_axis_change_deg``), so a nod followed at once by a shake gives two movements.
    """
    moving = _angular_speed_deg_s(t_ns, T_ndi_head, rule.window_s) > rule.min_speed_deg_s
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(np.int8), [0]])))
    R = Rotation.from_matrix(T_ndi_head[:, :3, :3])
    groups: list[list[int]] = []  # [start, stop, and the first swing's axis index]
    axis_of_group: list[np.ndarray] = []
    for start, stop in zip(edges[::2], edges[1::2]):
        swing = (R[start].inv() * R[stop - 1]).as_rotvec()  # in the head tracker's frame
        if np.linalg.norm(swing) < 1e-9:
            continue
        axis = swing / np.linalg.norm(swing)
        joins = (groups and (t_ns[start] - t_ns[groups[-1][1] - 1]) / 1e9 < rule.merge_s
                 and np.degrees(np.arccos(min(1.0, abs(axis @ axis_of_group[-1])))) < rule.max_axis_change_deg)
        if joins:
            groups[-1][1] = stop
        else:
            groups.append([start, stop])
            axis_of_group.append(axis)
    out = []
    for start, stop in groups:
        if (t_ns[stop - 1] - t_ns[start]) / 1e9 < rule.min_s:
            continue
        try:
            axis = rotation_axis(T_ndi_head[start:stop], min_range_deg=rule.min_range_deg)
        except CalibrationError:
            continue
        if axis.off_axis_rms_deg <= rule.max_off_axis * axis.range_deg:
            out.append((int(t_ns[start]), int(t_ns[stop - 1]), axis))
    return out


def _classify(movements, left: np.ndarray, forward: np.ndarray) -> list[HeadMovement]:
    limit = np.sin(np.radians(30.0))
    out = []
    for t0, t1, axis in movements:
        along_left, along_forward = abs(axis.axis @ left), abs(axis.axis @ forward)
        kind = "pitch" if along_left > np.cos(np.radians(30.0)) else (
            "yaw" if along_left < limit and along_forward < limit else "other")
        out.append(HeadMovement(kind, t0, t1, axis))
    return out


def _mean_axis(movements: list[HeadMovement]) -> np.ndarray:
    """The movements' axes, signs made to agree, weighted by their spans."""
    ref = movements[0].axis.axis
    total = sum(np.sign(m.axis.axis @ ref) * m.axis.range_deg * m.axis.axis for m in movements)
    return total / np.linalg.norm(total)


def _eyeball_frame(result: EyeballResult, tracks, rule: MovementRule) -> None:
    """The union eyeball frame from the log's nodding and shaking, when both eyes and both movements are there."""
    if len(result.centres) != 2:
        result.frame_missing = "the eyeball frame needs both eyes' centres"
        return
    (first, c0), (_, c1) = result.centres.items()
    left = c0.point - c1.point if first == "left" else c1.point - c0.point
    left /= np.linalg.norm(left)
    forward = -np.mean([a.direction for a in result.alignments], axis=0)
    forward /= np.linalg.norm(forward)
    result.movements = _classify(single_axis_movements(*tracks["head"], rule), left, forward)
    pitch = [m for m in result.movements if m.kind == "pitch"]
    yaw = [m for m in result.movements if m.kind == "yaw"]
    if not (pitch and yaw):
        result.frame_missing = (f"no {'nodding (pitch only)' if not pitch else 'head shaking (yaw only)'} in the log: "
                                f"to measure the eyeball frame, nod then shake the head (+-15 deg, a few seconds "
                                f"each) while fixating a target")
        return
    result.frame = eyeball_frame([result.centres["left"].point, result.centres["right"].point], _mean_axis(pitch),
                                 _mean_axis(yaw), forward, left=left)


def eyeball_centres(log: str | Path, *, trackers: str = "/trackers", head: str = "tracker0", pinhole: str = "pinhole",
                    gaze_point: str = "gaze_point", eyes: tuple[str, ...] = ("left", "right"),
                    rule: AlignmentRule = AlignmentRule(), movement_rule: MovementRule = MovementRule()
                    ) -> EyeballResult:
    """Find the alignments in ``log``, intersect each eye's visual axes (in ``head``'s frame), and orient
    the eyeball frame from the log's nodding and shaking (module docstring)."""
    prefix = trackers.rstrip("/")
    topics = {"head": f"{prefix}/{head}", "pinhole": f"{prefix}/{pinhole}", "gaze_point": f"{prefix}/{gaze_point}"}
    if not 1 <= len(eyes) <= 2:
        raise ConfigError(f"eyes: one or two of left, right, got {eyes!r}")
    tracks = read_tracks(log, topics)
    alignments = find_alignments(tracks, rule)
    if len(alignments) < 2 * len(eyes):
        raise CalibrationError(f"{log}: {len(alignments)} pinhole alignments found, {len(eyes)} eye(s) need at least "
                               f"{2 * len(eyes)}: hold the pinhole and the target still, lined up, for at least "
                               f"{rule.min_alignment_s + 2 * rule.trim_s:.1f} s each")
    result = EyeballResult(head, alignments, assign_eyes(alignments, tuple(eyes)), int(tracks["head"][0][0]))
    for eye, idx in result.eyes.items():
        lines = [alignments[i] for i in idx]
        result.centres[eye] = intersect_lines([a.pinhole_m for a in lines], [a.direction for a in lines])
    _eyeball_frame(result, tracks, movement_rule)
    return result


def eyeball(log: str | Path, *, out: str | Path, report_dir: str | Path | None = None, overwrite: bool = False,
            hole_diameter_m: float = 0.002, **kwargs) -> EyeballResult:
    """Run :func:`eyeball_centres` and write the calibration file (kind ``eyeball``) and the report."""
    result = eyeball_centres(log, **kwargs)
    head, a = result.head, result.alignments
    labels = {i: f"{eye}_{k}" for eye, idx in result.eyes.items() for k, i in enumerate(idx)}
    doc = calibration_document(
        "eyeball", inputs={"log": str(log), **{k: v for k, v in kwargs.items() if k != "rule"},
                           "rule": vars(kwargs.get("rule", AlignmentRule())), "alignments": len(a),
                           "frame": head},
        transforms=[transform_entry(head, f"eyeball_{eye}", make_transform(np.eye(3), fit.point),
                                    f"translation only: the {eye} eyeball centre from {len(result.eyes[eye])} "
                                    f"alignments (its rotation is not measured)")
                    for eye, fit in result.centres.items()]
        + ([transform_entry(head, "eyeballs", result.frame.T_head_eyeball,
                            "the union eyeball frame (seed-3 Eqs. 18-21): origin between the centres, x the pitch "
                            "axis to the left, y the yaw axis up, z ahead")] if result.frame else []),
        values={"frame": head, "eyeball_centres_m": {eye: fit.point for eye, fit in result.centres.items()},
                "eyeball_frame": _frame_values(result)},
        uncertainties={"eyeball_centres_m": {eye: fit.sd_m for eye, fit in result.centres.items()},
                       "covariance_m2": {eye: fit.covariance for eye, fit in result.centres.items()}},
        residuals={eye: {"rms_m": fit.rms_m, "line_sd_m": fit.line_sd_m, "spread_deg": fit.spread_deg,
                         "per_line_m": {labels[i]: float(r) for i, r in zip(result.eyes[eye], fit.residuals_m)}}
                   for eye, fit in result.centres.items()}
        | {"alignments": {labels[x.index]: {"t0_ns": x.t0_ns, "t1_ns": x.t1_ns, "frames": x.frames,
                                            "spread_m": x.spread_m} for x in a}})
    write_calibration(out, doc, overwrite=overwrite)
    if report_dir is not None:
        _report(result, labels, hole_diameter_m).write(report_dir)
    return result


def _frame_values(result: EyeballResult) -> dict:
    movements = [{"kind": m.kind, "t0_s": (m.t0_ns - result.start_ns) / 1e9, "t1_s": (m.t1_ns - result.start_ns) / 1e9,
                  "axis": m.axis.axis, "range_deg": m.axis.range_deg, "off_axis_rms_deg": m.axis.off_axis_rms_deg}
                 for m in result.movements]
    if result.frame is None:
        return {"measured": False, "why": result.frame_missing, "movements": movements}
    return {"measured": True, "pitch_yaw_angle_deg": result.frame.axes_angle_deg, "movements": movements}


def _report(result: EyeballResult, labels: dict[int, str], hole_diameter_m: float) -> Report:
    report = Report(f"Eyeball centres in the {result.head} frame")
    report.text(f"{len(result.alignments)} pinhole alignments found in the log, "
                + ", ".join(f"{len(i)} for the {e} eye" for e, i in result.eyes.items()) + ".\n")
    report.table(["eye", "x mm", "y mm", "z mm", "sd x", "sd y", "sd z", "line RMS mm", "axes spread deg"],
                 [[eye, *(fit.point * 1e3).tolist(), *(fit.sd_m * 1e3).tolist(), fit.rms_m * 1e3, fit.spread_deg]
                  for eye, fit in result.centres.items()])
    if result.frame is not None:
        report.text(f"Eyeball frame from {len(result.movements)} single-axis head movements; the fitted pitch and "
                    f"yaw axes are {result.frame.axes_angle_deg:.2f} deg apart (90 when square).\n")
    else:
        report.text(f"No eyeball frame: {result.frame_missing}.\n")
    if result.movements:
        report.table(["head movement", "t0 s", "t1 s", "span deg", "off-axis RMS deg"],
                     [[m.kind, (m.t0_ns - result.start_ns) / 1e9, (m.t1_ns - result.start_ns) / 1e9,
                       m.axis.range_deg, m.axis.off_axis_rms_deg] for m in result.movements])
    report.text(f"Alignment times count from the first {result.head} frame.\n")
    report.table(["alignment", "t0 s", "t1 s", "frames", "residual mm", "pinhole spread mm"],
                 [[labels[x.index], (x.t0_ns - result.start_ns) / 1e9, (x.t1_ns - result.start_ns) / 1e9, x.frames,
                   float(result.centres[eye].residuals_m[result.eyes[eye].index(x.index)]) * 1e3, x.spread_m * 1e3]
                  for eye in result.eyes for x in (result.alignments[i] for i in result.eyes[eye])])
    names = [labels[i] for eye in result.eyes for i in result.eyes[eye]]
    residuals = np.concatenate([fit.residuals_m for fit in result.centres.values()]) * 1e3
    report.bars("line_residuals", "each alignment's distance from its eye's centre (mm)", names, residuals, "mm")
    rows = []
    for eye, fit in result.centres.items():
        lines = [result.alignments[i] for i in result.eyes[eye]]
        a_m = float(np.mean([np.linalg.norm(x.pinhole_m - fit.point) for x in lines]))
        b_m = float(np.mean([np.linalg.norm(x.gaze_point_m - fit.point) for x in lines]))
        angle = max_pair_angle_deg([x.direction for x in lines])
        try:
            region = error_region(hole_diameter_m, a_m, b_m, min(angle, 178.0))
        except CalibrationError:
            continue
        rows.append([eye, a_m * 1e3, b_m * 1e3, angle, region.cone.half_angle_rad * 180 / np.pi,
                     region.along_m * 1e3, region.across_m * 1e3])
    if rows:
        report.text(f"Planning (calibrate.eyeball.error_region): the worst-case error region of two alignments "
                    f"through a {hole_diameter_m * 1e3:.1f} mm hole at this geometry (the widest pair of axes).\n")
        report.table(["eye", "pinhole mm", "target mm", "angle deg", "axis uncertainty deg", "along mm", "across mm"],
                     rows)
    return report
