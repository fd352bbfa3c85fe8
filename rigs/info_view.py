"""Terminal renderings of log summaries, recovery reports, rigs and attached devices (rich)."""

from __future__ import annotations

import datetime as dt
import sys

from rich.console import Console
from rich.table import Table

from acquire.log_stats import LogSummary
from acquire.recover import RecoveryReport


def _console() -> Console:
    # Piped into a file or another program, rich would wrap at 80 columns and clip topic names.
    return Console(highlight=False, width=None if sys.stdout.isatty() else 160)


def _when(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    return dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def print_summary(s: LogSummary) -> None:
    con = _console()
    state = "complete" if s.complete else "[yellow]not closed properly[/] (readable; 'gazerig recover' rebuilds its index)"
    con.print(f"[bold]{s.path}[/]  {s.size_bytes / 1e6:.1f} MB, {state}")
    con.print(f"  {s.messages} messages over {s.duration_s:.3f} s, {_when(s.start_ns)} -> {_when(s.end_ns)}")
    if s.library:
        con.print(f"  written by {s.library}")
    topics = Table(title="topics", title_justify="left")
    for col in ("topic", "schema", "count", "rate Hz", "MB", "gaps", "longest gap s", "dropped seq"):
        topics.add_column(col, justify="left" if col in ("topic", "schema") else "right")
    for t in s.topics:
        longest = max((b - a for a, b in t.gaps), default=0) / 1e9
        topics.add_row(t.topic, t.schema, str(t.count), f"{t.rate_hz:.1f}", f"{t.bytes / 1e6:.2f}",
                       str(len(t.gaps)), f"{longest:.3f}" if t.gaps else "-",
                       f"[red]{t.dropped}[/]" if t.dropped else "0")
    con.print(topics)
    if s.clocks:
        clocks = Table(title="clock mapping per device (device -> session)", title_justify="left")
        for col in ("device", "offset s", "drift ppm", "uncertainty ms", "pairs", "resets"):
            clocks.add_column(col, justify="left" if col == "device" else "right")
        for c in s.clocks:
            clocks.add_row(c.device, f"{c.offset_s:.6f}", f"{c.drift_ppm:+.2f}", f"{c.uncertainty_ms:.3f}",
                           str(c.n_pairs), str(c.resets))
        con.print(clocks)
    for d in s.devices:
        if d.failures or d.gaps:
            spans = ", ".join(f"{(b - a) / 1e9:.2f} s at {_when(a)}" for a, b in d.gaps)
            con.print(f"[yellow]device {d.device}: {d.failures} failures[/]" + (f"; gaps: {spans}" if spans else ""))
    for name, data in s.metadata.items():
        con.print(f"[bold]metadata {name}[/]")
        for key, value in data.items():
            con.print(f"  {key}: {value if len(value) < 160 else value[:157] + '...'}")
    for name, media_type, size in s.attachments:
        con.print(f"attachment {name} ({media_type}, {size} bytes)")
    for d in s.damage:
        if d["kind"] != "no_summary":
            con.print(f"[red]damage[/] {d['kind']} at byte {d['offset']}: {d['detail']}")


def print_recovery(r: RecoveryReport) -> None:
    con = _console()
    con.print(f"recovered {r.messages_recovered} messages into {r.target} "
              f"({_when(r.first_ns)} -> {_when(r.last_ns)}): [bold]{r.outcome.name.lower()}[/]")
    for d in r.lost:
        lost = "unknown number of" if d.messages_lost is None else str(d.messages_lost)
        span = "" if d.start_ns is None else f", {_when(d.start_ns)} -> {_when(d.end_ns)}"
        con.print(f"  lost: {d.kind} at byte {d.offset} ({d.length} bytes, {lost} messages{span}): {d.detail}")
    if any(d.kind == "truncated" for d in r.lost):
        con.print("  messages after the last complete chunk were never written (at most the last flush interval)")


def print_rig(summary: dict) -> None:
    con = _console()
    con.print(f"[bold]{summary['rig']}[/]  ({summary['file']})")
    if summary["paper"]:
        con.print(f"  {summary['paper']}")
    con.print(f"  {summary['description'].strip()}")
    table = Table(title="devices", title_justify="left")
    for col in ("device", "driver", "hardware", "real driver"):
        table.add_column(col)
    for name, d in summary["devices"].items():
        table.add_row(name, d["driver"], d["description"], "yes" if d["real_driver"] else "simulated only")
    con.print(table)
    con.print(f"frames: {', '.join(summary['frames'])}")
    con.print(f"static transforms: {', '.join(summary['transforms']) or 'none'}")
    for name, c in summary["calibrations"].items():
        made_by = f"; made by gazerig calibrate {c['procedure']} LOG --rig RIG" if c.get("procedure") else ""
        con.print(f"calibration {name}: {c['path']} ({'present' if c['present'] else 'not yet made'}{made_by})")


def print_discovery(found) -> None:
    con = _console()
    table = Table(title="USB", title_justify="left")
    for col in ("id", "bus:addr", "device", "driver", "serial"):
        table.add_column(col)
    for d in found.usb:
        table.add_row(f"{d.vendor_id:04x}:{d.product_id:04x}", f"{d.bus}:{d.address}", d.description,
                      d.driver or "-", d.serial or "-")
    con.print(table if found.usb else "USB: nothing a gazerig driver fits")
    ports = Table(title="serial ports", title_justify="left")
    for col in ("port", "id", "device", "driver"):
        ports.add_column(col)
    for p in found.serial:
        ident = f"{p.vendor_id:04x}:{p.product_id:04x}" if p.vendor_id is not None else "-"
        ports.add_row(p.device, ident, p.description, p.driver or "-")
    con.print(ports if found.serial else "serial: no port a gazerig driver fits")
    for n in found.network:
        state = {True: "reachable", False: "unreachable", None: "not probed"}[n.reachable]
        con.print(f"network {n.host}:{n.port} {state} {n.service or ''} {n.detail}")
    for note in found.notes:
        con.print(f"[yellow]note:[/] {note}")
