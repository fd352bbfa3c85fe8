"""The sync box twin in a gazerig session, and ``gazerig emulate syncbox``'s start function."""

import pytest

from acquire.device import settings_from_dict
from acquire.errors import ConfigError
from acquire.log_reader import LogReader
from acquire.messages import SyncEvent
from acquire.session import Session
from drivers.syncbox.driver import SyncBox, SyncBoxSettings
from drivers.syncbox.serve import OPTIONS, start
from drivers.syncbox.twin import EmulatedSyncBox, EmulatedSyncBoxSettings


def test_the_twin_records_a_pulse_train_through_the_pty_in_a_session(tmp_path):
    twin = EmulatedSyncBox("sync", EmulatedSyncBoxSettings(period_s=0.05, width_s=0.01, clock_exchange_s=0.1))
    assert [s.topic for s in twin.streams()] == ["ttl", "pulses"]
    assert "pulse train" in twin.info()["emulated"]
    path = tmp_path / "s.mcap"
    ticks = []

    def until_enough(session):  # 20 edges, or 100 ticks (10 s and more) on a loaded machine
        ticks.append(None)
        counters = session.topics.get("/sync/ttl")
        if (counters is not None and counters.count >= 20) or len(ticks) >= 100:
            session.stop()

    report = Session([twin], path).run(None, on_tick=until_enough, tick_s=0.1)
    assert report.error is None
    assert twin._emulator is None  # the emulator and its pty went with the close
    with LogReader(path) as reader:
        events = list(reader.records("/sync/ttl"))
    assert len(events) >= 20 and all(isinstance(e, SyncEvent) for e in events)
    assert [e.sequence for e in events] == list(range(len(events)))
    rising = [e for e in events if e.kind == "rising"]
    # mapped onto the session clock through the T? exchanges: one period apart on it too. The box's
    # own spacing is exact; the online mapping moves as exchanges come in, typically by far less
    # than a millisecond, by a few when a loaded machine delays an exchange's reply
    errors_ms = [abs((b.t_ns - a.t_ns) - 50_000_000) / 1e6 for a, b in zip(rising, rising[1:])]
    assert sorted(errors_ms)[len(errors_ms) // 2] < 0.5 and max(errors_ms) < 5.0, errors_ms


def test_the_twin_refuses_a_sync_device_the_scenario_does_not_have():
    with pytest.raises(ConfigError, match="no sync device 'trigger'.*drop sim_settings.source"):
        EmulatedSyncBox("sync", EmulatedSyncBoxSettings(source="trigger"))
    with pytest.raises(ConfigError, match="pulse train"):
        settings_from_dict(EmulatedSyncBoxSettings, {"period_s": 0.01, "width_s": 0.02}, "sim_settings")


def test_serve_prints_the_pty_and_the_settings_that_record_it():
    served = start(host="0.0.0.0", port=1, scenario="slam3d", seed=0,
                   options={"period_s": "0.02", "width_s": "0.005", "lines": "1,4", "garbage": "0.1",
                            "start_us": "4294000000"})
    try:
        lines = served.endpoints()
        path = served.emulator.path
        assert any(path in line and "serial" in line for line in lines)
        assert any(line.strip() == f"record it: driver syncbox, settings {{port: {path}}}" for line in lines)
        assert "the slam3d scenario has no sync device" in lines[0]
        box = SyncBox("sync", SyncBoxSettings(port=path, missed_replies_max=10))
        with box:
            box.start()
            got = []
            for _ in range(300):
                got += [s for s in box.read(0.05) if getattr(s, "topic", "") == "ttl"]
                if len(got) >= 20:
                    break
        assert len(got) >= 20 and {s.record.source for s in got} == {"in1", "in4"}
        assert served.emulator.engine.stats.garbage_injected > 0 and box.stats.bad_lines > 0
    finally:
        served.stop()


@pytest.mark.parametrize("kwargs, match", [({"recording": "x.bin"}, "drop --recording"),
                                           ({"options": {"bogus": "1"}}, "no option bogus"),
                                           ({"options": {"garbage": "lots"}}, "option garbage: a number"),
                                           ({"options": {"lines": "a"}}, "option lines"),
                                           ({"options": {"garbage": "2"}}, "garbage_rate")])
def test_serve_refuses_what_it_cannot_do_in_one_line(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        start(host="127.0.0.1", port=None, seed=0, **kwargs)


def test_serve_options_are_unique():
    assert len(OPTIONS) == len(set(OPTIONS))
