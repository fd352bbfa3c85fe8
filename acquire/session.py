"""The session: run a rig's devices, map their clocks, write one crash-safe MCAP log.

Threads: one reader per device (it reads, stamps, maps the clock and encodes), one writer (it
owns the ``LogWriter`` and the live view), and the caller's thread, which waits and may draw a
status table. Readers hand encoded messages to the writer through one bounded queue; when the
queue (or its byte budget) is full a reader drops the message and counts the drop on its topic, so
a slow disk never blocks a device.

A device that raises is reported on ``/status/<device>``, closed and re-opened with exponential
back-off while the others keep recording; when it comes back its status message carries the gap.
A full disk stops the session with a clear error and a file readable up to its last chunk.

Topics: ``/<device>/<stream>`` for data, ``/clock/<device>`` for the clock mapping (once a second
and at the end), ``/status/<device>`` for state changes, ``/log`` for session log lines.
"""

from __future__ import annotations

import platform
import queue
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from acquire import __version__
from acquire.clock import ClockEstimator
from acquire.device import ClockExchange, Device, HostClock, Lifecycle
from acquire.encoding import all_codecs, codec_for_record
from acquire.errors import DeviceError, GazerigError, LogError
from acquire.log_reader import LogMessage
from acquire.log_writer import LogWriter
from acquire.messages import ClockMappingRecord, DeviceState, DeviceStatus, LogLevel, LogLine

CLOCK_LOG_INTERVAL_NS = 1_000_000_000
OPEN_WAIT_S = 10.0  # how long devices that opened wait for the others before they start anyway


@dataclass(frozen=True)
class RetryPolicy:
    """Back-off for re-opening a failed device: first wait, doubling, capped; None = forever."""

    first_s: float = 0.5
    max_s: float = 5.0
    max_attempts: int | None = None


@dataclass
class TopicCounters:
    topic: str
    device: str
    count: int = 0
    bytes: int = 0
    drops: int = 0
    first_ns: int = 0
    last_ns: int = 0
    window: deque = field(default_factory=lambda: deque(maxlen=512))  # recent arrival times

    def rate_hz(self) -> float:
        if len(self.window) < 2:
            return 0.0
        span = self.window[-1] - self.window[0]
        return (len(self.window) - 1) / (span / 1e9) if span > 0 else 0.0


@dataclass
class DeviceCounters:
    name: str
    state: DeviceState = DeviceState.OPENING
    message: str = ""
    failures: int = 0
    last_error: str = ""
    samples: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)
    clock_offset_ns: int | None = None
    clock_drift_ppm: float | None = None
    clock_uncertainty_ns: float | None = None


@dataclass
class SessionReport:
    """What a session recorded: ``messages`` counts those in chunks that reached the file."""

    path: Path
    duration_s: float
    messages: int
    bytes: int
    drops: int
    topics: dict[str, TopicCounters]
    devices: dict[str, DeviceCounters]
    latency_p50_ms: float
    latency_p99_ms: float
    latency_p99_ms_by_topic: dict[str, float] = field(default_factory=dict)
    error: GazerigError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass
class _Item:
    topic: str
    codec: Any
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    from_estimators: bool = False  # a live estimator's output: it has already been handed on to the later ones


_STOP = object()
_STOP_ESTIMATORS = object()  # through the writer's queue, so the estimators get every message before it
#: Messages the live estimators may lag behind the writer before the newest are dropped for them (only
#: for them: the log keeps every message).
ESTIMATOR_BACKLOG = 20_000


class Session:
    """Record ``devices`` into ``out``; ``run`` blocks until the duration, ``stop()`` or an error."""

    def __init__(
        self,
        devices: list[Device],
        out: str | Path,
        *,
        metadata: dict[str, dict[str, Any]] | None = None,
        attachments: list[tuple[str, str, bytes]] = (),
        compression: str = "zstd",
        chunk_size: int = 2 * 1024 * 1024,
        flush_interval_s: float = 1.0,
        queue_items: int = 20_000,
        queue_bytes: int = 256 * 1024 * 1024,
        retry: RetryPolicy = RetryPolicy(),
        live: Any = None,
        estimators: list[Any] = (),
        clock: HostClock | None = None,
        overwrite: bool = False,
        writer_factory: Callable[..., LogWriter] = LogWriter,
    ) -> None:
        names = [d.name for d in devices]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise GazerigError(f"two devices are named {', '.join(duplicates)}; give each device its own name")
        if not devices:
            raise GazerigError("a session needs at least one device")
        self.devices = devices
        self.path = Path(out)
        self.clock = clock or HostClock()
        for device in devices:
            device.clock = self.clock
        self.retry = retry
        self.live = live
        self.estimators = list(estimators)  # acquire.replay.Estimator objects, fed live on their own thread
        self._estimator_queue: queue.Queue | None = None
        self._estimator_thread: threading.Thread | None = None
        self.estimator_drops = 0  # messages the live estimators missed (they fell too far behind)
        self._metadata = metadata or {}
        self._attachments = list(attachments)
        self._writer = writer_factory(self.path, compression=compression, chunk_size=chunk_size,
                                      flush_interval_s=flush_interval_s, now_ns=self.clock.now_ns,
                                      overwrite=overwrite)
        self._queue: queue.Queue = queue.Queue(maxsize=queue_items)
        self._queue_bytes_max = queue_bytes
        self._queued_bytes = 0
        self._queued_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.topics: dict[str, TopicCounters] = {}
        self.device_counters = {d.name: DeviceCounters(d.name) for d in devices}
        self._estimators = {d.name: ClockEstimator(wrap_period_ns=d.clock_wrap_period_ns) for d in devices}
        self._opened = {d.name: threading.Event() for d in devices}
        self._sequences: dict[str, int] = {}
        self.error: GazerigError | None = None
        self.started_ns = 0
        self.stopped_ns = 0

    # --- control -----------------------------------------------------------------------------

    def run(self, duration_s: float | None = None, *, on_tick: Callable[["Session"], None] | None = None,
            tick_s: float = 0.5) -> SessionReport:
        self.start()
        try:
            self._wait_for_first_open()  # the duration counts from when the devices stream, not while they open
            self._wait_for_opens()
            deadline = None if duration_s is None else time.monotonic() + duration_s
            while not self._stop.is_set():
                wait = tick_s if deadline is None else max(0.0, min(tick_s, deadline - time.monotonic()))
                self._stop.wait(wait)
                if on_tick is not None:
                    on_tick(self)
                if deadline is not None and time.monotonic() >= deadline:
                    break
        except KeyboardInterrupt:
            pass  # Ctrl-C ends the session like stop(): the file is finished below
        except BaseException:
            self.finish()
            raise
        return self.finish()

    def start(self) -> None:
        all_codecs()  # build the encoders now, not while the first samples wait on them
        self._start_estimators()
        self.started_ns = self.clock.now_ns()
        self._write_session_metadata()
        if self.estimators:  # on their own thread: a slow estimator must not hold up the disk
            self._estimator_queue = queue.Queue(maxsize=ESTIMATOR_BACKLOG)
            self._estimator_thread = threading.Thread(target=self._estimator_loop, name="gazerig-estimators",
                                                      daemon=True)
            self._estimator_thread.start()
        writer = threading.Thread(target=self._writer_loop, name="gazerig-writer", daemon=True)
        writer.start()
        self._writer_thread = writer
        for device in self.devices:
            thread = threading.Thread(target=self._device_loop, args=(device,), name=f"gazerig-{device.name}",
                                      daemon=True)
            thread.start()
            self._threads.append(thread)
        self._log(LogLevel.INFO, f"session started: {len(self.devices)} devices -> {self.path}")

    @property
    def writer(self) -> LogWriter:
        """The session's log writer (its counters and latency figures)."""
        return self._writer

    def latency_ms(self, percentile: float = 99.0) -> dict[str, float]:
        """Arrival-to-disk latency per topic, recent messages (for the status view)."""
        return self._writer.latency_ms(percentile)

    def stop(self) -> None:
        """Ask every thread to finish; safe from a signal handler."""
        self._stop.set()

    def _start_estimators(self) -> None:
        """Each live estimator's start, before anything is recorded: one refusing its options or the rig's
        calibrations ends the session there, and the log it would have begun is not left behind empty."""
        attachments = {name: data for name, _, data in self._attachments}
        try:
            for estimator in self.estimators:
                estimator.start(self._metadata, attachments)
        except BaseException:
            self._writer.close()
            self.path.unlink(missing_ok=True)
            raise

    def finish(self) -> SessionReport:
        """Stop the devices, drain the queue, write the summary; returns what was recorded."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=10.0)
        self.stopped_ns = self.clock.now_ns()
        for device in self.devices:
            self._log_clock(device.name, self.stopped_ns)
        self._log(LogLevel.INFO, "session stopped")
        if self._estimator_thread is not None:  # let the estimators catch up; their outputs reach the writer
            self._queue.put(_STOP_ESTIMATORS)
            self._estimator_thread.join(timeout=120.0)
            if self._estimator_thread.is_alive():
                self._log(LogLevel.ERROR, "the live estimators did not catch up within 120 s of the stop; the log "
                          "closes without their last outputs (replay the log to get them all)", name="estimators")
        self._queue.put(_STOP)  # the writer never dies (see _writer_loop), so this cannot block for long
        self._writer_thread.join()
        estimators = list(self.estimators)
        for k, estimator in enumerate(estimators):  # the writer thread is done: outputs are written directly
            if estimator not in self.estimators:
                continue
            try:
                outputs = estimator.finish()
            except Exception as exc:
                now = self.clock.now_ns()
                outputs = [("/log", LogLine(now, LogLevel.ERROR, f"estimator {estimator.name} failed to finish: "
                                                                 f"{type(exc).__name__}: {exc}", "estimators"))]
            # handed on to the ones after it, as replay does: what it held back still reaches them
            self._hand_on(outputs, estimators[k + 1:], self._write_output)
        if self.error is None:
            try:
                self._writer.add_metadata("session_end", self._end_metadata())
            except LogError as exc:
                self.error = exc
        try:
            self._writer.close()
        except LogError as exc:
            self.error = self.error or exc
        if self.live is not None:
            self.live.close()
        lat = np.asarray(self._writer.latencies_ns, dtype=np.float64) / 1e6
        return SessionReport(
            path=self.path, duration_s=(self.stopped_ns - self.started_ns) / 1e9,
            messages=self._writer.messages_on_disk, bytes=self._writer.bytes_in,
            drops=sum(t.drops for t in self.topics.values()), topics=self.topics, devices=self.device_counters,
            latency_p50_ms=float(np.percentile(lat, 50)) if lat.size else 0.0,
            latency_p99_ms=float(np.percentile(lat, 99)) if lat.size else 0.0,
            latency_p99_ms_by_topic=self._writer.latency_ms(99.0), error=self.error,
        )

    # --- device threads ----------------------------------------------------------------------

    def _device_loop(self, device: Device) -> None:
        counters = self.device_counters[device.name]
        backoff = self.retry.first_s
        attempts = 0
        gap_start: int | None = None
        next_clock_log = 0
        first_error = self._open_with_the_others(device)
        while not self._stop.is_set():
            try:
                if first_error is not None:
                    error, first_error = first_error, None
                    raise error
                if device.state is not Lifecycle.RUNNING:
                    if device.state is Lifecycle.CLOSED:
                        self._status(device.name, DeviceState.RECONNECTING)
                    device.start()
                    now = self.clock.now_ns()
                    self._status(device.name, DeviceState.RUNNING, gap=(gap_start, now) if gap_start else None)
                    if gap_start is not None:
                        counters.gaps.append((gap_start, now))
                    gap_start, backoff, attempts = None, self.retry.first_s, 0
                self._take(device, device.read(0.1))
            except Exception as exc:  # a driver bug must not kill the thread silently either
                message = str(exc) if isinstance(exc, DeviceError) else (
                    f"device {device.name!r} failed while recording: {type(exc).__name__}: {exc}")
                counters.failures += 1
                counters.last_error = message
                gap_start = gap_start or self.clock.now_ns()
                attempts += 1
                self._status(device.name, DeviceState.FAILED, message)
                self._log(LogLevel.ERROR, message, name=device.name)
                _close_quietly(device)
                if self.retry.max_attempts is not None and attempts > self.retry.max_attempts:
                    self._log(LogLevel.ERROR, f"giving up on {device.name} after {attempts - 1} retries",
                              name=device.name)
                    return
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.retry.max_s)
                continue
            now = self.clock.now_ns()
            if now >= next_clock_log:
                self._log_clock(device.name, now)
                next_clock_log = now + CLOCK_LOG_INTERVAL_NS
        _close_quietly(device)
        self._status(device.name, DeviceState.STOPPED)

    def _wait_for_first_open(self) -> None:
        """Until one device has tried to open (however long a simulated world takes to generate).

        Without it a ``--duration`` shorter than every device's open would end the session before
        any device streamed: an empty file. Ctrl-C and :meth:`stop` still end the wait.
        """
        while not self._stop.is_set() and not any(e.is_set() for e in self._opened.values()):
            self._stop.wait(0.05)

    def _wait_for_opens(self) -> None:
        deadline = time.monotonic() + OPEN_WAIT_S
        for event in self._opened.values():
            if not event.wait(max(0.0, deadline - time.monotonic())) or self._stop.is_set():
                return

    def _open_with_the_others(self, device: Device) -> Exception | None:
        """Open ``device``, then wait (a bounded time) until every device has tried to open.

        Devices start streaming together, so one device's slow start-up (USB enumeration, a
        network connect, loading a model) does not stall the first seconds of the others.
        Returns the error if this device failed to open; the caller retries it as any failure.
        """
        self._status(device.name, DeviceState.OPENING)
        error = None
        try:
            device.open()
        except Exception as exc:
            error = exc
        finally:
            self._opened[device.name].set()
        self._wait_for_opens()
        return error

    def _take(self, device: Device, samples: list) -> None:
        counters = self.device_counters[device.name]
        for sample in samples:
            if isinstance(sample, ClockExchange):
                self._estimators[device.name].add_exchange(sample.t_host_send_ns, sample.ts_device_ns,
                                                           sample.t_host_recv_ns)
            else:
                self._ingest(device.name, sample)
                counters.samples += 1

    def _ingest(self, device_name: str, sample) -> None:
        topic = f"/{device_name}/{sample.topic}"
        if sample.ts_device_ns is not None:
            estimator = self._estimators[device_name]
            estimator.add(sample.ts_device_ns, sample.t_host_ns)
            t_session = estimator.to_host_ns(sample.ts_device_ns)
        else:
            t_session = sample.t_host_ns
        sample.record.t_ns = t_session
        sequence = sample.sequence
        if sequence is None:
            sequence = self._sequences.get(topic, 0) + 1
            self._sequences[topic] = sequence
        self._enqueue(topic, sample.record, t_session, sample.t_host_ns, sequence, device_name)

    def _enqueue(self, topic: str, record: Any, log_time_ns: int, publish_time_ns: int, sequence: int,
                 device_name: str = "", from_estimators: bool = False) -> None:
        counters = self.topics.get(topic)
        if counters is None:
            counters = self.topics.setdefault(topic, TopicCounters(topic, device_name))
        codec = codec_for_record(record)
        data = codec.encode(record)
        with self._queued_lock:
            over_budget = self._queued_bytes + len(data) > self._queue_bytes_max
            if not over_budget:
                self._queued_bytes += len(data)
        if over_budget:
            counters.drops += 1
            return
        try:
            self._queue.put_nowait(_Item(topic, codec, data, log_time_ns, publish_time_ns, sequence, from_estimators))
        except queue.Full:
            with self._queued_lock:
                self._queued_bytes -= len(data)
            counters.drops += 1
            return
        counters.count += 1
        counters.bytes += len(data)
        counters.first_ns = counters.first_ns or publish_time_ns
        counters.last_ns = publish_time_ns
        counters.window.append(publish_time_ns)

    def _status(self, device_name: str, state: DeviceState, message: str = "",
                gap: tuple[int, int] | None = None) -> None:
        counters = self.device_counters[device_name]
        counters.state, counters.message = state, message
        now = self.clock.now_ns()
        status = DeviceStatus(now, device_name, state, message, counters.samples, *(gap or (0, 0)))
        self._enqueue(f"/status/{device_name}", status, now, now, 0, device_name)

    def _log_clock(self, device_name: str, now: int) -> None:
        estimator = self._estimators[device_name]
        if not estimator.ready:
            return
        mapping = estimator.mapping()
        counters = self.device_counters[device_name]
        counters.clock_offset_ns = mapping.offset_ns
        counters.clock_drift_ppm = mapping.drift_ppm
        counters.clock_uncertainty_ns = mapping.uncertainty_ns
        record = ClockMappingRecord(now, device_name, mapping.device_ref_ns, mapping.host_ref_ns, mapping.drift_ppm,
                                    mapping.uncertainty_ns, mapping.n_pairs, mapping.resets,
                                    mapping.wrap_period_ns or 0)
        self._enqueue(f"/clock/{device_name}", record, now, now, 0, device_name)

    def _log(self, level: LogLevel, message: str, name: str = "session") -> None:
        now = self.clock.now_ns()
        self._enqueue("/log", LogLine(now, level, message, name), now, now, 0)

    # --- writer thread -----------------------------------------------------------------------

    def _writer_loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                self._flush_if_due()
                continue
            if item is _STOP:
                return
            if item is _STOP_ESTIMATORS:
                self._estimator_queue.put(_STOP)  # after every message handed to them
                continue
            with self._queued_lock:
                self._queued_bytes -= len(item.data)
            if self.error is not None:
                continue  # the disk is full: drain so the readers never block
            try:
                self._writer.write_encoded(item.topic, item.codec, item.data, log_time_ns=item.log_time_ns,
                                           publish_time_ns=item.publish_time_ns, sequence=item.sequence)
            except LogError as exc:
                self._fail(exc)
                continue
            except Exception as exc:  # never let the writer thread die: the readers would block
                self._fail(LogError(f"writing {item.topic} failed: {type(exc).__name__}: {exc}"))
                continue
            if self.live is not None:
                try:
                    self.live.log(item.topic, item.codec, item.data, item.log_time_ns)
                except Exception as exc:
                    self._log(LogLevel.ERROR, f"live view stopped: {type(exc).__name__}: {exc}", name="live")
                    self.live = None
            if (self.estimators and not item.from_estimators
                    and any(e.wants(item.topic, item.codec.schema_name) for e in self.estimators)):
                self._hand_to_estimators(item)

    def _hand_to_estimators(self, item: _Item) -> None:
        try:
            self._estimator_queue.put_nowait(item)
        except queue.Full:
            self.estimator_drops += 1
            if self.estimator_drops == 1:
                self._log(LogLevel.WARNING, f"the live estimators fell {ESTIMATOR_BACKLOG} messages behind; they "
                          f"miss messages from now on (all are in the log: replay it for the full estimate)",
                          name="estimators")

    def _estimator_loop(self) -> None:
        while (item := self._estimator_queue.get()) is not _STOP:
            self._feed_estimators(item)

    def _feed_estimators(self, item: _Item) -> None:
        """Run the live estimators on one recorded message, as replay would (:meth:`_run_estimators`)."""
        if not any(e.wants(item.topic, item.codec.schema_name) for e in self.estimators):
            return
        msg = LogMessage(item.topic, item.log_time_ns, item.publish_time_ns, item.sequence, 0,
                         item.codec.schema_name, item.data, item.codec.decode(item.data))
        # (decode cannot fail here: the bytes were encoded by the same codec a moment ago)
        self._run_estimators(msg, list(self.estimators), self._enqueue_output)

    def _run_estimators(self, msg: LogMessage, estimators: list, emit: Callable[[str, Any], None]) -> None:
        """Each of ``estimators`` that wants ``msg`` processes it; its outputs are emitted and handed on to the
        ones after it, as replay does. A broken estimator is dropped and said; the recording goes on."""
        for k, estimator in enumerate(estimators):
            if estimator not in self.estimators or not estimator.wants(msg.topic, msg.schema_name):
                continue
            try:
                outputs = estimator.process(msg)
            except Exception as exc:
                self.estimators.remove(estimator)
                name = estimator.name or type(estimator).__name__
                emit("/log", LogLine(self.clock.now_ns(), LogLevel.ERROR, f"estimator {name} failed on {msg.topic} "
                                     f"and was stopped: {type(exc).__name__}: {exc}", "estimators"))
                continue
            self._hand_on(outputs, estimators[k + 1:], emit)

    def _hand_on(self, outputs, later: list, emit: Callable[[str, Any], None]) -> None:
        for topic, record in outputs:
            emit(topic, record)
            if later:
                t_ns = int(getattr(record, "t_ns", 0))
                schema = codec_for_record(record).schema_name
                self._run_estimators(LogMessage(topic, t_ns, t_ns, 0, 0, schema, b"", record), later, emit)

    def _enqueue_output(self, topic: str, record: Any) -> None:
        now = self.clock.now_ns()
        self._enqueue(topic, record, int(getattr(record, "t_ns", now)), now, 0, "estimators", from_estimators=True)

    def _write_output(self, topic: str, record: Any) -> None:
        self._write_outputs([(topic, record)])

    def _write_outputs(self, outputs) -> None:
        for topic, record in outputs:
            if self.error is not None:
                return
            try:
                self._writer.write(topic, record)
            except LogError as exc:
                self._fail(exc)

    def _flush_if_due(self) -> None:
        if self.error is None:
            try:
                self._writer.maybe_flush()
            except LogError as exc:
                self._fail(exc)

    def _fail(self, exc: LogError) -> None:
        self.error = exc
        self._stop.set()

    # --- metadata ----------------------------------------------------------------------------

    def _write_session_metadata(self) -> None:
        info = {
            "software": f"gazerig {__version__}", "python": sys.version.split()[0],
            "host": socket.gethostname(), "platform": platform.platform(), "clock": self.clock.info(),
            "started_ns": self.started_ns,
            "devices": {d.name: {"driver": type(d).__module__ + ":" + type(d).__name__, **d.info()}
                        for d in self.devices},
        }
        self._writer.add_metadata("session", {**info, **self._metadata.get("session", {})})
        for name, data in self._metadata.items():
            if name != "session":
                self._writer.add_metadata(name, data)
        for name, media_type, data in self._attachments:
            self._writer.add_attachment(name, media_type, data, log_time_ns=self.started_ns)

    def _end_metadata(self) -> dict[str, Any]:
        return {
            "stopped_ns": self.stopped_ns,
            "drops": {t: c.drops for t, c in self.topics.items() if c.drops},
            "device_failures": {n: c.failures for n, c in self.device_counters.items() if c.failures},
            "device_gaps": {n: c.gaps for n, c in self.device_counters.items() if c.gaps},
        }


def _close_quietly(device: Device) -> None:
    try:
        device.close()
    except DeviceError:
        pass  # already reported when it failed; closing a broken device may fail too
