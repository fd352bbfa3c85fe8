"""How fast the VIO back end runs, on the first 30 s of EuRoC V1_01_easy that GTSAM's wheel ships.

The goal: well above real time (the SLAM rig's camera at 30 Hz, EuRoC's at 20 Hz) on this
machine, so the estimator keeps up live and replays logs quickly. Measured in this run:

* back end -- :class:`estimate.vio.backend.VioBackend` fed the excerpt's IMU samples and feature
  frames (561 keyframes after the 2 s static start): keyframes per wall-clock second, and its
  ratio to the recording's own 20 Hz;
* baseline -- the same IMU samples preintegrated alone (GTSAM's ``PreintegratedCombinedMeasurements``,
  no solver): what the IMU path costs by itself.

With ``../shared/data/euroc`` present it also prints the online and smoothed RMS ATE. Asserts nothing.

    python benchmarks/vio_euroc.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimate.trajectory_error import absolute_trajectory_error  # noqa: E402
from estimate.vio.backend import VioBackend  # noqa: E402
from estimate.vio.imu import ImuNoise, preintegration_params, static_start  # noqa: E402
from estimate.vio.inputs import feed, read_eqvio_csv  # noqa: E402

CAMERA_HZ = 20.0
GROUND_TRUTH = ROOT.parent / "shared" / "data" / "euroc" / "V1_01_easy_groundtruth.csv"


def main() -> None:
    import gtsam

    inputs = read_eqvio_csv(os.path.join(os.path.dirname(gtsam.__file__), "Data", "eqvio_processed_30s.csv"))
    start = static_start(inputs.t_imu_ns, inputs.gyro_rad_s, inputs.accel_m_s2)

    began = time.perf_counter()
    pim = gtsam.PreintegratedCombinedMeasurements(preintegration_params(ImuNoise()), gtsam.imuBias.ConstantBias())
    for dt, g, a in zip(np.diff(inputs.t_imu_ns) * 1e-9, inputs.gyro_rad_s, inputs.accel_m_s2):
        pim.integrateMeasurement(a, g, dt)
    imu_s = time.perf_counter() - began

    backend = VioBackend(inputs.T_imu_cam, inputs.focal_px)
    backend.start(start.t_ns, start.R_world_imu, start.gyro_bias_rad_s)
    began = time.perf_counter()
    states = feed(inputs, backend, after_ns=start.t_ns)
    vio_s = time.perf_counter() - began
    rate = len(states) / vio_s
    print(f"back end: {len(states)} keyframes in {vio_s:.2f} s = {rate:.0f} keyframes/s, "
          f"{rate / CAMERA_HZ:.1f}x real time at {CAMERA_HZ:.0f} Hz ({rate / 30.0:.1f}x at 30 Hz)")
    print(f"baseline: {len(inputs.t_imu_ns)} IMU samples preintegrated alone in {imu_s * 1e3:.1f} ms "
          f"({imu_s / vio_s:.1%} of the back end's time)")
    if GROUND_TRUTH.is_file():
        truth = np.loadtxt(GROUND_TRUTH, delimiter=",", comments="#")
        t_gt, p_gt = truth[:, 0].astype(np.int64), truth[:, 1:4]
        online = absolute_trajectory_error([s.t_ns for s in states], [s.T_world_imu[:3, 3] for s in states], t_gt, p_gt)
        t_key, T_key = backend.smoothed_trajectory()
        smoothed = absolute_trajectory_error(t_key, T_key[:, :3, 3], t_gt, p_gt)
        print(f"RMS ATE: online {online.rmse_m:.3f} m, smoothed {smoothed.rmse_m:.3f} m "
              f"(published on the whole sequence: VINS-Mono 0.047 m, ORB-SLAM3 0.043 m)")


if __name__ == "__main__":
    main()
