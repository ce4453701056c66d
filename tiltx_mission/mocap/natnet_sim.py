"""A stand-in for Motive's NatNet server: builds NatNet packets per the published format and
serves one client over UDP (tests, demos and bench rehearsals without OptiTrack).

Packets (little-endian; ``uint16 message id, uint16 payload size`` then the payload):

* ``NAT_SERVERINFO`` (1), the reply to ``NAT_CONNECT`` (0): ``char[256]`` application name,
  ``uint8[4]`` server version, ``uint8[4]`` NatNet version; from NatNet 3.0 also ``uint64``
  high-resolution clock frequency, ``uint16`` data port, ``uint8`` is-multicast, ``uint8[4]``
  multicast group.
* ``NAT_MODELDEF`` (5), the reply to ``NAT_REQUEST_MODELDEF`` (4): ``uint32`` dataset count, each
  ``uint32`` type (1 = rigid body), from 4.1 ``uint32`` dataset size, then the rigid body: name
  (zero-terminated), ``uint32`` id, ``uint32`` parent id, ``float[3]`` offset, from 4.2
  ``float[4]`` orientation, from 3.0 ``uint32`` marker count, marker offsets ``float[3]``, active
  labels ``uint32``, and from 4.0 marker names.
* ``NAT_FRAMEOFDATA`` (7): ``uint32`` frame number; marker sets, legacy unlabelled markers, rigid
  bodies, skeletons (2.1+), assets (4.1+), labelled markers (2.3+), force plates (2.9+), devices
  (2.11+) — each a ``uint32`` count, from 4.1 followed by a ``uint32`` byte size; a rigid body is
  ``uint32`` id, ``float[3]`` position, ``float[4]`` quaternion **x, y, z, w**, ``float`` mean
  marker error, ``int16`` params (bit 0: tracking valid); labelled markers are ``uint32`` id, ``float[3]``, ``float``
  size, ``int16`` params, ``float`` residual. Suffix: ``uint32`` timecode and
  sub-timecode, ``double`` timestamp, from 3.0 three ``uint64`` high-resolution stamps, from 4.0
  ``uint32`` precision seconds and fraction (the SDK's sample reads them for major version >= 4),
  then ``int16`` params (bit 1: tracked models changed) and ``int32`` end tag 0.

Rigid bodies are produced (that is all the project tracks), and on request marker sets and
labelled markers with zero positions, for a reader to walk over.
"""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tiltx_mission.mocap.ports import bind_udp

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10


@dataclass(frozen=True)
class RigidBodySample:
    id: int
    position_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    tracking_valid: bool = True
    name: str = ""
    mean_error_m: float = 0.0001


def _packet(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def _ge(version: tuple[int, int], major: int, minor: int) -> bool:
    return version >= (major, minor)


def server_info_packet(
    version: tuple[int, int], *, data_port: int = 1511, multicast: bool = False, application: str = "Motive"
) -> bytes:
    name = application.encode()[:255].ljust(256, b"\0")
    payload = name + bytes([3, 1, 0, 0]) + bytes([version[0], version[1], 0, 0])
    if _ge(version, 3, 0):
        payload += struct.pack("<QHB", 10_000_000, data_port, 1 if multicast else 0) + bytes([239, 255, 42, 99])
    return _packet(NAT_SERVERINFO, payload)


def modeldef_packet(bodies: Sequence[RigidBodySample], version: tuple[int, int]) -> bytes:
    out = struct.pack("<I", len(bodies))
    for b in bodies:
        desc = b.name.encode() + b"\0" + struct.pack("<Ii3f", b.id, -1, 0.0, 0.0, 0.0)
        if _ge(version, 4, 2):
            desc += struct.pack("<4f", 0.0, 0.0, 0.0, 1.0)
        if _ge(version, 3, 0):
            desc += struct.pack("<I", 0)  # no markers
        out += struct.pack("<I", 1)
        if _ge(version, 4, 1):
            out += struct.pack("<I", len(desc))
        out += desc
    return _packet(NAT_MODELDEF, out)


def frame_packet(
    frame_number: int,
    bodies: Sequence[RigidBodySample],
    version: tuple[int, int],
    *,
    timestamp_s: float = 0.0,
    latency_s: float = 0.0,
    marker_sets: Sequence[tuple[str, int]] = (),
    labelled_markers: int = 0,
    models_changed: bool = False,
) -> bytes:
    """One frame. ``latency_s``: Motive's own latency, camera mid-exposure to transmit, in the
    high-resolution stamps (NatNet 3.0+; 10 MHz clock). ``marker_sets`` (name, marker count) and
    ``labelled_markers`` fill those sections (zero positions), so that a reader must walk them;
    ``models_changed`` sets bit 1 of the frame's params (Motive: the tracked models changed)."""

    def section(count: int, data: bytes) -> bytes:
        head = struct.pack("<I", count)
        if _ge(version, 4, 1):
            head += struct.pack("<I", len(data))
        return head + data

    rb = b""
    for b in bodies:
        w, x, y, z = b.q_wxyz
        rb += struct.pack("<I3f4ffh", b.id, *b.position_m, x, y, z, w, b.mean_error_m, 1 if b.tracking_valid else 0)
    ms = b""
    for name, n in marker_sets:
        ms += name.encode() + b"\0" + struct.pack("<I", n) + b"\0" * (12 * n)
    out = struct.pack("<I", frame_number)
    out += section(len(marker_sets), ms)  # marker sets
    out += section(0, b"")  # legacy unlabelled markers
    out += section(len(bodies), rb)
    out += section(0, b"")  # skeletons (2.1+)
    if _ge(version, 4, 1):
        out += section(0, b"")  # assets
    # labelled markers: id, position, size, params (2.6+), residual (3.0+)
    out += section(labelled_markers, struct.pack("<I3ffhf", 7, 0.0, 0.0, 0.0, 0.01, 0, 0.0) * labelled_markers)
    out += section(0, b"")  # force plates
    out += section(0, b"")  # devices
    out += struct.pack("<IId", 0, 0, timestamp_s)
    if _ge(version, 3, 0):
        exposure = int(timestamp_s * 10_000_000)  # the frame's time is its cameras' mid-exposure
        transmit = exposure + int(latency_s * 10_000_000)
        out += struct.pack("<QQQ", exposure, transmit, transmit)
    if version[0] >= 4:  # precision timestamp: "4.1 and later" in the SDK's comments, read for major >= 4
        out += struct.pack("<II", int(timestamp_s), 0)
    out += struct.pack("<hi", 2 if models_changed else 0, 0)
    return _packet(NAT_FRAMEOFDATA, out)


class FakeMotiveServer:
    """Answers NAT_CONNECT and NAT_REQUEST_MODELDEF on ``command_port`` and sends frames of data
    to the client that connected (unicast, as Motive does to a unicast client's command socket),
    or to ``multicast = (group, data_port)`` from the interface ``host``. ``application``: the
    name in its server info (what a client sees it as). A ``command_port`` already taken is a
    :class:`~tiltx_mission.errors.UserError` naming it, its holder and ``port_advice``
    (:func:`~tiltx_mission.mocap.ports.bind_udp`)."""

    def __init__(
        self,
        bodies: Sequence[RigidBodySample],
        *,
        host: str = "127.0.0.1",
        command_port: int = 0,
        version: tuple[int, int] = (4, 1),
        multicast: tuple[str, int] | None = None,
        application: str = "Motive",
        port_what: str = "the NatNet server's command port",
        port_advice: str = "give it another command port, or stop the program that holds this one",
    ) -> None:
        self.bodies = list(bodies)
        self.version = version
        self.multicast = multicast
        self.application = application
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_udp(self._sock, host, command_port, what=port_what, advice=port_advice)
        if multicast is not None:
            self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(host))
            self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self._sock.settimeout(0.05)
        self.command_port: int = self._sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.connected = threading.Event()
        self.modeldef_requested = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="fake-motive", daemon=True)
        self._frame = 0

    def __enter__(self) -> FakeMotiveServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            if len(data) < 4:
                continue
            (mid,) = struct.unpack_from("<H", data)
            if mid == NAT_CONNECT:
                self.client = addr
                port = 1511 if self.multicast is None else self.multicast[1]
                self.connected.set()  # before the reply: a client that has it finds the server connected
                self._sock.sendto(
                    server_info_packet(
                        self.version, data_port=port, multicast=self.multicast is not None, application=self.application
                    ),
                    addr,
                )
            elif mid == NAT_REQUEST_MODELDEF:
                self.modeldef_requested.set()
                self._sock.sendto(modeldef_packet(self.bodies, self.version), addr)

    def send_frame(
        self,
        bodies: Sequence[RigidBodySample] | None = None,
        *,
        timestamp_s: float = 0.0,
        frame_number: int | None = None,
        **packet: Any,
    ) -> int:
        """Send the next frame (or frame ``frame_number``: a test repeats or rewinds numbers);
        ``packet``: :func:`frame_packet`'s keywords. Returns the frame number sent."""
        if self.client is None:
            raise RuntimeError("no client has connected")
        self._frame = self._frame + 1 if frame_number is None else frame_number
        self.send_raw(
            frame_packet(
                self._frame, self.bodies if bodies is None else bodies, self.version, timestamp_s=timestamp_s, **packet
            )
        )
        return self._frame

    def send_raw(self, datagram: bytes) -> None:
        """Send any bytes where frames go (a test's malformed packet)."""
        if self.client is None:
            raise RuntimeError("no client has connected")
        self._sock.sendto(datagram, self.client if self.multicast is None else self.multicast)
