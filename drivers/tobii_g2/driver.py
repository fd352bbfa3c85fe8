"""The Tobii Pro Glasses 2 as a gazerig device: REST to check and configure, UDP live data to record.

Opening asks the glasses for their status (so a wrong address fails at once, naming it) and, when
``et_freq_hz`` is set, configures the eye-tracking rate; starting opens the live-data stream with
its keep-alives. Every datagram that arrives is parsed and assembled (:mod:`.assemble`): one
binocular ``GazeSample`` per ``gidx`` (partial ones kept, with their validity), every MEMS packet
as an ``ImuSample``, sync-port, video-timestamp and API events as ``SyncEvent``. Each record
carries the glasses' own microsecond clock, which the session's clock estimator maps onto the
session clock. When the stream goes quiet, samples still waiting for packets are emitted as they
are, so a session's last samples are not lost.

With ``scene_video`` (the default) starting also opens the scene-video stream to the same port:
its MPEG-TS datagrams are demuxed (:mod:`.video`) into one ``CompressedVideo`` (H.264 Annex B)
per frame on stream ``scene``, stamped on the glasses' clock through the data stream's ``pts``
packets (the ``video_pts`` SyncEvents); frames no pair can map yet (before the first one, or
after the glasses' clock jumped) wait for one up to ``scene_hold_s`` and are then stamped from
their host arrival (counted as unmapped).

With ``eye_video`` (off by default: it doubles the video bandwidth) starting also opens the eye
cameras' stream (keep-alive ``live.eyes.unicast``, :data:`~.protocol.LIVE_EYES`), recorded the
same way on stream ``eyes`` through the data stream's ``epts`` packets (the ``eye_video_pts``
SyncEvents). Each video stream is one :class:`VideoPipeline`. All streams are read from the
Device's one reader thread: the data stream blocking, the videos without waiting, so gaze is
never held up by the video.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable

from acquire import messages as m
from acquire.device import Device, Sample, StreamSpec
from acquire.errors import ConfigError
from drivers.tobii_g2 import protocol as p
from drivers.tobii_g2.assemble import LiveAssembler
from drivers.tobii_g2.live import LiveDataClient, LiveStats, LiveVideoClient
from drivers.tobii_g2.rest import GlassesApi
from drivers.tobii_g2.video import TsDemuxer
from drivers.tobii_g2.video_clock import FrameStamper, StampedFrame, VideoClock

_log = logging.getLogger(__name__)

_TOPIC_OF = {m.GazeSample: "gaze", m.ImuSample: "imu", m.SyncEvent: "sync"}
SCENE_FRAME_ID = "scene_cam"
EYES_FRAME_ID = "eye_cams"


class LiveEyesClient(LiveVideoClient):
    """The eye cameras' stream: MPEG-TS (H.264) datagrams like the scene video's, keep-alive ``live.eyes.unicast``."""

    kind = p.LIVE_EYES


class VideoPipeline:
    """One live video stream into ``CompressedVideo`` samples on ``topic``: its client (opened by
    :meth:`open`), the MPEG-TS demuxer, the video clock fed by the data stream's ``sync_kind``
    SyncEvents (``label_key=<ticks>``) and the frame stamper holding frames up to ``hold_s``."""

    def __init__(self, name: str, client_type: type[LiveVideoClient], topic: str, frame_id: str, *,
                 sync_kind: str, label_key: str, hold_s: float) -> None:
        self.name, self.client_type, self.topic, self.frame_id = name, client_type, topic, frame_id
        self.sync_kind, self.label_key, self.hold_s = sync_kind, label_key, hold_s
        self.client: LiveVideoClient | None = None
        self.reset()

    def reset(self) -> None:
        """A fresh demuxer, clock and stamper: a new stream starts with no continuity to check."""
        self.demuxer = TsDemuxer()
        self.clock = VideoClock(sync_kind=self.sync_kind, label_key=self.label_key)
        self.stamper = FrameStamper(self.clock, hold_s=self.hold_s)

    def open(self, address: str, port: int, now_ns: Callable[[], int]) -> None:
        self.reset()
        self.client = self.client_type(address, port, now_ns=now_ns)

    def close(self) -> bool:
        """Close the client; True when it was open."""
        if self.client is None:
            return False
        self.client.close()
        self.client = None
        return True

    def read(self, records: list, now_ns: Callable[[], int]) -> list[Sample]:
        """The frames that can be stamped now: the data records' pairs and host times go into the
        video clock first, then whatever video datagrams are queued (no waiting)."""
        for t_host_ns, record in records:
            self.clock.observe(record, t_host_ns)
        frames: list[StampedFrame] = []
        for t_host_ns, datagram in self.client.receive(0.0):
            for unit in self.demuxer.feed(datagram, t_host_ns):
                frames.extend(self.stamper.push(unit))
        frames.extend(self.stamper.poll(now_ns()))
        return [Sample(self.topic, f.ts_device_ns, f.t_host_ns,
                       m.CompressedVideo(f.t_host_ns, f.ts_device_ns, self.frame_id, "h264", f.data))
                for f in frames]

    @property
    def stats(self) -> dict[str, Any]:
        demux, stamper = self.demuxer.stats, self.stamper.stats
        return {"frames": stamper.frames_mapped + stamper.frames_unmapped, "lost_ts_packets": demux.lost_packets,
                "unmapped_frames": stamper.frames_unmapped, "pts_pairs": self.clock.pairs,
                "clock_jumps": self.clock.host.jumps,
                "held": self.stamper.held, "demux": demux.as_dict(), "stamper": stamper.as_dict()}

    def warn(self, address: str) -> None:
        """Log what went wrong with this stream, if anything did."""
        video = self.stats
        if video["lost_ts_packets"] or video["unmapped_frames"] or video["held"] or not self.demuxer.stats.clean:
            _log.warning("glasses %s %s: %d frames, %d TS packets lost, %d frames stamped from host arrival "
                         "(no %s pair), %d never stamped; %s", address, self.name, video["frames"],
                         video["lost_ts_packets"], video["unmapped_frames"], self.label_key, video["held"],
                         video["demux"])


@dataclass
class TobiiGlasses2Settings:
    address: str = "192.168.71.50"  # the glasses' own Wi-Fi address; IPv6 link-local as fe80::...%eth0
    rest_port: int = p.REST_PORT
    live_port: int = p.LIVE_PORT
    et_freq_hz: int = 0  # 0: leave the glasses' setting; 50 or 100 sets it on open
    timeout_s: float = 2.0  # every REST call
    scene_video: bool = True  # also record the scene camera (H.264) on stream "scene"
    scene_hold_s: float = 1.0  # how long frames (scene or eye) wait for a pts/epts pair before host-arrival stamps
    eye_video: bool = False  # also record the eye cameras (H.264) on stream "eyes"; doubles the video bandwidth

    def __post_init__(self) -> None:
        if self.et_freq_hz and self.et_freq_hz not in p.ET_FREQUENCIES_HZ:
            raise ConfigError(f"et_freq_hz: 0 (keep) or one of {p.ET_FREQUENCIES_HZ}, got {self.et_freq_hz!r}")
        if not self.address:
            raise ConfigError("address: the glasses' IP address (192.168.71.50 on their own Wi-Fi)")
        for name in ("rest_port", "live_port"):
            if not 0 < getattr(self, name) < 65536:
                raise ConfigError(f"{name}: a port in 1..65535, got {getattr(self, name)!r}")
        if not 0 <= self.scene_hold_s <= 10:
            raise ConfigError(f"scene_hold_s: seconds in 0..10 (1 is plenty: pts packets come every 0.64 s), "
                              f"got {self.scene_hold_s!r}")


class TobiiGlasses2(Device):
    """Gaze (50/100 Hz), the glasses' IMU, sync/video-timestamp events, the scene and (optionally) eye video."""

    Settings = TobiiGlasses2Settings

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._api = GlassesApi(self.settings.address, self.settings.rest_port, self.settings.timeout_s)
        self._live: LiveDataClient | None = None
        self._link_stats = LiveStats()
        hold_s = self.settings.scene_hold_s
        self._scene = VideoPipeline("scene video", LiveVideoClient, "scene", SCENE_FRAME_ID,
                                    sync_kind="video_pts", label_key="pts", hold_s=hold_s)
        self._eyes = VideoPipeline("eye video", LiveEyesClient, "eyes", EYES_FRAME_ID,
                                   sync_kind="eye_video_pts", label_key="epts", hold_s=hold_s)
        self._videos = [v for v, on in ((self._scene, self.settings.scene_video),
                                        (self._eyes, self.settings.eye_video)) if on]
        self._assembler = LiveAssembler()
        self._status: dict[str, Any] = {}
        self._et_freq_hz = self.settings.et_freq_hz or 50
        self._scene_fps = 25

    @property
    def stats(self):
        """What the assembler counted: packets per kind, samples complete and partial, gaps, bad packets."""
        return self._assembler.stats

    @property
    def link_stats(self) -> LiveStats:
        """The live-data socket since the last start: datagrams received, ``kernel_drops`` (datagrams
        this host's OS dropped with the receive buffer full), errors survived, the buffer granted."""
        return self._link_stats

    @property
    def video_stats(self) -> dict[str, Any]:
        """The scene video since the last start: ``frames`` out, ``lost_ts_packets``, ``unmapped_frames``
        (stamped from host arrival), ``pts_pairs`` seen, device ``clock_jumps`` seen in the data
        records, ``held`` frames waiting for a pair, and every count of the demuxer (``demux``) and
        the stamper (``stamper``), :mod:`.video`. With ``eye_video`` the same counts of the eye
        video under ``eyes`` (its ``pts_pairs`` counting epts packets)."""
        stats = self._scene.stats
        if self.settings.eye_video:
            stats["eyes"] = self._eyes.stats
        return stats

    def streams(self) -> list[StreamSpec]:
        streams = [StreamSpec("gaze", m.GazeSample, float(self._et_freq_hz), "binocular gaze, one per gidx"),
                   StreamSpec("imu", m.ImuSample, 200.0, "accelerometer and gyroscope packets (~100 Hz each)"),
                   StreamSpec("sync", m.SyncEvent, None, "sync port, video timestamps, API events")]
        if self.settings.scene_video:
            streams.append(StreamSpec("scene", m.CompressedVideo, float(self._scene_fps),
                                      "scene camera, H.264 Annex B, one access unit per message"))
        if self.settings.eye_video:
            streams.append(StreamSpec("eyes", m.CompressedVideo, None,
                                      "eye cameras side by side, H.264 Annex B, one access unit per message"))
        return streams

    def info(self) -> dict[str, Any]:
        return {"model": "Tobii Pro Glasses 2", "address": self.settings.address,
                "et_freq_hz": self._et_freq_hz, "scene_video": self.settings.scene_video,
                "eye_video": self.settings.eye_video,
                "scene_fps": self._scene_fps, "status": self._status}

    def _do_open(self) -> None:
        self._status = self._api.system_status()
        if self.settings.et_freq_hz:
            self._api.set_system_conf(sys_et_freq=self.settings.et_freq_hz)
        conf = self._api.system_conf()
        self._et_freq_hz = int(conf.get("sys_et_freq", self._et_freq_hz))
        self._scene_fps = int(conf.get("sys_sc_fps", self._scene_fps))

    def _do_start(self) -> None:
        where, port, now_ns = self.settings.address, self.settings.live_port, self.clock.now_ns
        self._live = LiveDataClient(where, port, now_ns=now_ns)
        self._link_stats = self._live.stats
        try:
            for video in self._videos:
                video.open(where, port, now_ns)
        except BaseException:
            for video in self._videos:
                video.close()
            self._live.close()
            self._live = None
            raise

    def _do_read(self, timeout_s: float) -> list[Sample]:
        batch = self._live.receive(timeout_s)
        records = []
        for t_host_ns, datagram in batch:
            records.extend((t_host_ns, r) for r in self._assembler.feed(datagram, t_host_ns))
        if not batch and self._assembler.pending:
            # the stream went quiet: what waits for packets will not get them
            now = self.clock.now_ns()
            records.extend((now, r) for r in self._assembler.flush())
        samples = [Sample(_TOPIC_OF[type(r)], r.ts_device_ns, t_host_ns, r) for t_host_ns, r in records]
        for video in self._videos:
            if video.client is not None:
                samples.extend(video.read(records, self.clock.now_ns))
        return samples

    def _do_stop(self) -> None:
        if self._live is not None:
            self._live.close()
            self._live = None
        for video in self._videos:
            if video.close():
                video.warn(self.settings.address)
        if self._link_stats.kernel_drops:
            _log.warning("glasses %s: this host's OS dropped %d live-data datagrams with the socket's %d KiB "
                         "receive buffer full (a busy or stalled reader)", self.settings.address,
                         self._link_stats.kernel_drops, self._link_stats.receive_buffer_bytes >> 10)
        stats = self._assembler.stats
        if stats.gidx_gaps or stats.bad_total or stats.samples_partial:
            _log.warning("glasses %s: %d samples lost (gidx gaps), %d partial, %d bad packets %s",
                         self.settings.address, stats.gidx_gaps, stats.samples_partial, stats.bad_total,
                         dict(stats.bad_packets))
