"""The images a calibration procedure reads: a folder, a glob, one file, or a session log's image topic.

A :class:`View` is one image with what pairs it with another camera's view of the same instant:
the digits of its file name (``left07.jpg`` pairs with ``right07.jpg``) or, from a log, its log
time (paired within a tolerance, since two devices' frames never share a nanosecond).
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from acquire.errors import ConfigError

__all__ = ["IMAGE_SUFFIXES", "View", "load_views", "image_frame"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


@dataclass(frozen=True)
class View:
    key: str  # what pairs it with another camera's view of the same instant (file digits, or the log time)
    name: str
    image: np.ndarray
    t_ns: int | None = None  # the log time, for a view from a session log
    frame: str = ""  # the image's frame_id, for a view from a session log


def load_views(source: str, topic: str = "") -> list[View]:
    """The images of ``source``: a folder, a glob (``left*.jpg``), one file, or a session log with ``topic``."""
    if str(source).endswith(".mcap"):
        return _log_views(Path(source), topic)
    path = Path(source)
    files = (sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) if path.is_dir()
             else [path] if path.is_file() else sorted(Path(p) for p in glob.glob(str(source))))
    if not files:
        raise ConfigError(f"{source}: no images there (a folder of {', '.join(IMAGE_SUFFIXES)} files, a glob such "
                          f"as 'left*.jpg', or a session log .mcap with --topic)")
    views = []
    for file in files:
        image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ConfigError(f"{file}: OpenCV cannot read it as an image")
        digits = re.findall(r"\d+", file.stem)
        views.append(View(digits[-1].lstrip("0") or "0" if digits else file.stem, file.name, image))
    return views


def _log_views(path: Path, topic: str) -> list[View]:
    from acquire.log_reader import LogReader
    from acquire.messages import CompressedImage, Image

    if not topic:
        raise ConfigError(f"{path}: a session log needs --topic, the camera's image topic (e.g. /scene/image)")
    views = []
    with LogReader(path) as reader:
        if topic not in reader.topics:
            raise ConfigError(f"{path}: no topic {topic!r}; it has {', '.join(sorted(reader.topics))}")
        for msg in reader.messages([topic]):
            record = msg.record
            if isinstance(record, Image):
                image = record.pixels if record.pixels.ndim == 2 else cv2.cvtColor(record.pixels, cv2.COLOR_RGB2BGR)
            elif isinstance(record, CompressedImage):
                image = cv2.imdecode(np.frombuffer(record.data, np.uint8), cv2.IMREAD_UNCHANGED)
            else:
                raise ConfigError(f"{path}: {topic} holds {type(record).__name__ if record is not None else msg.schema_name}"
                                  f" records, not images")
            views.append(View(str(msg.log_time_ns), f"{topic}@{msg.log_time_ns}", image, msg.log_time_ns,
                              record.frame_id))
    if not views:
        raise ConfigError(f"{path}: no images on {topic}")
    return views


def image_frame(log: str | Path, topic: str) -> str:
    """The frame_id of the first image on ``topic`` ("camera" when it has none)."""
    from acquire.log_reader import LogReader

    with LogReader(log) as reader:
        for msg in reader.messages([topic]):
            return getattr(msg.record, "frame_id", "") or "camera"
    return "camera"
