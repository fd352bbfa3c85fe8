"""``gazerig import eqvio CSV --out LOG``: an eqvio processed CSV as a gazerig session log.

The CSV (:func:`estimate.vio.inputs.read_eqvio_csv`; GTSAM's wheel ships 30 s of EuRoC V1_01_easy
as ``gtsam/Data/eqvio_processed_30s.csv``) holds a VI-sensor's IMU samples, its camera's feature
tracks in undistorted normalised coordinates, the camera's intrinsics and its pose in the IMU
frame. The log holds them as a camera + IMU device ``DEVICE`` records them (``slam`` by default, the
SLAM camera of the slam3d rig, which is what the VIO estimator reads unless told otherwise):

* ``/DEVICE/imu``: ``ImuSample`` in frame ``imu0`` (EuRoC's body frame ``B``);
* ``/DEVICE/features``: ``Keypoints`` in frame ``cam0``, the tracks back in pixels of an
  undistorted pinhole (``uv = K [x y 1]^T``, the CSV's ``camera_f*`` / ``camera_c*``);
* ``/DEVICE/calibration``: that pinhole's ``CameraCalibration`` (``plumb_bob``, zero distortion;
  EuRoC's cam0 is 752 x 480);
* the attachment ``calibration/imu_camera/imu_camera.yaml``: an imu-camera calibration file with
  ``T_imu0_cam0`` (the CSV's ``T_ci``, EuRoC's ``T_BS`` of cam0) and a zero time offset, which
  ``gazerig replay LOG --estimator vio`` finds by itself;
* metadata ``import`` (the source, the counts) and ``eqvio`` (the CSV's own meta rows).

Log times are the CSV's absolute times (EuRoC's nanosecond stamps), so the log lines up with
EuRoC's ground-truth files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from acquire import messages as m
from acquire.log_writer import LogWriter, staged_output
from calibrate.files import calibration_document, calibration_text, log_attachment_name, transform_entry
from estimate.vio.inputs import VioInputs, read_eqvio_csv

__all__ = ["EqvioImport", "import_eqvio"]

IMU_FRAME, CAMERA_FRAME = "imu0", "cam0"
EUROC_IMAGE_SIZE = (752, 480)  # cam0 of the EuRoC MAV datasets' VI-sensor
CALIBRATION_NAME = "imu_camera"


@dataclass(frozen=True)
class EqvioImport:
    source: Path
    out_log: Path
    messages: dict[str, int]  # per topic
    features: int  # feature observations over all frames
    start_ns: int
    end_ns: int

    def as_dict(self) -> dict[str, Any]:
        return {"source": str(self.source), "out_log": str(self.out_log), "messages": self.messages,
                "features": self.features, "start_ns": self.start_ns, "end_ns": self.end_ns}


def import_eqvio(csv_path: str | Path, out_log: str | Path, *, device: str = "slam",
                 overwrite: bool = False) -> EqvioImport:
    """Write the eqvio CSV at ``csv_path`` as the log ``out_log`` (module docstring).

    Raises ConfigError when the CSV is not an eqvio processed one or ``out_log`` exists without
    ``overwrite``; the log appears only when the import succeeds."""
    csv_path, out_log = Path(csv_path), Path(out_log)
    inputs = read_eqvio_csv(csv_path)
    calibration = camera_calibration(inputs)
    K = np.asarray(calibration.K, float).reshape(3, 3)
    topics = {kind: f"/{device}/{kind}" for kind in ("imu", "features", "calibration")}
    records = [(int(t), 0, topics["imu"], m.ImuSample(int(t), int(t), IMU_FRAME, tuple(g), tuple(a)))
               for t, g, a in zip(inputs.t_imu_ns, inputs.gyro_rad_s, inputs.accel_m_s2)]
    for frame in inputs.frames:
        uv_px = frame.xy_norm @ K[:2, :2].T + K[:2, 2]
        records.append((frame.t_ns, 1, topics["features"],
                        m.Keypoints(frame.t_ns, frame.t_ns, CAMERA_FRAME, frame.ids, uv_px)))
    records.sort(key=lambda r: r[:2])  # log time, the IMU sample first at a tie (it is older data)
    start_ns, end_ns = records[0][0], records[-1][0]
    counts = {topics["calibration"]: 1, topics["imu"]: len(inputs.t_imu_ns), topics["features"]: len(inputs.frames)}
    with staged_output(out_log, overwrite=overwrite, inputs=(csv_path,)) as part, \
            LogWriter(part, overwrite=True, flush_interval_s=1e6, library="gazerig eqvio import") as writer:
        writer.add_attachment(log_attachment_name(CALIBRATION_NAME, f"{CALIBRATION_NAME}.yaml"), "application/yaml",
                              imu_camera_file(inputs, csv_path).encode(), log_time_ns=start_ns)
        writer.write(topics["calibration"], calibration, log_time_ns=start_ns)
        for t_ns, _, topic, record in records:
            writer.write(topic, record, log_time_ns=t_ns)
        report = EqvioImport(csv_path, out_log, counts, sum(len(f.ids) for f in inputs.frames), start_ns, end_ns)
        writer.add_metadata("import", {"importer": __name__, "device": device,
                                       **{k: str(v) for k, v in report.as_dict().items() if k != "out_log"}})
        writer.add_metadata("eqvio", inputs.meta)
    return report


def camera_calibration(inputs: VioInputs) -> m.CameraCalibration:
    """The undistorted pinhole the CSV's normalised coordinates belong to."""
    meta = inputs.meta
    fx, fy, cx, cy = (float(meta[f"camera_{k}"]) for k in ("fx", "fy", "cx", "cy"))
    width, height = EUROC_IMAGE_SIZE
    return m.CameraCalibration(int(inputs.t_imu_ns[0]), CAMERA_FRAME, width, height, "plumb_bob", (0.0,) * 5,
                               (fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0))


def imu_camera_file(inputs: VioInputs, csv_path: Path) -> str:
    """The imu-camera calibration file (:mod:`calibrate.files`) of the CSV's ``T_ci``."""
    doc = calibration_document(
        "imu-camera", inputs={"source": str(csv_path), "from": "the CSV's T_ci meta rows (EuRoC's T_BS of cam0)"},
        transforms=[transform_entry(IMU_FRAME, CAMERA_FRAME, inputs.T_imu_cam)], values={"t_offset_s": 0.0})
    return calibration_text(doc)
