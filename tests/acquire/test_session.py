"""The session engine: synchronised recording, failures and reconnection, drops, a full disk."""

import time

import numpy as np
import pytest

from acquire.device import ClockExchange, Device, Sample, StreamSpec
from acquire.errors import ConfigError, DiskFullError
from acquire.log_reader import LogReader
from acquire.log_stats import summarize
from acquire.log_writer import LogWriter
from acquire.messages import DeviceState, ImuSample, LogLevel, LogLine
from acquire.session import RetryPolicy, Session
from acquire.sim_device import SimulatedImu, SimulatedImuSettings, gyro_at

FAST_RETRY = RetryPolicy(first_s=0.05, max_s=0.2)


def _imu(name, **settings):
    return SimulatedImu(name, SimulatedImuSettings(**settings))


def test_records_known_signal_with_mapped_clock(tmp_path):
    path = tmp_path / "s.mcap"
    settings = dict(rate_hz=200.0, clock_offset_s=3.2, clock_drift_ppm=100.0)
    imu = _imu("imu0", **settings)
    report = Session([imu], path).run(1.5)
    assert report.ok and report.drops == 0
    with LogReader(path) as r:
        msgs = list(r.messages("/imu0/imu"))
        assert r.index.complete
    # 200 Hz for 1.5 s, give or take the start-up of the thread
    assert 0.85 * 300 <= len(msgs) <= 301
    seqs = [x.sequence for x in msgs]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "no sample lost or repeated"
    expected = SimulatedImuSettings(**settings)
    for x in msgs:
        assert x.record.gyro_rad_s == pytest.approx(gyro_at(expected, x.sequence))
        assert x.log_time_ns == x.record.t_ns, "the message time field equals the MCAP log time"
    # the device clock ran 3.2 s ahead and 100 ppm fast; mapped through the session's clock
    # estimate, each sample lands on the host time it was taken (the simulation knows it), within
    # the scheduling delay floor; arrivals never precede it
    true_ns = np.array([imu._origin_ns + x.sequence * 5_000_000 for x in msgs])
    mapped_error_ms = (np.array([x.log_time_ns for x in msgs]) - true_ns) / 1e6
    arrival_lag_ms = (np.array([x.publish_time_ns for x in msgs]) - true_ns) / 1e6
    assert np.all(arrival_lag_ms >= 0)
    settled = np.abs(mapped_error_ms[100:])  # after 0.5 s, once the online fit has a slope
    figures = (np.percentile(settled, [50, 99, 100]), np.percentile(arrival_lag_ms, [50, 99, 100]))
    assert np.percentile(settled, 99) < 1.0, figures
    assert np.max(settled) < 3.0, figures  # one preempted read early in a fit bin, at worst
    offsets = [x.record.ts_device_ns - x.log_time_ns for x in msgs]
    assert np.median(offsets) < -1e18, "device time stays the device's own (not epoch) time"


def test_clock_and_status_topics_and_metadata(tmp_path):
    path = tmp_path / "s.mcap"
    Session([_imu("imu0", clock_drift_ppm=1000.0)], path, metadata={"session": {"operator": "ada"}},
            attachments=[("rig/x.yaml", "application/yaml", b"rig: x")]).run(2.2)
    summary = summarize(path)
    topics = {t.topic: t for t in summary.topics}
    assert topics["/clock/imu0"].count >= 2
    (clock,) = summary.clocks
    # a device clock 1000 ppm fast maps to the session clock with drift 1/(1 + 1e-3) - 1; over 2 s
    # a scheduling delay of 0.1 ms moves the line's slope by 50 ppm, hence the tolerance
    assert clock.device == "imu0" and clock.drift_ppm == pytest.approx(-999.0, abs=100.0)
    assert summary.metadata["session"]["operator"] == "ada"
    assert "imu0" in summary.metadata["session"]["devices"]
    assert summary.attachments == [("rig/x.yaml", "application/yaml", 6)]
    with LogReader(path) as r:
        states = [s.state for s in r.records("/status/imu0")]
    assert states[:2] == [DeviceState.OPENING, DeviceState.RUNNING] and states[-1] is DeviceState.STOPPED


def test_a_failing_device_is_retried_and_the_others_keep_recording(tmp_path):
    path = tmp_path / "s.mcap"
    healthy = _imu("good", rate_hz=100.0)
    flaky = _imu("flaky", rate_hz=100.0, fail_at_s=0.5, fail_for_s=0.4)
    report = Session([healthy, flaky], path, retry=FAST_RETRY).run(2.0)
    assert report.ok
    assert report.devices["flaky"].failures >= 1 and report.devices["flaky"].gaps
    summary = summarize(path)
    topics = {t.topic: t for t in summary.topics}
    assert topics["/good/imu"].count >= 170 and not topics["/good/imu"].gaps
    flaky_topic = topics["/flaky/imu"]
    assert flaky_topic.count < topics["/good/imu"].count - 30
    (gap,) = flaky_topic.gaps
    assert (gap[1] - gap[0]) / 1e9 >= 0.35, "the outage shows as a gap in the topic"
    (events,) = [d for d in summary.devices if d.device == "flaky"]
    assert events.failures >= 1 and events.gaps, "the gap is in the log's status records"
    start, end = events.gaps[0]
    assert start <= gap[0] + 50_000_000 and end >= gap[1] - 200_000_000


class _Bursty(Device):
    """Delivers 5000 samples at once for its first 5 reads (more than a tiny queue holds), then one."""

    def streams(self):
        return [StreamSpec("imu", ImuSample, 1000.0)]

    def _do_read(self, timeout_s):
        time.sleep(0.05)
        now = self.clock.now_ns()
        self._n = getattr(self, "_n", 0)
        self._reads = getattr(self, "_reads", 0) + 1
        out = []
        for _ in range(5000 if self._reads <= 5 else 1):
            self._n += 1
            out.append(Sample("imu", None, now, ImuSample(now, 0, "imu", (0.0, 0.0, 0.0), (0.0, 0.0, 9.8)), self._n))
        return out


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    path = tmp_path / "s.mcap"
    report = Session([_Bursty("burst")], path, queue_items=100).run(2.0)
    assert report.drops > 0
    summary = summarize(path)
    (topic,) = [t for t in summary.topics if t.topic == "/burst/imu"]
    # the last samples got through, so every drop sits between two logged sequence numbers
    assert topic.dropped == report.topics["/burst/imu"].drops, "each drop shows as a missing sequence number"
    assert topic.count == report.topics["/burst/imu"].count


def test_a_full_disk_stops_the_session_with_a_clear_error(tmp_path, full_disk):
    path = tmp_path / "s.mcap"

    def writer_on_a_small_disk(path, **options):
        options.pop("overwrite")
        return LogWriter(full_disk(path, 60_000), fsync=False, **options)

    report = Session([_imu("imu0", rate_hz=500.0)], path, writer_factory=writer_on_a_small_disk,
                     flush_interval_s=0.1).run(30.0)
    assert isinstance(report.error, DiskFullError) and "disk full" in str(report.error)
    assert report.duration_s < 10.0, "the session stopped when the disk filled"
    with LogReader(path) as r:
        seqs = [x.sequence for x in r.messages("/imu0/imu")]
    assert len(seqs) > 10 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_duplicate_device_names_are_refused(tmp_path):
    with pytest.raises(Exception, match="imu0"):
        Session([_imu("imu0"), _imu("imu0")], tmp_path / "x.mcap")


def test_estimators_run_live_inside_a_session(tmp_path):
    from estimate.transforms import PoseToTf
    from drivers.synthetic import SyntheticDevice, SyntheticSettings

    tracker = SyntheticDevice("ot", SyntheticSettings(streams=[{"topic": "head", "kind": "pose", "rate_hz": 100.0}]))
    path = tmp_path / "s.mcap"
    Session([tracker], path, estimators=[PoseToTf()]).run(1.0)
    with LogReader(path) as r:
        poses = list(r.records("/ot/head"))
        tfs = list(r.records("/tf"))
    assert len(poses) > 50 and len(tfs) == len(poses)
    assert [t.translation_m for t in tfs] == [p.position_m for p in poses]


class _SlowLink(Device):
    """Samples that arrive 20 ms after the device stamped them, plus echo exchanges.

    A constant one-way delay is invisible to one-way pairs; the exchanges (10 ms each way)
    reveal the clock, so mapped times land on the true sampling times.
    """

    OFFSET_NS = 5_000_000_000

    def streams(self):
        return [StreamSpec("imu", ImuSample, 100.0)]

    def _do_read(self, timeout_s):
        time.sleep(0.01)
        now = self.clock.now_ns()
        t_true = now - 20_000_000
        ts_device = t_true - self.OFFSET_NS
        self.true_times = getattr(self, "true_times", {})
        self.true_times[ts_device] = t_true
        imu = ImuSample(t_true, ts_device, "imu", (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
        exchange = ClockExchange(now - 20_000_000, now - 10_000_000 - self.OFFSET_NS, now)
        return [Sample("imu", ts_device, now, imu), exchange]


def test_two_way_exchanges_correct_a_constant_one_way_delay(tmp_path):
    device = _SlowLink("link")
    path = tmp_path / "s.mcap"
    Session([device], path).run(1.5)
    with LogReader(path) as r:
        samples = list(r.records("/link/imu"))
    errors_ms = [(s.t_ns - device.true_times[s.ts_device_ns]) / 1e6 for s in samples[20:]]
    # the exchanges are exact here, so only the scheduling jitter of the sleeps remains
    assert len(errors_ms) > 50 and max(abs(e) for e in errors_ms) < 1.0


class _Buggy(Device):
    """A driver with a bug: its third read hands over a float device stamp (ClockError downstream)."""

    def streams(self):
        return [StreamSpec("imu", ImuSample, 100.0)]

    def _do_read(self, timeout_s):
        time.sleep(0.01)
        self._reads = getattr(self, "_reads", 0) + 1
        now = self.clock.now_ns()
        stamp = 1.5 if self._reads == 3 else self._reads * 10_000_000
        return [Sample("imu", stamp, now, ImuSample(now, 0, "imu", (0.0, 0.0, 0.0), (0.0, 0.0, 9.8)))]


def test_a_driver_bug_is_a_device_failure_not_a_silent_dead_thread(tmp_path):
    path = tmp_path / "s.mcap"
    report = Session([_Buggy("buggy"), _imu("imu0", rate_hz=100.0)], path, retry=FAST_RETRY).run(1.0)
    assert report.ok and report.devices["buggy"].failures == 1
    with LogReader(path) as r:
        failed = [s for s in r.records("/status/buggy") if s.state is DeviceState.FAILED]
        lines = [line.message for line in r.records("/log")]
        assert len(list(r.messages("/buggy/imu"))) > 20, "it was re-opened and kept recording"
    assert "ClockError" in failed[0].message and any("ClockError" in line for line in lines)


class _Exploding:
    """An estimator that fails on its 5th message."""

    name = "exploding"
    topics = ("*",)
    schemas = None

    def __init__(self):
        self.seen = 0

    def wants(self, topic, schema_name):
        return topic == "/imu0/imu"

    def start(self, metadata, attachments):
        pass

    def process(self, msg):
        self.seen += 1
        if self.seen == 5:
            raise RuntimeError("estimator bug")
        return []

    def finish(self):
        return []


def test_a_failing_live_estimator_is_dropped_and_the_session_goes_on(tmp_path):
    path = tmp_path / "s.mcap"
    estimator = _Exploding()
    report = Session([_imu("imu0", rate_hz=200.0)], path, estimators=[estimator]).run(1.0)
    assert report.ok and estimator.seen == 5
    with LogReader(path) as r:
        assert len(list(r.messages("/imu0/imu"))) > 150
        assert any("estimator bug" in line.message for line in r.records("/log"))


class _Refusing(_Exploding):
    def start(self, metadata, attachments):
        raise ConfigError("this estimator needs a calibration the session does not carry")


def test_a_live_estimator_refusing_to_start_ends_the_session_before_anything_is_recorded(tmp_path):
    path = tmp_path / "s.mcap"
    device = _imu("imu0", rate_hz=200.0)
    with pytest.raises(ConfigError, match="does not carry"):
        Session([device], path, estimators=[_Refusing()]).run(1.0)
    assert not path.exists()  # no empty log left behind to mistake for a recording


class _WrappingImu(SimulatedImu):
    """A device whose 5 s timestamp counter wraps 0.5 s into the session."""

    clock_wrap_period_ns = 5_000_000_000

    def _do_read(self, timeout_s):
        samples = super()._do_read(timeout_s)
        for s in samples:
            s.ts_device_ns %= self.clock_wrap_period_ns
            s.record.ts_device_ns = s.ts_device_ns
        return samples


def test_a_wrapping_device_clock_maps_smoothly_across_the_wrap(tmp_path):
    device = _WrappingImu("wrap", SimulatedImuSettings(rate_hz=200.0, clock_offset_s=4.5, clock_drift_ppm=0.0))
    path = tmp_path / "s.mcap"
    Session([device], path).run(1.5)
    with LogReader(path) as r:
        msgs = list(r.messages("/wrap/imu"))
        (clock,) = [c for c in r.records("/clock/wrap")][-1:]
    stamps = [m.record.ts_device_ns for m in msgs]
    assert any(b < a for a, b in zip(stamps, stamps[1:])), "the counter wrapped during the test"
    steps_ms = np.diff([m.log_time_ns for m in msgs]) / 1e6
    # no 5 s jump at the wrap; a few ms of play is the clock estimate tightening under load
    assert np.median(steps_ms) == pytest.approx(5.0, abs=0.1)
    assert np.all(np.abs(steps_ms - 5.0) < 3.0), "session times step 5 ms straight across the wrap"
    assert clock.wrap_period_ns == 5_000_000_000


class _SlowToOpen(SimulatedImu):
    """An IMU whose open takes longer than the session waits for the others (a world being generated)."""

    def _do_open(self) -> None:
        time.sleep(0.6)
        super()._do_open()


def test_the_duration_counts_from_the_first_open_however_slow(tmp_path, monkeypatch):
    import acquire.session as session_module

    monkeypatch.setattr(session_module, "OPEN_WAIT_S", 0.1)
    path = tmp_path / "slow.mcap"
    report = Session([_SlowToOpen("imu0", SimulatedImuSettings(rate_hz=200.0))], path).run(0.5)
    assert report.ok
    with LogReader(path) as r:
        samples = list(r.messages("/imu0/imu"))
    assert samples, "recorded after the slow open, not an empty file"
    span_s = (samples[-1].log_time_ns - samples[0].log_time_ns) / 1e9
    assert span_s > 0.3, "the 0.5 s ran after the open, not during it"


class _Slow:
    """Takes 5 ms a message (slower than a 200 Hz IMU gives them) and echoes each as a log line."""

    name = "slow"

    def __init__(self):
        self.seen = 0

    def wants(self, topic, schema_name):
        return topic == "/imu0/imu"

    def start(self, metadata, attachments):
        pass

    def process(self, msg):
        time.sleep(0.005)
        self.seen += 1
        return [("/slow/echo", LogLine(msg.log_time_ns, LogLevel.INFO, f"{self.seen}", "slow"))]

    def finish(self):
        return []


def test_a_slow_live_estimator_catches_up_at_the_stop_on_its_own_thread(tmp_path):
    path = tmp_path / "s.mcap"
    estimator = _Slow()
    report = Session([_imu("imu0", rate_hz=400.0)], path, estimators=[estimator]).run(0.5)
    assert report.ok
    with LogReader(path) as r:
        samples = list(r.messages("/imu0/imu"))
        echoes = list(r.records("/slow/echo"))
    assert estimator.seen == len(samples) == len(echoes)  # nothing the estimator lagged behind on was lost
    assert [e.t_ns for e in echoes] == [m.log_time_ns for m in samples]


class _HoldingBack(_Slow):
    """Answers each IMU sample only at the next one, and the last at its finish."""

    def __init__(self):
        super().__init__()
        self.held = None

    def process(self, msg):
        out, self.held = self.held, LogLine(msg.log_time_ns, LogLevel.INFO, "held", "holding")
        return [("/held/echo", out)] if out is not None else []

    def finish(self):
        return [("/held/echo", self.held)] if self.held is not None else []


class _Counting(_Slow):
    def wants(self, topic, schema_name):
        return topic == "/held/echo"

    def process(self, msg):
        self.seen += 1
        return []


def test_what_a_live_estimator_gives_at_its_finish_reaches_the_estimators_after_it(tmp_path):
    path = tmp_path / "s.mcap"
    holding, counting = _HoldingBack(), _Counting()
    assert Session([_imu("imu0", rate_hz=200.0)], path, estimators=[holding, counting]).run(0.5).ok
    with LogReader(path) as r:
        samples, echoes = list(r.messages("/imu0/imu")), list(r.records("/held/echo"))
    assert len(echoes) == len(samples) == counting.seen  # the last, given at the finish, was counted too


def test_estimators_too_far_behind_miss_messages_but_the_log_keeps_them(tmp_path, monkeypatch):
    import acquire.session as session_module

    monkeypatch.setattr(session_module, "ESTIMATOR_BACKLOG", 5)
    path = tmp_path / "s.mcap"
    estimator = _Slow()
    session = Session([_imu("imu0", rate_hz=400.0)], path, estimators=[estimator])
    assert session.run(0.5).ok
    with LogReader(path) as r:
        samples = list(r.messages("/imu0/imu"))
        lines = [line.message for line in r.records("/log")]
    assert session.estimator_drops > 0 and estimator.seen + session.estimator_drops == len(samples)
    assert any("fell 5 messages behind" in line for line in lines)
