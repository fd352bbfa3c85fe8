"""A Kinect v1 / PrimeSense (Carmine, Asus Xtion) depth camera through OpenNI2, as a gazerig device.

What it records: ``depth`` -- :class:`~acquire.messages.Image` ``16UC1``, the sensor's depth along
the optical axis with ``depth_scale_m`` 1e-3 (``ONI_PIXEL_FORMAT_DEPTH_1_MM``) or 1e-4
(``DEPTH_100_UM``), 0 where there is no measurement; ``color`` -- ``rgb8`` (``RGB888``); and on
``calibration`` one :class:`~acquire.messages.CameraCalibration` per camera frame, emitted first
after every start. The colour camera's frame is ``frame_id`` (default: the device's name); the
depth image is in ``<frame_id>_depth``, or in the colour camera's frame when ``registration``
maps depth onto colour (``IMAGE_REGISTRATION_DEPTH_TO_COLOR``), as ROS ``openni2_camera`` names them.

Intrinsics, per camera, from the first of: the rig's ``depth_intrinsics`` / ``color_intrinsics``
(``[fx, fy, cx, cy]``, pixels at the stream's resolution); the stream's field of view
(``get_horizontal_fov`` / ``get_vertical_fov``); the Kinect v1 defaults
(:mod:`drivers.openni.intrinsics`, with the source of the numbers). :attr:`OpenNICamera.intrinsics_source`
says which was used.

Time: ``ts_device_ns`` is the frame's OpenNI timestamp (``OniFrame.timestamp``, microseconds) times
1000, ``sequence`` its ``frameIndex``. The PS1080 driver already unwraps the sensor's 32-bit tick
counter into that 64-bit value (OpenNI2 ``Source/Drivers/PS1080/Sensor/XnDataProcessor.cpp``,
``CreateTimestampFromDevice``: ``nWrapPoint = XN_MAX_UINT32 + 1``), so the stamps never wrap here
(``clock_wrap_period_ns`` None).

``uri`` picks the device: ``""`` the first attached one, ``"Dummy"`` OpenNI2's built-in dummy
driver (``libDummyDevice.so``, shipped in Debian's ``libopenni2-0``: 320 x 240 at 30 fps depth and
colour, with no field of view, registration, mirroring or mode changes), a device URI from
``Device.enumerate_uris()``, or the path of an ``.oni`` recording (OpenNI2's OniFile driver). The
last is untested: a recording written by OpenNI2's ``Recorder`` from the Dummy device opens (its
sensors and frame count are right) but Debian's 2.2.0.33 player thread then spins without
delivering a frame, so no recording could be made here to test playback with.

How it fails, always as :class:`~acquire.errors.DeviceError` naming the device and what to do: the
Python bindings missing (``pip install 'openni==2.3.0'``); ``libOpenNI2.so`` missing from
``library_dir`` (``apt-get install libopenni2-0 libopenni2-dev``); no device attached (with what a
Microsoft Kinect v1 needs on Linux: Debian's OpenNI2 drivers are PrimeSense's PS1080 and PSLink, a
Kinect v1 needs libfreenect's OpenNI2 driver, ``libFreenectDriver.so``, in the drivers folder, which
Debian's ``libfreenect`` packages do not ship); a video mode the sensor does not have (the message
lists those it has); registration, mirroring or depth-colour sync asked of a device that has none.
"""

from __future__ import annotations

import atexit
import os
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from acquire.device import Device, Sample, StreamSpec
from acquire.errors import ConfigError, DeviceError
from acquire.messages import CameraCalibration, Image, PixelEncoding
from drivers.openni.intrinsics import intrinsics_from_fov, kinect_v1_default_intrinsics, pinhole_calibration

DEFAULT_LIBRARY_DIR = "/usr/lib/x86_64-linux-gnu"  # Debian's multiarch libdir: libOpenNI2.so, OpenNI2/Drivers/
APT_PACKAGES = "libopenni2-0 libopenni2-dev"
PIP_PACKAGE = "openni==2.3.0"
DEPTH_STREAM, COLOR_STREAM, CALIBRATION_STREAM = "depth", "color", "calibration"

_MODE_RE = re.compile(r"^\s*(\d+)\s*x\s*(\d+)\s*@\s*(\d+)\s*$")
_DEPTH_FORMATS = {"1mm": ("PIXEL_FORMAT_DEPTH_1_MM", 1e-3), "100um": ("PIXEL_FORMAT_DEPTH_100_UM", 1e-4)}
_FORMAT_NAMES = {"ONI_PIXEL_FORMAT_DEPTH_1_MM": "1mm", "ONI_PIXEL_FORMAT_DEPTH_100_UM": "100um",
                 "ONI_PIXEL_FORMAT_RGB888": "rgb888", "ONI_PIXEL_FORMAT_YUV422": "yuv422",
                 "ONI_PIXEL_FORMAT_YUYV": "yuyv", "ONI_PIXEL_FORMAT_GRAY8": "gray8",
                 "ONI_PIXEL_FORMAT_GRAY16": "gray16", "ONI_PIXEL_FORMAT_JPEG": "jpeg",
                 "ONI_PIXEL_FORMAT_SHIFT_9_2": "shift_9_2", "ONI_PIXEL_FORMAT_SHIFT_9_3": "shift_9_3"}
_INIT_LOCK = threading.Lock()  # openni2.initialize changes the working directory while it loads
# OpenNI2's Dummy driver stops a stream by clearing a flag its frame thread reads once per 33 ms frame,
# never joining the thread (Source/Drivers/DummyDevice/DummyDevice.cpp, OzStream::stop); destroying
# the stream at once lets that thread write into freed memory (a segfault, often only at exit).
# After stopping a Dummy stream the driver waits this long (fifteen frame periods: a loaded machine
# may keep that thread from running for a while) before the stream may be destroyed or restarted.
DUMMY_STREAM_STOP_S = 0.5
# That thread's handle outlives it: oniShutdown, and an oniDeviceOpen of the Dummy later in the process, probe it
# (pthread_kill(tid, 0)) and crash (SIGSEGV) once glibc has unmapped the dead thread's stack, which a recording's
# own thread churn brings about (seen with `gazerig record`; the driver's tests, on one thread, reopen it safely).
# So a process that opened the Dummy leaves OpenNI2 up at exit (the bindings' atexit hook would shut it down:
# openni2.unload), and tests that record the Dummy do it in a subprocess each time.
DUMMY_URIS = ("dummy", "oz", "pingpong")  # the Dummy driver's URIs


def parse_mode(text: str, where: str) -> tuple[int, int, int] | None:
    """``"640x480@30"`` -> ``(640, 480, 30)``; ``""`` -> None (keep the sensor's mode)."""
    if not text:
        return None
    match = _MODE_RE.match(text)
    if not match or min(int(g) for g in match.groups()) <= 0:
        raise ConfigError(f"{where}: a video mode 'WIDTHxHEIGHT@FPS' such as '640x480@30', or '' for the "
                          f"sensor's own, got {text!r}")
    w, h, fps = (int(g) for g in match.groups())
    return w, h, fps


def _check_intrinsics(values: list[float], where: str) -> None:
    if values and (len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0):
        raise ConfigError(f"{where}: [fx, fy, cx, cy] in pixels (fx, fy > 0), or [] for the stream's own, got {values!r}")


@dataclass
class OpenNISettings:
    uri: str = ""  # "": the first attached device; "Dummy": OpenNI2's dummy driver; a device URI; an .oni path
    library_dir: str = DEFAULT_LIBRARY_DIR  # the folder holding libOpenNI2.so (and OpenNI2/Drivers/)
    depth: bool = True
    color: bool = True
    depth_mode: str = ""  # "640x480@30"; "": the sensor's current mode
    depth_format: str = "1mm"  # "1mm" (depth_scale_m 1e-3) or "100um" (1e-4)
    color_mode: str = ""
    registration: bool = False  # map depth onto the colour camera (IMAGE_REGISTRATION_DEPTH_TO_COLOR)
    mirroring: bool = False  # OpenNI mirrors by default on some devices; gazerig wants the camera's own view
    sync: bool = False  # depth-colour frame sync (Device.set_depth_color_sync_enabled)
    frame_id: str = ""  # the colour camera's frame; "": the device's name
    depth_intrinsics: list[float] = field(default_factory=list)  # [fx, fy, cx, cy]; []: from the stream
    color_intrinsics: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not (self.depth or self.color):
            raise ConfigError("depth and color are both off: enable at least one stream")
        parse_mode(self.depth_mode, "depth_mode")
        parse_mode(self.color_mode, "color_mode")
        if self.depth_format not in _DEPTH_FORMATS:
            raise ConfigError(f"depth_format: one of {', '.join(_DEPTH_FORMATS)}, got {self.depth_format!r}")
        _check_intrinsics(self.depth_intrinsics, "depth_intrinsics")
        _check_intrinsics(self.color_intrinsics, "color_intrinsics")
        if not self.library_dir:
            raise ConfigError(f"library_dir: the folder holding libOpenNI2.so, e.g. {DEFAULT_LIBRARY_DIR}")


def load_openni2(library_dir: str = DEFAULT_LIBRARY_DIR):
    """The ``openni.openni2`` module, initialised on ``library_dir`` (once per process).

    OpenNI2 loads its drivers from ``OpenNI2/Drivers`` beside the library (``/etc/openni2/OpenNI.ini``,
    ``Repository``). Once initialised, later calls return the loaded library whatever folder they name.
    """
    try:
        from openni import openni2
    except ImportError as exc:
        raise DeviceError(f"the OpenNI2 Python bindings are not installed ({exc}); install them with "
                          f"pip install '{PIP_PACKAGE}'") from None
    with _INIT_LOCK:
        if openni2.is_initialized():
            return openni2
        library = os.path.join(library_dir, "libOpenNI2.so")
        if not os.path.isfile(library):
            raise DeviceError(f"libOpenNI2.so is not in {library_dir}; install OpenNI2 with "
                              f"apt-get install {APT_PACKAGES} (Debian/Ubuntu), or set library_dir to the folder "
                              f"that holds it")
        try:
            openni2.initialize(library_dir)
        except Exception as exc:
            raise DeviceError(f"OpenNI2 in {library_dir} failed to initialise: {exc}; reinstall it with "
                              f"apt-get install --reinstall {APT_PACKAGES}") from None
    return openni2


def mode_text(mode) -> str:
    """``"320x240@30 1mm"`` for an ``OniVideoMode``."""
    fmt = getattr(mode.pixelFormat, "name", None) or str(mode.pixelFormat)
    fmt = _FORMAT_NAMES.get(fmt.split(".")[-1], fmt)
    return f"{mode.resolutionX}x{mode.resolutionY}@{mode.fps} {fmt}"


@dataclass
class _Camera:
    """One OpenNI stream this device reads, and what it turns its frames into."""

    topic: str
    stream: Any
    frame_id: str
    width: int
    height: int
    encoding: PixelEncoding
    depth_scale_m: float = 0.0
    calibration: CameraCalibration | None = None


class OpenNICamera(Device):
    """A depth (+ colour) camera through OpenNI2 (see the module docstring).

    ``transport`` may inject the ``openni2`` module (or a stand-in with its API); by default it is
    imported and initialised on ``settings.library_dir``.
    """

    Settings = OpenNISettings
    clock_wrap_period_ns = None  # PS1080 unwraps the 32-bit counter; OniFrame.timestamp is uint64 us

    def __init__(self, name: str, settings: Any = None, **kwargs) -> None:
        super().__init__(name, settings, **kwargs)
        self._sdk: Any = None
        self._device: Any = None
        self._cameras: list[_Camera] = []
        self._calibrations_due = False
        self.device_info: dict[str, Any] = {}
        self.intrinsics_source: dict[str, str] = {}
        self.frames_dropped = 0  # frames whose buffer was not the size their video mode says

    # --- what the device declares -------------------------------------------------------------

    def streams(self) -> list[StreamSpec]:
        s = self.settings
        fps = {c.topic: float(c.stream.get_video_mode().fps) for c in self._cameras} if self._cameras else {}
        out = []
        if s.depth:
            out.append(StreamSpec(DEPTH_STREAM, Image, fps.get(DEPTH_STREAM), "depth along the optical axis, 16UC1"))
        if s.color:
            out.append(StreamSpec(COLOR_STREAM, Image, fps.get(COLOR_STREAM), "colour camera, rgb8"))
        out.append(StreamSpec(CALIBRATION_STREAM, CameraCalibration, None, "pinhole intrinsics per camera, at start"))
        return out

    def info(self) -> dict[str, Any]:
        return {**self.device_info, "intrinsics": dict(self.intrinsics_source),
                "registration": self.settings.registration, "mirroring": self.settings.mirroring}

    @property
    def calibrations(self) -> list[CameraCalibration]:
        """The calibration of each camera frame (one per frame id), after ``open``."""
        seen: dict[str, CameraCalibration] = {}
        for cam in self._cameras:
            seen.setdefault(cam.frame_id, cam.calibration)
        return list(seen.values())

    # --- lifecycle ----------------------------------------------------------------------------

    def _do_open(self) -> None:
        s = self.settings
        sdk = self.transport if self.transport is not None else load_openni2(s.library_dir)
        self._sdk = sdk
        try:
            self._device = self._open_device(sdk)
            info = self._device.get_device_info()
            self.device_info = {"uri": _text(info.uri), "vendor": _text(info.vendor), "model": _text(info.name),
                                "usb_vendor_id": int(info.usbVendorId), "usb_product_id": int(info.usbProductId),
                                "openni_version": str(sdk.get_version())}
            if self.transport is None and self._is_dummy():
                atexit.unregister(sdk.unload)  # the Dummy's frame thread outlives it: see DUMMY_URIS
            frame = s.frame_id or self.name
            if s.color:
                self._cameras.append(self._open_stream(COLOR_STREAM, frame))
            if s.depth:
                self._cameras.append(self._open_stream(DEPTH_STREAM, frame if s.registration else f"{frame}_depth"))
            self._set_registration()
            if s.sync:
                try:
                    self._device.set_depth_color_sync_enabled(True)
                except Exception as exc:
                    raise DeviceError(f"device {self.name!r} ({self.device_info['uri']}) cannot sync depth and colour "
                                      f"frames ({exc}); set sync: false") from None
        except BaseException:
            self._release()
            raise

    def _do_start(self) -> None:
        for cam in self._cameras:
            cam.stream.start()
        self._calibrations_due = True

    def _do_read(self, timeout_s: float) -> list[Sample]:
        out: list[Sample] = []
        if self._calibrations_due:
            self._calibrations_due = False
            t_host = self.clock.now_ns()
            for cal in self.calibrations:
                out.append(Sample(CALIBRATION_STREAM, None, t_host, CameraCalibration(
                    t_host, cal.frame_id, cal.width, cal.height, cal.distortion_model, cal.D, cal.K, cal.R, cal.P)))
            return out
        streams = [c.stream for c in self._cameras]
        by_stream = {id(c.stream): c for c in self._cameras}
        ready = self._sdk.wait_for_any_stream(streams, timeout=max(float(timeout_s), 0.0))
        # read what is ready now, at most one frame per stream and round, so one stream cannot starve the other
        for _ in range(len(streams)):
            if ready is None:
                break
            sample = self._read_frame(by_stream[id(ready)])
            if sample is not None:
                out.append(sample)
            ready = self._sdk.wait_for_any_stream(streams, timeout=0.0)
        return out

    def _do_stop(self) -> None:
        for cam in self._cameras:
            cam.stream.stop()
        if self._is_dummy():
            time.sleep(DUMMY_STREAM_STOP_S)

    def _do_close(self) -> None:
        self._release()

    # --- helpers ------------------------------------------------------------------------------

    def _open_device(self, sdk):
        uri = self.settings.uri
        if not uri:
            uris = sdk.Device.enumerate_uris()
            if not uris:
                raise DeviceError(
                    f"device {self.name!r}: no OpenNI2 device is attached. Plug the camera in (lsusb should list it; "
                    f"non-root users need the udev rules of libopenni2-0), or set uri: Dummy for OpenNI2's test "
                    f"device or uri: <file.oni> for a recording. Drivers are loaded from "
                    f"{os.path.join(self.settings.library_dir, 'OpenNI2', 'Drivers')}: Debian's are PrimeSense's "
                    f"(PS1080: Carmine, Asus Xtion; PSLink); a Microsoft Kinect v1 also needs libfreenect's OpenNI2 "
                    f"driver (libFreenectDriver.so, built from libfreenect with BUILD_OPENNI2_DRIVER) there")
            uri = _text(uris[0])
        if os.sep in uri or uri.endswith(".oni"):
            if not os.path.isfile(uri):
                raise DeviceError(f"device {self.name!r}: no OpenNI recording at {uri}; give the path of an .oni file")
        try:
            return sdk.Device(uri.encode())
        except Exception as exc:
            try:
                attached = ", ".join(_text(u) for u in sdk.Device.enumerate_uris()) or "none"
            except Exception:
                attached = "unknown"
            raise DeviceError(f"device {self.name!r}: OpenNI2 cannot open {uri!r} ({_oni_error(exc)}); attached "
                              f"devices: {attached}; 'Dummy' is OpenNI2's test device") from None

    def _open_stream(self, topic: str, frame_id: str) -> _Camera:
        s, sdk = self.settings, self._sdk
        sensor = sdk.SENSOR_DEPTH if topic == DEPTH_STREAM else sdk.SENSOR_COLOR
        info = self._device.get_sensor_info(sensor)
        if info is None:
            raise DeviceError(f"device {self.name!r} ({self.device_info['uri']}) has no {topic} sensor; "
                              f"set {topic}: false")
        if topic == DEPTH_STREAM:
            fmt_name, scale = _DEPTH_FORMATS[s.depth_format]
            wanted_format, encoding, mode_setting = getattr(sdk, fmt_name), PixelEncoding.DEPTH16, "depth_mode"
        else:
            wanted_format, scale, encoding, mode_setting = sdk.PIXEL_FORMAT_RGB888, 0.0, PixelEncoding.RGB8, "color_mode"
        modes = list(info.videoModes)
        stream = self._device.create_stream(sensor)
        try:
            mode = self._choose_mode(topic, stream, modes, wanted_format, parse_mode(getattr(s, mode_setting), mode_setting),
                                     mode_setting)
            self._set_mirroring(topic, stream)
            cam = _Camera(topic, stream, frame_id, int(mode.resolutionX), int(mode.resolutionY), encoding, scale)
            cam.calibration = self._calibration(cam)
        except BaseException:
            stream.close()
            raise
        return cam

    def _choose_mode(self, topic, stream, modes, wanted_format, wanted, setting: str):
        current = stream.get_video_mode()
        have = ", ".join(mode_text(m) for m in modes) or "none"

        def matches(m) -> bool:
            return (int(m.pixelFormat) == int(wanted_format) and
                    (wanted is None or (m.resolutionX, m.resolutionY, m.fps) == wanted))

        if matches(current):
            return current
        candidates = [m for m in modes if matches(m)]
        if not candidates:
            want = f"{wanted[0]}x{wanted[1]}@{wanted[2]}" if wanted else "any resolution"
            fmt = self.settings.depth_format if topic == DEPTH_STREAM else "rgb888"
            raise DeviceError(f"device {self.name!r} ({self.device_info['uri']}): the {topic} sensor has no mode "
                              f"{want} {fmt}; its modes are {have}; set {setting} to one of them")
        mode = candidates[0]
        try:
            stream.set_video_mode(mode)
        except Exception as exc:
            raise DeviceError(f"device {self.name!r}: the {topic} sensor refused mode {mode_text(mode)} "
                              f"({_oni_error(exc)}); its modes are {have}") from None
        return stream.get_video_mode()

    def _set_mirroring(self, topic: str, stream) -> None:
        prop = self._sdk.c_api.ONI_STREAM_PROPERTY_MIRRORING
        if stream.is_property_supported(prop):
            stream.set_mirroring_enabled(self.settings.mirroring)
        elif self.settings.mirroring:
            raise DeviceError(f"device {self.name!r} ({self.device_info['uri']}): the {topic} stream cannot mirror; "
                              f"set mirroring: false")

    def _set_registration(self) -> None:
        sdk = self._sdk
        supported = self._device.is_image_registration_mode_supported(sdk.IMAGE_REGISTRATION_DEPTH_TO_COLOR)
        if self.settings.registration:
            if not supported:
                raise DeviceError(f"device {self.name!r} ({self.device_info['uri']}) cannot register depth to colour; "
                                  f"set registration: false (depth then lands in its own frame)")
            self._device.set_image_registration_mode(sdk.IMAGE_REGISTRATION_DEPTH_TO_COLOR)
        elif supported:
            self._device.set_image_registration_mode(sdk.IMAGE_REGISTRATION_OFF)

    def _calibration(self, cam: _Camera) -> CameraCalibration:
        s, c_api = self.settings, self._sdk.c_api
        registered_depth = cam.topic == DEPTH_STREAM and s.registration
        given = s.color_intrinsics if (cam.topic == COLOR_STREAM or registered_depth) else s.depth_intrinsics
        if registered_depth and not given:
            given = s.depth_intrinsics
        stream = cam.stream
        if given:
            values, source = tuple(given), "settings"
        elif (stream.is_property_supported(c_api.ONI_STREAM_PROPERTY_HORIZONTAL_FOV)
              and stream.is_property_supported(c_api.ONI_STREAM_PROPERTY_VERTICAL_FOV)):
            hfov, vfov = float(stream.get_horizontal_fov()), float(stream.get_vertical_fov())
            values, source = intrinsics_from_fov(cam.width, cam.height, hfov, vfov), f"field of view {hfov:.4f} x {vfov:.4f} rad"
        else:
            values, source = kinect_v1_default_intrinsics(cam.width, cam.height), "Kinect v1 defaults (TUM RGB-D, ROS)"
        self.intrinsics_source[cam.topic] = source
        return pinhole_calibration(0, cam.frame_id, cam.width, cam.height, values)

    def _read_frame(self, cam: _Camera) -> Sample | None:
        frame = cam.stream.read_frame()
        try:
            t_host = self.clock.now_ns()
            h, w, stride = int(frame.height), int(frame.width), int(frame.stride)
            if cam.encoding is PixelEncoding.DEPTH16:
                raw = np.ctypeslib.as_array(frame.get_buffer_as_uint16())
                per_row, channels = stride // 2, 1
            else:
                raw = np.ctypeslib.as_array(frame.get_buffer_as_uint8())
                per_row, channels = stride, 3
            if raw.size < h * per_row or per_row < w * channels:
                self.frames_dropped += 1
                return None
            rows = raw[: h * per_row].reshape(h, per_row)[:, : w * channels]
            pixels = rows.reshape(h, w, 3).copy() if channels == 3 else rows.copy()
            ts_device_ns = int(frame.timestamp) * 1000  # OniFrame.timestamp: microseconds
            sequence = int(frame.frameIndex)
        finally:
            frame.close()
        image = Image(t_host, ts_device_ns, cam.frame_id, cam.encoding, pixels, depth_scale_m=cam.depth_scale_m)
        return Sample(cam.topic, ts_device_ns, t_host, image, sequence)

    def _is_dummy(self) -> bool:
        return self.device_info.get("uri", "").lower() in DUMMY_URIS or self.settings.uri.lower() in DUMMY_URIS

    def _release(self) -> None:
        cameras, self._cameras = self._cameras, []
        for cam in cameras:
            try:
                cam.stream.close()
            except Exception:
                pass
        device, self._device = self._device, None
        if device is not None:
            try:
                device.close()
            except Exception:
                pass

def _text(value) -> str:
    return value.decode(errors="replace") if isinstance(value, (bytes, bytearray)) else str(value)


def _oni_error(exc: Exception) -> str:
    """OpenNIError's args are (status, message bytes, ...): say the message."""
    args = getattr(exc, "args", ())
    if len(args) >= 2 and isinstance(args[1], (bytes, bytearray)):
        return " ".join(_text(args[1]).split()) or str(args[0])
    return str(exc) or type(exc).__name__
