"""``gazerig import eqvio``: data sets that are not a device's own recording, as gazerig logs.

(A device's own recordings have their importers beside their drivers' commands, e.g.
``gazerig import tobii-g2`` in :mod:`rigs.tobii_cli`, which defines the ``import`` group.)
"""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.command(name="eqvio")
@click.argument("csv_file", metavar="CSV", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="gazerig log to write.")
@click.option("--device", default="slam", show_default=True,
              help="Device name: the topics are /DEVICE/imu, ... (slam: what the vio estimator reads by default).")
@click.option("--force", is_flag=True, help="Overwrite --out if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def import_eqvio_command(csv_file, out, device, force, as_json) -> None:
    """An eqvio processed CSV (IMU + feature tracks, e.g. gtsam/Data/eqvio_processed_30s.csv from the
    gtsam wheel: EuRoC V1_01_easy's first 30 s) into one log that gazerig replay --estimator vio reads
    as it is (the camera-IMU calibration travels in the log)."""
    from estimate.vio.eqvio_import import import_eqvio

    report = import_eqvio(csv_file, out, device=device, overwrite=force)
    if as_json:
        click.echo(json.dumps(report.as_dict(), indent=2))
        return
    span_s = (report.end_ns - report.start_ns) * 1e-9
    click.echo(f"wrote {report.out_log}: {span_s:.1f} s, " + ", ".join(f"{topic} {n}" for topic, n in
                                                                       report.messages.items())
               + f" ({report.features} feature observations)")
    click.echo(f"  next: gazerig replay {report.out_log} --estimator vio --out {report.out_log.with_suffix('')}"
               f".vio.mcap")
