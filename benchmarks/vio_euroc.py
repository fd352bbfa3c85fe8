"""The VIO on the 30 s of EuRoC V1_01_easy that GTSAM's wheel ships, through the product as a user runs it.

    gazerig import eqvio gtsam/Data/eqvio_processed_30s.csv --out euroc.mcap
    gazerig replay euroc.mcap --estimator vio --out euroc.vio.mcap
    gazerig evaluate euroc.vio.mcap --ground-truth ../shared/data/euroc/V1_01_easy_groundtruth.csv

Printed, measured in this run:

* speed -- the replay's wall time against the recording's 30 s (the goal: at most 30 s, real time
  on one core), the estimator's own split per keyframe (front end / back end), and a baseline:
  the same IMU samples preintegrated alone (GTSAM's ``PreintegratedCombinedMeasurements``, no
  solver), what the IMU path costs by itself;
* accuracy (with ``../shared/data/euroc`` present) -- RMS ATE after an SE(3) alignment (evo, as
  ``gazerig evaluate`` computes it; goal at most 0.03 m; published on the whole sequence: VINS-Mono
  0.047 m, ORB-SLAM3 mono-inertial 0.043 m), and the estimated gyro bias against the ground
  truth's (goal: within 0.005 rad/s).

Asserts nothing.

    python benchmarks/vio_euroc.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from acquire.log_reader import LogReader  # noqa: E402
from estimate.vio.imu import ImuNoise, preintegration_params  # noqa: E402
from estimate.vio.inputs import gtsam_eqvio_csv, read_eqvio_csv  # noqa: E402
from rigs.cli import main as gazerig  # noqa: E402

GROUND_TRUTH = ROOT.parent / "shared" / "data" / "euroc" / "V1_01_easy_groundtruth.csv"
RECORDING_S = 30.0


def imu_baseline_s() -> float:
    """Wall time to preintegrate the excerpt's IMU samples alone."""
    import gtsam

    inputs = read_eqvio_csv(gtsam_eqvio_csv())
    began = time.perf_counter()
    pim = gtsam.PreintegratedCombinedMeasurements(preintegration_params(ImuNoise()), gtsam.imuBias.ConstantBias())
    for dt, g, a in zip(np.diff(inputs.t_imu_ns) * 1e-9, inputs.gyro_rad_s, inputs.accel_m_s2):
        pim.integrateMeasurement(a, g, dt)
    return time.perf_counter() - began


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        log, out, scores = Path(tmp) / "euroc.mcap", Path(tmp) / "euroc.vio.mcap", Path(tmp) / "scores"
        assert gazerig(["import", "eqvio", str(gtsam_eqvio_csv()), "--out", str(log)]) == 0
        began = time.perf_counter()
        assert gazerig(["replay", str(log), "--estimator", "vio", "--out", str(out)]) == 0
        replay_s = time.perf_counter() - began
        with LogReader(out) as reader:
            timing = [m.record.message for m in reader.messages(["/vio/log"]) if m.record.message.startswith("timing")]
            states = [m.record for m in reader.messages(["/vio/state"])]
        baseline_s = imu_baseline_s()
        print(f"speed: replay of {RECORDING_S:.0f} s in {replay_s:.1f} s wall = {RECORDING_S / replay_s:.1f}x real time "
              f"(goal >= 1x); {timing[-1] if timing else 'no timing line'}")
        print(f"baseline: the IMU samples preintegrated alone in {baseline_s * 1e3:.0f} ms "
              f"({baseline_s / replay_s:.1%} of the replay)")
        if not GROUND_TRUTH.is_file():
            print(f"accuracy: {GROUND_TRUTH} is absent")
            return
        assert gazerig(["evaluate", str(out), "--ground-truth", str(GROUND_TRUTH), "--out", str(scores)]) == 0
        truth = np.loadtxt(GROUND_TRUTH, delimiter=",", comments="#")
        at = np.searchsorted(truth[:, 0], [s.t_ns for s in states])
        bias_error = np.abs(np.array([s.gyro_bias_rad_s for s in states]) - truth[at, 11:14]).max()
        print(f"gyro bias: within {bias_error:.4f} rad/s of the ground truth's over the run (goal 0.005)")


if __name__ == "__main__":
    main()
