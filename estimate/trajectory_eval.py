"""Scoring an estimated trajectory against a reference: absolute and relative pose error through evo.

The metrics are those of Sturm et al. 2012 (TUM RGB-D benchmark, IROS): the *absolute* pose error
(APE; the benchmark's ATE) compares each estimated pose with the reference's at the same time,
after one alignment of the whole estimate (a rigid ``se3`` or similarity ``sim3`` Umeyama fit of
the positions, the first poses made to coincide with ``origin``, or ``none``); it measures global
consistency. The *relative* pose error (RPE) compares the motion between pose pairs a fixed
distance, time or number of poses apart; it measures drift per metre (or second) and does not
depend on the alignment (except its scale). Both are reported for the translation (m) and for the
rotation angle (deg), as RMSE, mean, median, standard deviation, min and max.

The arithmetic is evo's (``evo.core``: association, Umeyama alignment, APE and RPE), so the
figures are the ones ``evo_ape`` and ``evo_rpe`` print for the same inputs and options (RPE pairs
are taken along the reference, evo's ``--pairs_from_reference``; RPE per second, which evo lacks,
is its per-pose RPE on the poses ``delta`` s apart), and ``estimate.trajectory_error`` shares the
same alignment. This module adds what gazerig needs around it: trajectories read from gazerig
MCAP logs (``FrameTransform`` or ``TrackedPose`` topics, int-nanosecond stamps) as well as TUM and
EuRoC files, the format told from the content, and errors that say what to change instead of
evo's exceptions.

Sources are ``PATH`` for TUM and EuRoC files and ``PATH:TOPIC`` for a log, e.g.
``run.mcap:/gt/head`` or ``V1_01_easy_groundtruth.csv``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from evo.core import metrics
from evo.core.filters import FilterException
from evo.core.geometry import GeometryException
from evo.core.sync import SyncException, associate_trajectories
from evo.core.trajectory import PoseTrajectory3D
from evo.core.units import Unit

from acquire.errors import ConfigError

__all__ = [
    "ALIGNMENTS", "RPE_UNITS", "TrajectorySource", "parse_source", "resolve_source", "load_trajectory",
    "read_log_trajectory", "read_trajectory_file", "file_format", "trajectory_from_poses", "ErrorStatistics",
    "TrajectoryAlignment", "AlignedSeries", "Evaluation", "evaluate",
]

ALIGNMENTS = ("se3", "sim3", "none", "origin")
RPE_UNITS = {"m": Unit.meters, "s": Unit.seconds, "frames": Unit.frames}
POSE_SCHEMAS = ("foxglove.FrameTransform", "foxglove.PoseInFrame")  # FrameTransform, TrackedPose
MIN_POSES = 3  # fewer leave the alignment undetermined


# --- sources ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectorySource:
    """Where a trajectory is: a TUM or EuRoC file (``topic`` None), or a log's topic."""

    path: Path
    topic: str | None = None

    @property
    def is_log(self) -> bool:
        return self.path.suffix.lower() == ".mcap"

    def __str__(self) -> str:
        return f"{self.path}:{self.topic}" if self.topic else str(self.path)


def parse_source(text: str) -> TrajectorySource:
    """``PATH`` or ``PATH.mcap:TOPIC``; the topic is split off only after a ``.mcap`` path, so
    paths with colons in them still work for files. A log without a topic keeps ``topic`` None
    (:func:`load_trajectory` then takes its default topic or says which topics hold poses)."""
    lowered = text.lower()
    cut = lowered.find(".mcap:")
    if cut >= 0:
        path, topic = text[:cut + len(".mcap")], text[cut + len(".mcap:"):]
        if not topic:
            raise ConfigError(f"{text!r}: no topic after the colon; write PATH.mcap:TOPIC, e.g. run.mcap:/gt/head")
        return TrajectorySource(Path(path), topic)
    return TrajectorySource(Path(text))


def resolve_source(source: TrajectorySource | str, *, default_topic: str | None = None) -> TrajectorySource:
    """``source`` checked, with a log's topic filled in: ``default_topic`` when none was given and
    the log has it. Errors name what is missing: the file, the topic (listing the log's topics)."""
    if isinstance(source, str):
        source = parse_source(source)
    if not source.path.is_file():
        head, colon, _ = str(source.path).rpartition(":")
        if colon and Path(head).is_file():
            raise ConfigError(f"{source.path}: only MCAP logs (.mcap) have topics; give a TUM or EuRoC file as just "
                              f"PATH ({head})")
        raise ConfigError(f"{source.path}: no such file")
    if not source.is_log:
        if source.topic:
            raise ConfigError(f"{source}: only MCAP logs (.mcap) have topics; give a TUM or EuRoC file as just PATH")
        return source
    from acquire.log_reader import LogReader

    with LogReader(source.path) as reader:
        return TrajectorySource(source.path, _topic_to_read(reader, source.path, source.topic, default_topic))


def load_trajectory(source: TrajectorySource | str, *, child_frame: str | None = None,
                    default_topic: str | None = None) -> PoseTrajectory3D:
    """The trajectory at ``source`` (a :class:`TrajectorySource` or its text form).

    ``default_topic`` is used for a log given without a topic when the log has it;
    ``child_frame`` picks one child frame (or tracked body) of a topic that carries several.
    """
    source = resolve_source(source, default_topic=default_topic)
    if not source.is_log:
        return read_trajectory_file(source.path)
    return read_log_trajectory(source.path, source.topic, child_frame=child_frame)


# --- MCAP logs ---------------------------------------------------------------------------------------


def read_log_trajectory(path: str | Path, topic: str, *, child_frame: str | None = None) -> PoseTrajectory3D:
    """The poses on ``topic`` of a gazerig log, stamped with each record's ``t_ns``.

    ``FrameTransform`` records give ``T_<parent>_<child>``, ``TrackedPose`` records
    ``T_<frame_id>_<body>`` (those with ``tracking_valid`` False are skipped, as are poses with
    non-finite values). A topic such as ``/tf`` carries many child frames: then ``child_frame``
    must name one; a topic with a single child frame is taken whole.
    """
    from acquire.log_reader import LogReader

    path = Path(path)
    with LogReader(path) as reader:
        _topic_to_read(reader, path, topic, None)
        by_child, parents, invalid, others = _collect_poses(reader, topic)
        if not by_child:
            held = [f"{invalid} poses with tracking_valid false"] if invalid else []
            held += sorted(others)
            raise ConfigError(f"{path}:{topic} holds no poses{' (it holds ' + ', '.join(held) + ')' if held else ''}; "
                              f"give a topic of FrameTransform or TrackedPose records: "
                              f"{_topics_text(reader, poses_only=True)}")
    child = _pick_child(path, topic, sorted(by_child), child_frame)
    if len(parents[child]) > 1:
        raise ConfigError(f"{path}:{topic}: {child!r} is given in several frames "
                          f"({', '.join(sorted(parents[child]))}); a trajectory must be in one")
    poses = by_child[child]
    name = f"{path}:{topic}" + (f"[{child}]" if len(by_child) > 1 else "")
    return trajectory_from_poses([p[0] for p in poses], [p[1] for p in poses], [p[2] for p in poses],
                                 name=name, empty_hint=f"{path}:{topic} holds no finite pose of {child!r}")


def _collect_poses(reader, topic: str):
    """``(poses by child frame, parent frames by child frame, invalid TrackedPoses, other record types)``."""
    from acquire.messages import FrameTransform, TrackedPose

    by_child: dict[str, list[tuple[int, tuple, tuple]]] = {}
    parents: dict[str, set[str]] = {}
    invalid, others = 0, set()
    for msg in reader.messages([topic]):
        record = msg.record
        if isinstance(record, FrameTransform):
            child, parent, p_m = record.child_frame_id, record.parent_frame_id, record.translation_m
        elif isinstance(record, TrackedPose):
            if not record.tracking_valid:
                invalid += 1
                continue
            child, parent, p_m = record.body, record.frame_id, record.position_m
        else:
            others.add(type(record).__name__ if record is not None else (msg.schema_name or "undecoded") + " records")
            continue
        by_child.setdefault(child, []).append((int(record.t_ns), tuple(p_m), tuple(record.quat_xyzw)))
        parents.setdefault(child, set()).add(parent)
    return by_child, parents, invalid, others


def _topic_to_read(reader, path: Path, topic: str | None, default_topic: str | None) -> str:
    """The topic asked for, or the default one; a clear error naming the log's topics otherwise."""
    topics = reader.topics
    if topic is None:
        if default_topic is not None and default_topic in topics:
            return default_topic
        default = f" (it has no {default_topic})" if default_topic else ""
        raise ConfigError(f"{path}: say which topic holds the poses{default}, as {path}:TOPIC; "
                          f"its pose topics: {_topics_text(reader, poses_only=True)}")
    if topic not in topics:
        raise ConfigError(f"{path} has no topic {topic!r}; it has: {_topics_text(reader)}")
    return topic


def _topics_text(reader, *, poses_only: bool = False) -> str:
    """``/gt/head (foxglove.FrameTransform), ...`` for error messages."""
    entries = []
    for name, channel in sorted(reader.topics.items()):
        schema = reader.schema_of(channel)
        schema_name = schema.name if schema else "no schema"
        if not poses_only or schema_name in POSE_SCHEMAS:
            entries.append(f"{name} ({schema_name})")
    return ", ".join(entries) or "none"


def _pick_child(path: Path, topic: str, children: list[str], child_frame: str | None) -> str:
    """The one child frame to read: the only one, or the one ``child_frame`` names."""
    if len(children) == 1:
        return children[0]
    if child_frame is None:
        raise ConfigError(f"{path}:{topic} carries {len(children)} child frames ({', '.join(children)}); "
                          f"choose one with --child-frame")
    if child_frame not in children:
        raise ConfigError(f"{path}:{topic} has no child frame {child_frame!r}; it carries: {', '.join(children)}")
    return child_frame


def trajectory_from_poses(t_ns, p_m, quat_xyzw, *, name: str | None = None,
                          empty_hint: str = "no valid poses") -> PoseTrajectory3D:
    """An evo trajectory (seconds, w-first quaternions) from gazerig poses (int ns, ``quat_xyzw``).

    Poses are sorted by time (evo's association wants sorted stamps); of poses with one stamp the
    first is kept, and poses with non-finite values are dropped.
    """
    t_ns = np.asarray(t_ns, np.int64).reshape(-1)
    p_m = np.asarray(p_m, float).reshape(-1, 3)
    q_xyzw = np.asarray(quat_xyzw, float).reshape(-1, 4)
    finite = np.isfinite(p_m).all(axis=1) & np.isfinite(q_xyzw).all(axis=1) & (np.linalg.norm(q_xyzw, axis=1) > 0)
    t_ns, p_m, q_xyzw = t_ns[finite], p_m[finite], q_xyzw[finite]
    if len(t_ns) == 0:
        raise ConfigError(empty_hint)
    order = np.argsort(t_ns, kind="stable")
    _, first = np.unique(t_ns[order], return_index=True)
    keep = order[first]
    return PoseTrajectory3D(positions_xyz=p_m[keep], orientations_quat_wxyz=np.roll(q_xyzw[keep], 1, axis=1),
                            timestamps=t_ns[keep] / 1e9, name=name)


# --- TUM and EuRoC files ----------------------------------------------------------------------------------


def file_format(path: str | Path) -> str:
    """``"tum"`` or ``"euroc"``, told from the first data line (the extensions are no guide: both
    are often ``.txt`` or ``.csv``).

    TUM: ``timestamp tx ty tz qx qy qz qw``, space separated, stamps in seconds. EuRoC ground
    truth: comma separated, integer nanosecond stamps, then ``p_RS_R_{x,y,z}`` and the
    quaternion *w first* (``q_RS_{w,x,y,z}``), then velocities and biases.
    """
    path = Path(path)
    line = _first_data_line(path)
    if "," in line:
        stamp = line.split(",", 1)[0].strip()
        if not stamp.isdigit():
            raise ConfigError(f"{path}: comma-separated, but its first column ({stamp!r}) is no integer nanosecond "
                              f"stamp; a EuRoC ground-truth CSV starts each line with one")
        return "euroc"
    fields = line.split()
    if len(fields) == 8:
        return "tum"
    raise ConfigError(f"{path}: neither a TUM file (8 space-separated columns: timestamp tx ty tz qx qy qz qw) nor a "
                      f"EuRoC CSV (comma-separated, ns stamps); its first data line has {len(fields)} columns")


def _first_data_line(path: Path) -> str:
    try:
        with open(path, encoding="utf-8-sig") as f:
            for line in f:
                if line.strip() and not line.lstrip().startswith("#"):
                    return line.strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {path} as a trajectory file: {exc}") from None
    raise ConfigError(f"{path} holds no poses (only comments or blank lines)")


def read_trajectory_file(path: str | Path) -> PoseTrajectory3D:
    """A TUM or EuRoC trajectory file, read by evo's own readers, sorted by time."""
    from evo.tools.file_interface import FileInterfaceException, read_euroc_csv_trajectory, read_tum_trajectory_file

    path = Path(path)
    kind = file_format(path)
    reader = read_euroc_csv_trajectory if kind == "euroc" else read_tum_trajectory_file
    try:
        trajectory = reader(path)
    except FileInterfaceException as exc:
        raise ConfigError(f"{path} (read as {kind.upper()}): {exc}") from None
    trajectory.name = str(path)
    order = np.argsort(trajectory.timestamps, kind="stable")
    if np.any(order != np.arange(len(order))):
        trajectory.reduce_to_ids(order)
    return trajectory


# --- results ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorStatistics:
    """One error's statistics over the compared poses (or pose pairs), in the unit its name carries."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float

    @classmethod
    def of(cls, metric: metrics.PE) -> "ErrorStatistics":
        stats = metric.get_all_statistics()
        return cls(**{k: float(stats[k]) for k in ("rmse", "mean", "median", "std", "min", "max")})

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in ("rmse", "mean", "median", "std", "min", "max")}


@dataclass(frozen=True)
class TrajectoryAlignment:
    """``p_reference = scale * R @ p_estimate + t_m`` (after ``transform_estimate``), as plain lists."""

    method: str
    R: list[list[float]]
    t_m: list[float]
    scale: float

    def as_dict(self) -> dict:
        return {"method": self.method, "R": self.R, "t_m": self.t_m, "scale": self.scale}


@dataclass(frozen=True)
class AlignedSeries:
    """The associated poses, for plots: times, reference and aligned estimated positions, APE per pose."""

    t_s: np.ndarray
    p_reference_m: np.ndarray
    p_estimate_m: np.ndarray
    ape_translation_m: np.ndarray


@dataclass(frozen=True)
class Evaluation:
    """APE and RPE of an estimate against a reference (module docstring)."""

    poses: int  # associated pose pairs
    estimate_poses: int
    reference_poses: int
    t_start_s: float  # span of the associated poses, on the reference's stamps
    t_end_s: float
    max_diff_s: float
    alignment: TrajectoryAlignment
    ape_translation_m: ErrorStatistics
    ape_rotation_deg: ErrorStatistics
    rpe_delta: float
    rpe_unit: str
    rpe_pairs: int
    rpe_translation_m: ErrorStatistics
    rpe_rotation_deg: ErrorStatistics
    series: AlignedSeries | None = field(default=None, repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def as_dict(self) -> dict:
        """JSON-ready (plain floats, ints, strings and lists); the per-pose series is left out."""
        return {
            "poses": self.poses, "estimate_poses": self.estimate_poses, "reference_poses": self.reference_poses,
            "t_start_s": float(self.t_start_s), "t_end_s": float(self.t_end_s), "duration_s": float(self.duration_s),
            "max_diff_s": float(self.max_diff_s), "alignment": self.alignment.as_dict(),
            "ape": {"translation_m": self.ape_translation_m.as_dict(), "rotation_deg": self.ape_rotation_deg.as_dict()},
            "rpe": {"delta": float(self.rpe_delta), "unit": self.rpe_unit, "pairs": self.rpe_pairs,
                    "translation_m": self.rpe_translation_m.as_dict(),
                    "rotation_deg": self.rpe_rotation_deg.as_dict()},
        }

    def summary_line(self) -> str:
        scale = f", scale {self.alignment.scale:.4f}" if self.alignment.method == "sim3" else ""
        ape_t, ape_r, rpe_t, rpe_r = (self.ape_translation_m, self.ape_rotation_deg, self.rpe_translation_m,
                                      self.rpe_rotation_deg)
        return (f"{self.poses} poses over {self.duration_s:.1f} s ({self.alignment.method} alignment{scale}): "
                f"APE {ape_t.rmse:.4f} m RMSE (max {ape_t.max:.4f} m), {ape_r.rmse:.3f} deg; "
                f"RPE per {self.rpe_delta:g} {self.rpe_unit} ({self.rpe_pairs} pairs): {rpe_t.rmse:.4f} m, "
                f"{rpe_r.rmse:.3f} deg RMSE")


# --- evaluation -------------------------------------------------------------------------------------------


def evaluate(estimate: PoseTrajectory3D, reference: PoseTrajectory3D, *, align: str = "se3",
             max_diff_s: float = 0.01, rpe_delta: float = 1.0, rpe_unit: str = "m",
             transform_estimate=None) -> Evaluation:
    """APE and RPE of ``estimate`` against ``reference`` (neither is modified).

    Poses are associated by nearest stamp within ``max_diff_s`` (evo's association; a reference
    far denser than the estimate, such as 200 Hz motion capture, simply gives each estimated pose
    its nearest reference pose). ``transform_estimate`` (4x4) is applied on the right of every
    estimated pose, ``T_world_est @ X``, when the estimate's body frame is not the reference's
    (e.g. ``X = T_imu_head`` for an IMU estimate against head ground truth). Then the estimate is
    aligned (``align``: ``se3``, ``sim3``, ``origin`` or ``none``) and scored. RPE pairs are
    consecutive, each ``rpe_delta`` apart in ``rpe_unit``: metres travelled along the reference,
    seconds, or associated poses (``frames``).
    """
    _check_options(align, max_diff_s, rpe_delta, rpe_unit)
    reference_a, estimate_a = _associate(reference, estimate, max_diff_s)
    if transform_estimate is not None:
        estimate_a.transform(_checked_transform(transform_estimate), right_mul=True)
    alignment = _align(estimate_a, reference_a, align)
    ape_t = _processed(metrics.APE(metrics.PoseRelation.translation_part), reference_a, estimate_a)
    ape_r = _processed(metrics.APE(metrics.PoseRelation.rotation_angle_deg), reference_a, estimate_a)
    rpe_t, rpe_r, pairs = _relative_errors(reference_a, estimate_a, rpe_delta, rpe_unit)
    t_s = reference_a.timestamps
    return Evaluation(
        poses=reference_a.num_poses, estimate_poses=estimate.num_poses, reference_poses=reference.num_poses,
        t_start_s=float(t_s[0]), t_end_s=float(t_s[-1]), max_diff_s=float(max_diff_s), alignment=alignment,
        ape_translation_m=ErrorStatistics.of(ape_t), ape_rotation_deg=ErrorStatistics.of(ape_r),
        rpe_delta=float(rpe_delta), rpe_unit=rpe_unit, rpe_pairs=pairs,
        rpe_translation_m=ErrorStatistics.of(rpe_t), rpe_rotation_deg=ErrorStatistics.of(rpe_r),
        series=AlignedSeries(t_s.copy(), reference_a.positions_xyz.copy(), estimate_a.positions_xyz.copy(),
                             np.asarray(ape_t.error, float).copy()))


def _check_options(align: str, max_diff_s: float, rpe_delta: float, rpe_unit: str) -> None:
    if align not in ALIGNMENTS:
        raise ConfigError(f"unknown alignment {align!r}; use one of {', '.join(ALIGNMENTS)}")
    if rpe_unit not in RPE_UNITS:
        raise ConfigError(f"unknown RPE unit {rpe_unit!r}; use one of {', '.join(RPE_UNITS)}")
    if not max_diff_s > 0:
        raise ConfigError(f"--max-diff must be positive seconds, got {max_diff_s}")
    if not rpe_delta > 0:
        raise ConfigError(f"--rpe-delta must be positive, got {rpe_delta}")
    if rpe_unit == "frames" and float(rpe_delta) != int(rpe_delta):
        raise ConfigError(f"--rpe-delta counts poses with --rpe-unit frames: give a whole number, not {rpe_delta}")


def _span(trajectory: PoseTrajectory3D) -> str:
    t = trajectory.timestamps
    return f"{t[0]:.3f} to {t[-1]:.3f} s ({trajectory.num_poses} poses)"


def _associate(reference: PoseTrajectory3D, estimate: PoseTrajectory3D,
               max_diff_s: float) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    """Copies of both reduced to the poses that pair up in time; too few is a clear error."""
    try:
        reference_a, estimate_a = associate_trajectories(reference, estimate, max_diff=max_diff_s)
        found = reference_a.num_poses
    except SyncException:
        found = 0
    if found < MIN_POSES:
        raise ConfigError(f"only {found} estimated poses lie within {max_diff_s:g} s of a reference pose (need "
                          f"{MIN_POSES}): the estimate spans {_span(estimate)}, the reference {_span(reference)}; "
                          f"if they overlap, allow a larger stamp difference with --max-diff, else they are on "
                          f"different clocks or from different runs")
    return reference_a, estimate_a


def _checked_transform(T) -> np.ndarray:
    T = np.asarray(T, float)
    if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError(f"transform_estimate must be a 4x4 homogeneous transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ConfigError("transform_estimate's rotation is not a rotation matrix")
    return T


def _align(estimate: PoseTrajectory3D, reference: PoseTrajectory3D, method: str) -> TrajectoryAlignment:
    """Align ``estimate`` in place to ``reference`` by ``method``; the transform used."""
    if method == "none":
        R, t, scale = np.eye(3), np.zeros(3), 1.0
    elif method == "origin":
        T = estimate.align_origin(reference)
        R, t, scale = T[:3, :3], T[:3, 3], 1.0
    else:
        try:
            R, t, scale = estimate.align(reference, correct_scale=method == "sim3")
        except GeometryException:
            raise ConfigError(f"cannot fit an {method} alignment: the {estimate.num_poses} associated estimated "
                              f"positions are (nearly) collinear or all alike; use --align origin or none") from None
    return TrajectoryAlignment(method, np.asarray(R, float).tolist(), np.asarray(t, float).tolist(), float(scale))


def _processed(metric: metrics.PE, reference: PoseTrajectory3D, estimate: PoseTrajectory3D) -> metrics.PE:
    metric.process_data((reference, estimate))
    return metric


def _relative_errors(reference: PoseTrajectory3D, estimate: PoseTrajectory3D, delta: float,
                     unit: str) -> tuple[metrics.RPE, metrics.RPE, int]:
    """Translation and rotation RPE over consecutive pairs ``delta`` apart, and the number of pairs.

    evo picks pairs by metres travelled (here along the reference, the true path) or by pose
    count; for seconds both trajectories are first reduced to the chain of poses each at least
    ``delta`` s after the previous one (as evo's path pairs are chained), then compared pose to
    next pose.
    """
    pair_ref, pair_est, evo_delta, evo_unit = reference, estimate, delta, RPE_UNITS[unit]
    if unit == "s":
        ids = _ids_every(reference.timestamps, delta)
        pair_ref, pair_est = copy.deepcopy(reference), copy.deepcopy(estimate)
        pair_ref.reduce_to_ids(ids)
        pair_est.reduce_to_ids(ids)
        evo_delta, evo_unit = 1, Unit.frames
    elif unit == "frames":
        evo_delta = int(delta)
    results = []
    try:
        for relation in (metrics.PoseRelation.translation_part, metrics.PoseRelation.rotation_angle_deg):
            rpe = metrics.RPE(relation, delta=evo_delta, delta_unit=evo_unit, pairs_from_reference=True)
            rpe.process_data((pair_ref, pair_est))
            results.append(rpe)
    except FilterException:
        results = []
    if not results or len(results[0].error) == 0:
        duration_s = reference.timestamps[-1] - reference.timestamps[0]
        raise ConfigError(f"RPE per {delta:g} {unit}: no two associated poses are that far apart (the reference "
                          f"travels {reference.path_length:.2f} m over {duration_s:.2f} s in {reference.num_poses} "
                          f"poses); lower --rpe-delta")
    return results[0], results[1], len(results[0].error)


def _ids_every(t_s: np.ndarray, delta_s: float) -> list[int]:
    """Indices from the first, each the first pose at least ``delta_s`` after the previous one,
    with a microsecond of slack: evo keeps stamps as float seconds, which resolve Unix-epoch times
    to about 0.24 us only."""
    ids = [0]
    while True:
        nxt = int(np.searchsorted(t_s, t_s[ids[-1]] + delta_s - 1e-6, side="left"))
        if nxt >= len(t_s):
            return ids
        ids.append(max(nxt, ids[-1] + 1))
