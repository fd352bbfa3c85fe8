"""Live data and scene video from the Tobii Pro Glasses 2: the UDP side of the protocol, client end.

A client opens a UDP socket towards the glasses' live port (:data:`~drivers.tobii_g2.protocol.LIVE_PORT`)
and sends the keep-alive ``{"type": "live.data.unicast", "key": <uuid>, "op": "start"}`` (or
``live.video.unicast``) at once and then every :data:`~drivers.tobii_g2.protocol.KEEPALIVE_INTERVAL_S`
from a background thread; the glasses answer the socket with one packet (or 7 MPEG-TS packets)
per datagram until keep-alives lapse or ``"op": "stop"`` arrives, which :meth:`close` sends
(protocol module docstring, "Live data").

The socket is connected to the glasses, so only their datagrams arrive. Nothing here dies of the
network: a timeout is an empty batch, an ICMP error (the glasses not listening yet, a cable pulled)
or a failed send is counted in :attr:`LiveStats`, logged once per kind, and the client keeps going.

Datagrams the operating system dropped because the socket's receive buffer was full (a reader
stalled, a buffer the kernel capped) are counted too, in ``kernel_drops`` (Linux's
``SO_RXQ_OVFL``, which reports them with the next datagram that arrives; :meth:`close` reads
the final count from ``/proc/net/udp``), so a loss on this host is never silent. The buffer asked for is
:data:`RECEIVE_BUFFER_BYTES`; Linux grants at most ``net.core.rmem_max`` unless the process may
force it (root), and a smaller grant is logged with the ``sysctl`` that raises it.
"""

from __future__ import annotations

import json
import logging
import os
import select
import socket
import struct
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from acquire.device import HostClock
from acquire.errors import ConfigError, DeviceError
from drivers.tobii_g2 import protocol as p
from drivers.tobii_g2.rest import socket_host, url_host

_log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535
RECEIVE_BUFFER_BYTES = 4 << 20  # ~4,000 datagrams at ~1 KiB of kernel memory each: seconds of a stalled reader
# Linux socket options Python's socket module does not name (asm-generic/socket.h)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_DROPS_CMSG_SPACE = socket.CMSG_SPACE(4)


@dataclass
class LiveStats:
    """What a live client did: keep-alives sent, datagrams received, errors survived (the last one named)."""

    keepalives_sent: int = 0
    datagrams: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    kernel_drops: int = 0  # datagrams the OS dropped with the receive buffer full (Linux only)
    receive_buffer_bytes: int = 0  # what the OS granted
    last_error: str = ""


def resolve_udp(address: str, port: int) -> tuple[socket.AddressFamily, tuple]:
    """The family and socket address of ``address`` (IPv4, IPv6, ``fe80::1%eth0``, a name) and ``port``."""
    try:
        infos = socket.getaddrinfo(socket_host(address), port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise DeviceError(f"cannot resolve the glasses' address {address!r}: {exc}; give an IPv4 address, an IPv6 "
                          f"address (link-local with its interface, e.g. fe80::1%eth0) or a host name") from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


class _LiveClient:
    """A keep-alive stream of ``kind`` from the glasses at ``address``; see the module docstring."""

    kind = p.LIVE_DATA

    def __init__(self, address: str, port: int = p.LIVE_PORT, *, key: str | None = None,
                 keepalive_interval_s: float = p.KEEPALIVE_INTERVAL_S, now_ns: Callable[[], int] | None = None,
                 receive_buffer_bytes: int = RECEIVE_BUFFER_BYTES) -> None:
        if not keepalive_interval_s > 0:
            raise ConfigError(f"keepalive_interval_s: seconds > 0, got {keepalive_interval_s!r}")
        self.address, self.port = address, int(port)
        self.key = key if key is not None else str(uuid.uuid4())
        self.keepalive_interval_s = keepalive_interval_s
        self.now_ns = now_ns if now_ns is not None else HostClock().now_ns
        self.stats = LiveStats()
        self._logged: set[str] = set()
        family, self.sockaddr = resolve_udp(address, self.port)
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._size_receive_buffer(receive_buffer_bytes)
            self.sock.connect(self.sockaddr)
        except OSError as exc:
            self.sock.close()
            raise DeviceError(f"cannot open a UDP socket to the glasses at {self._where()}: {exc.strerror or exc}; "
                              f"check the address and that this host has a route to it") from None
        self._count_drops = self._enable_drop_counter()
        self.sock.setblocking(False)
        self._stop = threading.Event()
        self._closed = False
        self._send_keepalive("start")
        self._thread = threading.Thread(target=self._keepalive_loop, name=f"tobii-{self.kind}-keepalive", daemon=True)
        self._thread.start()

    def _where(self) -> str:
        return f"{url_host(self.address)} port {self.port} (UDP)"

    def _size_receive_buffer(self, wanted_bytes: int) -> None:
        """Ask for ``wanted_bytes`` of receive buffer, forcing it past ``rmem_max`` where allowed."""
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, wanted_bytes)
        except OSError:  # not privileged, or not Linux: the capped request
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, wanted_bytes)
        granted = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if sys.platform.startswith("linux"):
            granted //= 2  # Linux reports the doubled size it books for its own overhead
        self.stats.receive_buffer_bytes = granted
        if granted < wanted_bytes:
            _log.warning("%s from %s: the OS granted a %d KiB receive buffer of the %d KiB asked for; a stalled "
                         "reader loses datagrams sooner (raise it with: sysctl -w net.core.rmem_max=%d)",
                         self.kind, self._where(), granted >> 10, wanted_bytes >> 10, wanted_bytes)

    def _enable_drop_counter(self) -> bool:
        """Have the OS attach its count of dropped datagrams to each one received (Linux's SO_RXQ_OVFL)."""
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        except OSError:
            return False
        return True

    def _recv(self) -> bytes:
        """One datagram; with the drop counter on, ``stats.kernel_drops`` updated from its ancillary data."""
        if not self._count_drops:
            return self.sock.recv(MAX_DATAGRAM)
        data, ancillary, _, _ = self.sock.recvmsg(MAX_DATAGRAM, _DROPS_CMSG_SPACE)
        for level, kind, value in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                self.stats.kernel_drops = struct.unpack("I", value[:4])[0]  # the socket's running total
        return data

    def _read_final_drops(self) -> None:
        """The socket's drop count from ``/proc/net/udp`` (or ``udp6``): the ones no later datagram reported."""
        inode = str(os.fstat(self.sock.fileno()).st_ino)
        for table in ("/proc/net/udp", "/proc/net/udp6"):
            try:
                rows = Path(table).read_text().splitlines()[1:]
            except OSError:
                continue
            for row in rows:
                fields = row.split()
                if len(fields) > 12 and fields[9] == inode:
                    self.stats.kernel_drops = max(self.stats.kernel_drops, int(fields[-1]))
                    return

    # keep-alives
    def _keepalive_loop(self) -> None:
        while not self._stop.wait(self.keepalive_interval_s):
            self._send_keepalive("start")

    def _send_keepalive(self, op: str) -> None:
        message = json.dumps(p.keepalive(self.kind, self.key, op)).encode()
        try:
            self.sock.send(message)
            self.stats.keepalives_sent += op == "start"
        except OSError as exc:
            self.stats.send_errors += 1
            self._report("send", exc)

    def _report(self, what: str, exc: OSError) -> None:
        self.stats.last_error = f"{what}: {exc.strerror or exc}"
        level = logging.DEBUG if what in self._logged else logging.WARNING
        self._logged.add(what)
        _log.log(level, "%s from %s: %s error %s (keeping on)", self.kind, self._where(), what, exc)

    # data
    def receive(self, timeout_s: float, max_datagrams: int = 4096) -> list[tuple[int, bytes]]:
        """``(host_arrival_ns, datagram)`` of what has come: waits up to ``timeout_s`` for the first, then
        takes every one already queued (up to ``max_datagrams``). An empty list when nothing came."""
        if self._closed:
            raise DeviceError(f"the {self.kind} client for {self._where()} is closed")
        batch: list[tuple[int, bytes]] = []
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while len(batch) < max_datagrams:
            wait_s = 0.0 if batch else max(deadline - time.monotonic(), 0.0)
            try:
                readable, _, _ = select.select([self.sock], [], [], wait_s)
            except (OSError, ValueError) as exc:
                raise DeviceError(f"the {self.kind} socket for {self._where()} closed: {exc}") from None
            if not readable:
                if batch or time.monotonic() >= deadline:
                    break
                continue
            try:
                data = self._recv()
            except BlockingIOError:
                continue
            except OSError as exc:  # ICMP port unreachable and the like: the next datagram may be fine
                self.stats.receive_errors += 1
                self._report("receive", exc)
                if time.monotonic() >= deadline:
                    break
                continue
            batch.append((self.now_ns(), data))
        self.stats.datagrams += len(batch)
        return batch

    def close(self) -> None:
        """Stop the keep-alives, tell the glasses ``"op": "stop"``, close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
        self._send_keepalive("stop")
        if self._count_drops:
            self._read_final_drops()
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LiveDataClient(_LiveClient):
    """The live-data stream: each datagram one JSON packet (``drivers.tobii_g2.packets`` parses them)."""

    kind = p.LIVE_DATA


class LiveVideoClient(_LiveClient):
    """The scene video stream: each datagram 7 MPEG-TS packets of 188 bytes (H.264)."""

    kind = p.LIVE_VIDEO
