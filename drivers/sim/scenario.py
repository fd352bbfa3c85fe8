"""What every scenario of the simulated lab shares: the interface, the session it produces, helpers.

A scenario is a frozen dataclass of parameters (every field has a documented default; a scenario
YAML file overrides them, see :mod:`drivers.sim.catalog`) with two methods: which streams each of
its devices produces (:meth:`Scenario.device_streams`, what the simulated twins and emulators
serve) and :meth:`Scenario.generate`, which draws one whole session from one generator per part
of the world. Sessions start at the fixed :data:`EPOCH_NS`, so a (scenario, seed, duration)
gives the same records, and the same log file, bit for bit.

Records are ``(log time ns, topic, record)`` with topics ``/<device>/<stream>`` for what devices
measure and ``/gt/<name>`` for ground truth; each device's records carry its own clock's stamps
(``ts_device_ns``), drawn from the session's :class:`ClockModel` per device.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from acquire import messages as m
from acquire.errors import ConfigError
from acquire.sim_device import ClockModel

EPOCH_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: where every simulated session starts

Record = tuple[int, str, Any]  # (log time ns, topic, record)


@dataclass(frozen=True)
class StreamInfo:
    """One stream a scenario's device produces: ``/<device>/<stream>``, at ``rate_hz`` (None: no steady rate: once,
    or only for a while, as the slam3d anchor board's images)."""

    stream: str
    record_type: type
    rate_hz: float | None


@dataclass(frozen=True)
class SimulatedSession:
    """Every record of one simulated session, in log-time order, and its ground truth (JSON data)."""

    records: list[Record]
    ground_truth: dict[str, Any]


class Scenario(ABC):
    """A seeded plan of what the simulated subject and devices do. Subclasses are frozen dataclasses.

    ``random_parts`` names the independent parts of the world, each of which gets its own
    generator (so adding a device does not change what the others record); new parts go at the
    end of the tuple.
    """

    name: ClassVar[str]
    random_parts: ClassVar[tuple[str, ...]]

    @classmethod
    def summary(cls) -> str:
        """The first line of the scenario's docstring (what ``gazerig simulate --list`` prints)."""
        return (cls.__doc__ or "").strip().splitlines()[0]

    @classmethod
    def parameters(cls) -> tuple[str, ...]:
        """The fields a scenario file may set."""
        return tuple(f.name for f in fields(cls) if f.init)  # type: ignore[arg-type]

    @abstractmethod
    def device_streams(self) -> dict[str, tuple[StreamInfo, ...]]:
        """Each simulated device's streams (topics ``/<device>/<stream>``)."""

    @abstractmethod
    def generate(self, rngs: dict[str, np.random.Generator], duration_s: float) -> SimulatedSession:
        """The whole session of ``duration_s`` seconds, drawn from ``rngs`` (one per random part)."""


def random_streams(seed: int, parts: tuple[str, ...]) -> dict[str, np.random.Generator]:
    """One independent generator per part of the world (numpy ``SeedSequence`` children).

    So the subject's path does not change when a device is added, and the first seconds of a
    session do not depend on its duration.
    """
    children = np.random.SeedSequence(seed).spawn(len(parts))
    return {part: np.random.default_rng(child) for part, child in zip(parts, children)}


def draw_clock(rng: np.random.Generator, drift_sd_ppm: float, jitter_s: float) -> ClockModel:
    """A device clock: offset uniform in [0, 10^4) s (a device's uptime), drift N(0, sd) ppm."""
    return ClockModel(rng.uniform(0, 1e4), rng.normal(0, drift_sd_ppm), jitter_s)


def clocks_json(clocks: dict[str, ClockModel]) -> dict[str, dict[str, float]]:
    return {d: {"offset_s": c.offset_s, "drift_ppm": c.drift_ppm, "jitter_s": c.jitter_s} for d, c in clocks.items()}


def ns(t_s: float) -> int:
    """Log time (ns) of session time ``t_s`` (s from the start of the session)."""
    return EPOCH_NS + int(round(t_s * 1e9))


def sample_times(t0_s: float, t1_s: float, rate_hz: float) -> np.ndarray:
    """Times (s) of a ``rate_hz`` stream's samples in ``[t0_s, t1_s)``, on the session's grid k / rate."""
    k0, k1 = int(np.ceil(t0_s * rate_hz)), int(np.ceil(t1_s * rate_hz))
    return np.arange(k0, k1) / rate_hz


def device_stamps_ns(clock: ClockModel, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The device clock's stamps of samples taken at session times ``t_s`` (with its jitter)."""
    return clock.device_times_ns(np.round(np.asarray(t_s) * 1e9).astype(np.int64), rng)


def burst_starts(t_s: np.ndarray, rate_per_s: float, duration_s: float, rng: np.random.Generator) -> np.ndarray:
    """When bursts of ``duration_s`` touching the times ``t_s`` start: a Poisson process of ``rate_per_s``."""
    if len(t_s) == 0 or rate_per_s <= 0:
        return np.zeros(0)
    span = t_s[-1] - t_s[0] + duration_s
    starts = t_s[0] - duration_s + np.cumsum(rng.exponential(1.0 / rate_per_s, int(span * rate_per_s * 3) + 10))
    return starts[starts < t_s[-1]]


def bursts(t_s: np.ndarray, rate_per_s: float, duration_s: float, rng: np.random.Generator) -> np.ndarray:
    """Which of the times ``t_s`` fall in a burst: bursts start as a Poisson process of ``rate_per_s``."""
    inside = np.zeros(len(t_s), dtype=bool)
    for start in burst_starts(t_s, rate_per_s, duration_s, rng):
        inside |= (t_s >= start) & (t_s < start + duration_s)
    return inside


def plain(value):
    """numpy scalars and arrays as JSON values (for the ground-truth metadata)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON data")


def check_duration(duration_s: float) -> float:
    if not 0 < duration_s <= 3600:
        raise ConfigError(f"duration must be in (0, 3600] s, got {duration_s}")
    return float(duration_s)


def ground_truth_records(t_s: np.ndarray, T_world_head: np.ndarray, fixation_starts_s: np.ndarray,
                         fixation_points_world: np.ndarray) -> list[Record]:
    """``/gt/head`` (``T_world_head`` at each of ``t_s``) and ``/gt/fixation`` (each fixated point,
    at the start of its fixation): the ground truth every scenario writes."""
    quats = Rotation.from_matrix(T_world_head[:, :3, :3]).as_quat(canonical=True)
    records = [(ns(t), "/gt/head", m.FrameTransform(ns(t), "world", "head", tuple(p), tuple(q)))
               for t, p, q in zip(t_s.tolist(), T_world_head[:, :3, 3].tolist(), quats.tolist())]
    records += [(ns(t), "/gt/fixation", m.FrameTransform(ns(t), "world", "fixation", tuple(p), (0.0, 0.0, 0.0, 1.0)))
                for t, p in zip(np.asarray(fixation_starts_s).tolist(), np.asarray(fixation_points_world).tolist())]
    return records
