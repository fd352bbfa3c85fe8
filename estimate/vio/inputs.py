"""What the VIO estimator eats: IMU samples, frames of tracked features, and the camera's place on the IMU.

Frames (DESIGN.md): ``imu`` is the body the estimator tracks (its poses are ``T_world_imu``),
``cam`` the camera with OpenCV axes, ``T_imu_cam`` the camera's pose in the IMU frame. Times are
nanoseconds on the IMU's clock: a camera stamp ``t_cam`` is on it at ``t_cam + t_offset_s``
(:mod:`calibrate.imu_camera`'s convention), which the reader applies.

A feature frame holds each tracked feature's id and its undistorted normalised image coordinates
``(x / z, y / z)`` in the camera (the front end's output; any camera model reduces to them).

:func:`read_eqvio_csv` reads the processed EuRoC excerpt GTSAM ships
(``gtsam/Data/eqvio_processed_30s.csv``: V1_01_easy's first 30 s, the ADIS16448 IMU at 200 Hz
and the cam0 feature tracks at 20 Hz in normalised coordinates, with the camera's intrinsics and
``T_ci`` in its ``meta`` rows; ``T_ci`` is EuRoC's ``T_BS`` of cam0, the camera in the IMU frame).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError
from acquire.frames import make_transform

__all__ = ["FeatureFrame", "VioInputs", "read_eqvio_csv", "gtsam_eqvio_csv", "feed"]


@dataclass(frozen=True)
class FeatureFrame:
    t_ns: int  # on the IMU's clock
    ids: np.ndarray  # (N,) int64 feature track ids
    xy_norm: np.ndarray  # (N, 2) undistorted normalised coordinates
    uv_px: np.ndarray | None = None  # (N, 2) the pixels they came from, for a back end on the camera's own model


@dataclass(frozen=True)
class VioInputs:
    t_imu_ns: np.ndarray  # (M,) int64, increasing
    gyro_rad_s: np.ndarray  # (M, 3) in the IMU frame
    accel_m_s2: np.ndarray  # (M, 3) specific force in the IMU frame
    frames: list[FeatureFrame]
    T_imu_cam: np.ndarray  # (4, 4)
    focal_px: float  # the camera's focal length, to express pixel noise in normalised units
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.t_imu_ns) < 2 or np.any(np.diff(self.t_imu_ns) <= 0):
            raise ConfigError("VIO inputs: IMU times must increase, with at least 2 samples")
        if self.gyro_rad_s.shape != (len(self.t_imu_ns), 3) or self.accel_m_s2.shape != (len(self.t_imu_ns), 3):
            raise ConfigError("VIO inputs: gyro and accel are (M, 3) for M IMU times")
        if any(b.t_ns <= a.t_ns for a, b in zip(self.frames, self.frames[1:])):
            raise ConfigError("VIO inputs: feature frames must be in increasing time order")


def feed(inputs: VioInputs, estimator, *, after_ns: int | None = None, from_frame: int = 0) -> list:
    """Give ``estimator`` (a back end or pipeline: ``add_imu`` / ``add_frame``) the inputs in time order:
    before each frame (from ``from_frame``, later than ``after_ns``) the IMU samples up to it. What
    ``add_frame`` returned, None left out."""
    frames = [f for f in inputs.frames[from_frame:] if after_ns is None or f.t_ns > after_ns]
    if not frames:
        return []
    i = int(np.searchsorted(inputs.t_imu_ns, frames[0].t_ns - 100_000_000 if after_ns is None else after_ns))
    out = []
    for frame in frames:
        while i < len(inputs.t_imu_ns) and inputs.t_imu_ns[i] <= frame.t_ns:
            estimator.add_imu(inputs.t_imu_ns[i], inputs.gyro_rad_s[i], inputs.accel_m_s2[i])
            i += 1
        if (result := estimator.add_frame(frame)) is not None:
            out.append(result)
    return out


def read_eqvio_csv(path: str | Path) -> VioInputs:
    """The processed EuRoC excerpt (module docstring) as :class:`VioInputs`."""
    path = Path(path)
    meta: dict[str, str] = {}
    imu_t, gyro, accel = [], [], []
    frames: dict[int, tuple[int, list[int], list[tuple[float, float]]]] = {}
    try:
        with path.open(newline="", encoding="utf-8") as f:
            for row in csv.DictReader(f):
                kind = row["row_type"]
                if kind == "meta":
                    meta[row["key"]] = row["value"]
                elif kind == "imu":
                    imu_t.append(_ns(row["t_abs"]))
                    gyro.append([float(row[k]) for k in ("gx", "gy", "gz")])
                    accel.append([float(row[k]) for k in ("ax", "ay", "az")])
                elif kind == "vision_feature":
                    t, ids, xy = frames.setdefault(int(row["frame_idx"]), (_ns(row["t_abs"]), [], []))
                    ids.append(int(row["landmark_id"]))
                    xy.append((float(row["u_norm"]), float(row["v_norm"])))
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"{path}: not an eqvio processed CSV ({exc})") from None
    if meta.get("measurement_space") != "normalized":
        raise ConfigError(f"{path}: measurement_space is {meta.get('measurement_space')!r}, expected 'normalized'")
    q = [float(meta[f"T_ci_q{k}"]) for k in "xyzw"]
    T_imu_cam = make_transform(Rotation.from_quat(q).as_matrix(), [float(meta[f"T_ci_t{k}"]) for k in "xyz"])
    order = np.argsort(imu_t, kind="stable")
    return VioInputs(np.asarray(imu_t, np.int64)[order], np.asarray(gyro)[order], np.asarray(accel)[order],
                     [FeatureFrame(t, np.asarray(ids, np.int64), np.asarray(xy, float)) for _, (t, ids, xy)
                      in sorted(frames.items())],
                     T_imu_cam, float(meta["camera_fx"]), meta)


def gtsam_eqvio_csv() -> Path:
    """The EuRoC excerpt inside the installed gtsam wheel (module docstring)."""
    import gtsam

    return Path(gtsam.__file__).parent / "Data" / "eqvio_processed_30s.csv"


def _ns(seconds: str) -> int:
    whole, _, frac = seconds.partition(".")
    return int(whole) * 1_000_000_000 + int((frac + "000000000")[:9])
