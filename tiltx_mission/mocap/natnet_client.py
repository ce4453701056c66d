"""Our own NatNet client: Motive's data stream, read so that no packet can stop it.

Why not the ``natnet`` package (PyPI 0.3, which this project used before): a malformed packet
raises inside its receive thread and ends it, so one stray or truncated datagram on the mocap
network silently stops every pose after it — for the vision bridge that is PX4 losing its
position source mid-flight; it reads ``uint64`` stamps with the platform's native ``L`` (4 bytes
on 32-bit Raspberry Pi OS, the companion computer's); it accepts frames from any sender (a
second Motive on the network mixes its bodies in); it keeps no frame-number order (a frozen or
replayed stream looks live) and does not read the frame's latency stamps. Hardening around it
would mean patching its private thread loop. The protocol is small and published (NatNet SDK,
``PacketClient``/``NatNetClient.py``), and :mod:`tiltx_mission.mocap.natnet_sim` already builds
its packets, so this module reads them itself. ``natnet`` stays a test dependency only: the
tests parse the same packets with it too, two readings of the format that must agree.

What it guarantees:

* **Every datagram is parsed in a ``try``.** A malformed or truncated packet (a size field that
  disagrees with the datagram, a section running past the end, a string with no terminator, an
  unknown message id) is dropped and counted in :attr:`NatNetClient.stats` by reason; the thread
  goes on. Nothing a sender can put on the wire ends it.
* **One server.** Only packets from the server we connected to (``server_address``, resolved)
  are read; a second NatNet server streaming to the same group or port is counted as
  ``foreign`` and named once in the log.
* **Frames in order, never twice.** A frame whose number is not newer than the last one passed
  on is dropped (``repeated`` for the same number — a frozen stream —, ``stale`` for an older
  one). An older number after ``restart_after_s`` without a frame is Motive restarting or a take
  looping: it is passed on with ``restarted=True`` (the bridge counts a reset for PX4).
* **Descriptions follow the scene.** The data descriptions (rigid-body names ↔ ids) are asked
  for at connect and again when a frame says the tracked models changed (once the last request
  was answered, or a second after it).

Formats: NatNet 3.0 to 4.1+ (Motive 2.x and 3.x). NatNet 2.x streams rigid bodies in another
layout and is refused at connect. Packets (little-endian) are ``uint16 message id, uint16 payload
size`` then the payload, as :mod:`tiltx_mission.mocap.natnet_sim` describes field by field; from
4.1 each frame section and each description carries its byte size, which this reader checks and
uses to skip what it does not need. In older versions every section is walked (marker sets,
unlabelled and labelled markers, skeletons, force plates, devices) to reach the frame's suffix,
whose high-resolution stamps give Motive's own latency (camera mid-exposure → transmit).

Threading: one daemon thread reads both sockets (the command socket, where replies and unicast
frames arrive, and the multicast data socket) and calls every listener with each frame, in
order, and ``on_idle(now)`` whenever ``idle_s`` passes without a frame (the bridge's tracking
timeout). A listener that raises is counted (``listener_errors``) and logged; the thread goes on.
"""

from __future__ import annotations

import collections
import logging
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from tiltx_mission.errors import UserError
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.ports import bind_udp

log = logging.getLogger(__name__)

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100
KNOWN_MESSAGES = frozenset(
    {NAT_SERVERINFO, NAT_RESPONSE, NAT_MODELDEF, NAT_FRAMEOFDATA, NAT_MESSAGESTRING, NAT_UNRECOGNIZED_REQUEST}
)

MAX_COUNT = 100_000
"""Largest element count a section may claim (a corrupt count must not make us loop for long)."""


class NatNetProtocolError(ValueError):
    """A packet that does not follow the NatNet format; ``reason`` is a short key for the stats."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


# ---------------------------------------------------------------------------- parsed data


@dataclass(frozen=True)
class ServerInfo:
    application: str
    server_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int]
    clock_hz: int | None = None
    """Motive's high-resolution clock (ticks per second of the frame's stamps), NatNet 3.0+."""
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None


@dataclass(frozen=True)
class RigidBodyData:
    """One rigid body of a frame, as Motive sends it: position (m) and orientation in Motive's
    world {M} (quaternion w, x, y, z), its mean marker error (m) and the tracking-valid flag."""

    id: int
    position_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    mean_error_m: float
    tracking_valid: bool


@dataclass(frozen=True)
class FrameOfData:
    """A parsed NAT_FRAMEOFDATA (what the format says; no reception times)."""

    frame_number: int
    rigid_bodies: tuple[RigidBodyData, ...]
    timestamp_s: float | None = None
    stamp_exposure: int | None = None
    stamp_received: int | None = None
    stamp_transmit: int | None = None
    models_changed: bool = False


@dataclass(frozen=True)
class MocapFrame:
    """A frame as the client passes it on: the data, when it arrived (``rx_wall_s``: Unix time,
    ``rx_mono_s``: ``time.monotonic``), Motive's own latency (camera mid-exposure to transmit, s;
    None without NatNet 3.0 stamps) and whether it starts a new sequence (``restarted``)."""

    data: FrameOfData
    rx_wall_s: float
    rx_mono_s: float
    motive_latency_s: float | None
    restarted: bool = False

    @property
    def frame_number(self) -> int:
        return self.data.frame_number

    @property
    def rigid_bodies(self) -> tuple[RigidBodyData, ...]:
        return self.data.rigid_bodies

    def body(self, body_id: int) -> RigidBodyData | None:
        for rb in self.data.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None


# ---------------------------------------------------------------------------- reader


class _Reader:
    """Bounds-checked little-endian reads over one payload."""

    def __init__(self, data: bytes, offset: int = 0, end: int | None = None) -> None:
        self.data = data
        self.off = offset
        self.end = len(data) if end is None else end

    def left(self) -> int:
        return self.end - self.off

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.off + n > self.end:
            raise NatNetProtocolError("truncated", f"{what} needs {n} bytes, {self.left()} left at byte {self.off}")

    def unpack(self, fmt: str, what: str) -> tuple[float | int, ...]:
        n = struct.calcsize(fmt)
        self.need(n, what)
        out = struct.unpack_from(fmt, self.data, self.off)
        self.off += n
        return out

    def u32(self, what: str) -> int:
        return int(self.unpack("<I", what)[0])

    def i32(self, what: str) -> int:
        return int(self.unpack("<i", what)[0])

    def count(self, what: str, each_min: int) -> int:
        n = self.u32(what)
        if n > MAX_COUNT or n * each_min > self.left():
            raise NatNetProtocolError("bad_count", f"{what} {n} does not fit in {self.left()} bytes")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.off += n

    def string(self, what: str) -> str:
        i = self.data.find(b"\0", self.off, self.end)
        if i < 0:
            raise NatNetProtocolError("truncated", f"{what}: no terminating zero")
        s = self.data[self.off : i].decode("utf-8", errors="replace")
        self.off = i + 1
        return s

    def sub(self, size: int, what: str) -> _Reader:
        """A reader over the next ``size`` bytes (a 4.1+ sized section), and skip them here."""
        self.need(size, what)
        r = _Reader(self.data, self.off, self.off + size)
        self.off += size
        return r


def split_packet(datagram: bytes) -> tuple[int, bytes]:
    """(message id, payload) of a datagram; the size field must match the datagram's length."""
    if len(datagram) < 4:
        raise NatNetProtocolError("short", f"{len(datagram)} bytes, no header")
    mid, size = struct.unpack_from("<HH", datagram)
    if size != len(datagram) - 4:
        raise NatNetProtocolError("size_mismatch", f"header says {size} bytes, datagram has {len(datagram) - 4}")
    return mid, datagram[4:]


def parse_server_info(payload: bytes) -> ServerInfo:
    r = _Reader(payload)
    r.need(256, "application name")
    name = payload[:256].split(b"\0", 1)[0].decode("utf-8", errors="replace")
    r.skip(256, "application name")
    sv = tuple(int(x) for x in r.unpack("<4B", "server version"))
    nv = tuple(int(x) for x in r.unpack("<4B", "NatNet version"))
    natnet = (nv[0], nv[1])
    if natnet >= (3, 0) and r.left() >= 15:
        clock, port, mc = r.unpack("<QHB", "connection info")
        group = ".".join(str(int(b)) for b in r.unpack("<4B", "multicast group"))
        return ServerInfo(name, sv, natnet, int(clock), int(port), bool(mc), group)  # type: ignore[arg-type]
    return ServerInfo(name, sv, natnet)  # type: ignore[arg-type]


def _rigid_body(r: _Reader) -> RigidBodyData:
    """A rigid body of a frame (NatNet 3.0+): id, position, quaternion x y z w, error, params."""
    i, px, py, pz, qx, qy, qz, qw, err, params = r.unpack("<I3f4ffh", "rigid body")
    return RigidBodyData(
        id=int(i),
        position_m=(float(px), float(py), float(pz)),
        q_wxyz=(float(qw), float(qx), float(qy), float(qz)),
        mean_error_m=float(err),
        tracking_valid=bool(int(params) & 1),
    )


def parse_frame(payload: bytes, version: tuple[int, int]) -> FrameOfData:
    """A NAT_FRAMEOFDATA payload of NatNet ``version`` (3.0+)."""
    if version < (3, 0):
        raise NatNetProtocolError("unsupported_version", f"NatNet {version[0]}.{version[1]}")
    sized = version >= (4, 1)
    r = _Reader(payload)
    frame_number = r.u32("frame number")

    def section(what: str, each_min: int) -> tuple[_Reader, int]:
        n = r.count(what, each_min) if not sized else r.u32(what)
        if not sized:
            return r, n
        size = r.u32(what + " size")
        sub = r.sub(size, what)
        if n > MAX_COUNT or n * each_min > size:
            raise NatNetProtocolError("bad_count", f"{what} {n} does not fit in {size} bytes")
        return sub, n

    # marker sets: name, count, positions
    s, n = section("marker sets", 5)
    if not sized:
        for _ in range(n):
            s.string("marker set name")
            m = s.count("markers", 12)
            s.skip(12 * m, "marker positions")
    # legacy unlabelled markers
    s, n = section("unlabelled markers", 12)
    if not sized:
        s.skip(12 * n, "unlabelled markers")
    # rigid bodies
    s, n = section("rigid bodies", 38)
    bodies = tuple(_rigid_body(s) for _ in range(n))
    if sized and s.left() != 0:
        raise NatNetProtocolError("size_mismatch", f"rigid bodies: {s.left()} bytes left over")
    # skeletons: id, rigid bodies
    s, n = section("skeletons", 8)
    if not sized:
        for _ in range(n):
            s.u32("skeleton id")
            m = s.count("skeleton rigid bodies", 38)
            s.skip(38 * m, "skeleton rigid bodies")
    if sized:
        section("assets", 0)  # 4.1+: skipped whole
    # labelled markers: id, position, size, params (2.6+), residual (3.0+)
    s, n = section("labelled markers", 26)
    if not sized:
        s.skip(26 * n, "labelled markers")
    # force plates and devices: id, channels of frames of floats
    for what in ("force plates", "devices"):
        s, n = section(what, 8)
        if not sized:
            for _ in range(n):
                s.u32(what + " id")
                ch = s.count(what + " channels", 4)
                for _ in range(ch):
                    k = s.count(what + " channel frames", 4)
                    s.skip(4 * k, what + " channel data")
    # suffix: timecode, sub-timecode, timestamp, 3 high-resolution stamps, [precision stamp], params, end
    r.unpack("<II", "timecode")
    (ts,) = r.unpack("<d", "timestamp")
    exposure, received, transmit = (int(x) for x in r.unpack("<QQQ", "high-resolution stamps"))
    rest = r.left()
    if rest == 8 + 2 + 4:  # the precision timestamp (NatNet 4.x: the SDK reads it from 4.0 or 4.1)
        r.skip(8, "precision timestamp")
    elif rest != 2 + 4:
        raise NatNetProtocolError("size_mismatch", f"frame suffix: {rest} bytes after the stamps, expected 6 or 14")
    (params,) = r.unpack("<h", "frame params")
    (end,) = r.unpack("<i", "end of data")
    if end != 0:
        raise NatNetProtocolError("bad_end", f"end-of-data tag {end}")
    return FrameOfData(
        frame_number=frame_number,
        rigid_bodies=bodies,
        timestamp_s=float(ts) if math.isfinite(ts) else None,
        stamp_exposure=exposure,
        stamp_received=received,
        stamp_transmit=transmit,
        models_changed=bool(int(params) & 2),
    )


def _rigid_body_description(r: _Reader, version: tuple[int, int]) -> tuple[int, str]:
    name = r.string("rigid body name")
    body_id, _parent = r.unpack("<Ii", "rigid body ids")
    r.skip(12, "rigid body offset")
    if version >= (4, 2):
        r.skip(16, "rigid body orientation")
    n = r.count("rigid body markers", 16)
    r.skip(16 * n, "rigid body marker offsets and labels")
    if version >= (4, 0):
        for _ in range(n):
            r.string("rigid body marker name")
    return int(body_id), name


def parse_modeldef(payload: bytes, version: tuple[int, int]) -> tuple[dict[int, str], bool]:
    """The rigid-body names by id of a NAT_MODELDEF payload, and whether every dataset was read
    (before 4.1 an unknown dataset type cannot be skipped: what came before it is returned)."""
    if version < (3, 0):
        raise NatNetProtocolError("unsupported_version", f"NatNet {version[0]}.{version[1]}")
    sized = version >= (4, 1)
    r = _Reader(payload)
    n = r.count("datasets", 4)
    names: dict[int, str] = {}
    for _ in range(n):
        kind = r.u32("dataset type")
        d = r.sub(r.u32("dataset size"), "dataset") if sized else r
        if kind == 1:
            body_id, name = _rigid_body_description(d, version)
            names[body_id] = name
        elif sized:
            continue
        elif kind == 0:  # marker set: name, marker names
            d.string("marker set name")
            for _ in range(d.count("marker set markers", 1)):
                d.string("marker name")
        elif kind == 2:  # skeleton: name, id, rigid bodies
            d.string("skeleton name")
            d.u32("skeleton id")
            for _ in range(d.count("skeleton bodies", 24)):
                body_id, name = _rigid_body_description(d, version)
        elif kind == 5:  # camera: name, position, orientation
            d.string("camera name")
            d.skip(28, "camera pose")
        else:
            return names, False
    return names, True


# ---------------------------------------------------------------------------- client


@dataclass
class ClientStats:
    packets: int = 0
    frames: int = 0
    """Frames passed on to the listeners."""
    malformed: collections.Counter[str] = field(default_factory=collections.Counter)
    foreign: int = 0
    repeated: int = 0
    stale: int = 0
    restarts: int = 0
    listener_errors: int = 0
    descriptions: int = 0

    def copy(self) -> ClientStats:
        return ClientStats(
            self.packets,
            self.frames,
            collections.Counter(self.malformed),
            self.foreign,
            self.repeated,
            self.stale,
            self.restarts,
            self.listener_errors,
            self.descriptions,
        )


FrameListener = Callable[[MocapFrame], None]
IdleListener = Callable[[float], None]


class NatNetClient:
    """Connects to Motive (``config``: addresses, ports, multicast or unicast) and passes every
    new frame to its listeners on its own thread. ``clock_hz`` of the server turns the frame's
    stamps into Motive's latency."""

    def __init__(
        self,
        config: MocapConfig,
        *,
        idle_s: float = 0.02,
        restart_after_s: float = 0.5,
        keepalive_s: float = 1.0,
    ) -> None:
        self.config = config
        self.idle_s = idle_s
        self.restart_after_s = restart_after_s
        self.keepalive_s = keepalive_s
        self.server: ServerInfo | None = None
        self.descriptions_received = threading.Event()
        self.descriptions_complete = True
        self._names: dict[int, str] = {}
        self._frame_listeners: list[FrameListener] = []
        self._idle_listeners: list[IdleListener] = []
        self._lock = threading.Lock()
        self._stats = ClientStats()
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._server_ip: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._last_number: int | None = None
        self._last_frame_mono = -math.inf
        self._last_modeldef_request = -math.inf
        self._modeldef_answered = False
        self._foreign_seen: set[str] = set()
        self.connected_mono: float | None = None
        """``time.monotonic`` when the server answered (None before)."""

    # ------------------------------------------------------------------ listeners and queries
    def add_listener(self, on_frame: FrameListener | None = None, on_idle: IdleListener | None = None) -> None:
        """Add a frame listener and/or an idle listener (before :meth:`start`, or any time)."""
        with self._lock:
            if on_frame is not None:
                self._frame_listeners.append(on_frame)
            if on_idle is not None:
                self._idle_listeners.append(on_idle)

    @property
    def names(self) -> dict[int, str]:
        """Rigid-body names by id, from the last data descriptions."""
        with self._lock:
            return dict(self._names)

    @property
    def stats(self) -> ClientStats:
        with self._lock:
            return self._stats.copy()

    @property
    def protocol_version(self) -> str | None:
        s = self.server
        return None if s is None else f"{s.natnet_version[0]}.{s.natnet_version[1]}"

    def server_name(self) -> str:
        """Who answered, for a message: ``'Motive' at 192.168.1.10:1510`` (a stand-in names itself
        with its pid and truth port)."""
        s = self.server
        app = "no server" if s is None else repr(s.application)
        return f"{app} at {self._server_ip or self.config.server_address}:{self.config.command_port}"

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 5.0) -> None:
        """Open the sockets, connect (at most ``timeout_s`` for Motive's answer), ask for the
        data descriptions and start the thread. :class:`UserError` if Motive does not answer,
        the sockets cannot be opened or the server speaks NatNet 2.x."""
        c = self.config
        try:
            self._server_ip = socket.gethostbyname(c.server_address)
        except OSError as exc:
            raise UserError(f"mocap server_address {c.server_address!r}: {exc}") from None
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_udp(
            cmd, "" if c.use_multicast else c.local_address, 0, what="the NatNet client's command socket",
            advice="the mocap config's local_address must be this machine's address on Motive's network",
        )  # fmt: skip
        self._cmd = cmd
        if c.use_multicast:
            # shared (SO_REUSEADDR): other NatNet clients on this machine join the same group on the
            # same port and each gets every frame; a program holding the port unshared refuses the bind
            d = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                bind_udp(
                    d, "", c.data_port, shared=True,
                    what=f"the NatNet client's data port (mocap config data_port, multicast {c.multicast_address})",
                    advice="stop the program that holds it, or set data_port to the one Motive streams to (its "
                    "streaming pane); a unicast client (use_multicast: false) binds no data port",
                )  # fmt: skip
                mreq = socket.inet_aton(c.multicast_address) + socket.inet_aton(c.local_address)
                d.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            except OSError as exc:
                d.close()
                self._close_sockets()
                raise UserError(
                    f"cannot join the NatNet multicast group {c.multicast_address} on {c.local_address} (mocap config "
                    f"multicast_address, local_address): {exc.strerror or exc}"
                ) from None
            except UserError:
                self._close_sockets()
                raise
            self._data = d
        deadline = time.monotonic() + timeout_s
        next_ping = 0.0
        while self.server is None:
            now = time.monotonic()
            if now >= deadline:
                self._close_sockets()
                raise UserError(
                    f"no answer from Motive at {c.server_address}:{c.command_port} within {timeout_s:g} s "
                    "(is streaming enabled, and are server_address/local_address right?)"
                )
            if now >= next_ping:
                self._send(NAT_CONNECT, b"Ping\0")
                next_ping = now + 0.5
            self._receive_ready(min(0.05, deadline - now), connecting=True)
        s = self.server
        if s.natnet_version < (3, 0):
            self._close_sockets()
            raise UserError(
                f"Motive streams NatNet {s.natnet_version[0]}.{s.natnet_version[1]}; this client reads 3.0 and "
                "later (Motive 2.0+): set a newer protocol in Motive's streaming pane"
            )
        log.info("connected to %s (NatNet %s)", s.application, self.protocol_version)
        self.connected_mono = time.monotonic()
        self._request_modeldef(time.monotonic())
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-client", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_sockets()
        self.server = None

    def __enter__(self) -> NatNetClient:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ internals
    def _close_sockets(self) -> None:
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()
        self._cmd = self._data = None

    def _send(self, message_id: int, payload: bytes = b"") -> None:
        if self._cmd is None:
            return
        try:
            self._cmd.sendto(
                struct.pack("<HH", message_id, len(payload)) + payload, (self._server_ip, self.config.command_port)
            )
        except OSError as exc:  # a network hiccup must not end the thread
            log.warning("NatNet: sending request %d failed: %s", message_id, exc)

    def _request_modeldef(self, now: float) -> None:
        self._last_modeldef_request = now
        self._modeldef_answered = False
        self._send(NAT_REQUEST_MODELDEF)

    def _run(self) -> None:
        next_keepalive = time.monotonic() + self.keepalive_s
        last_idle = time.monotonic()
        while not self._stop.is_set():
            try:
                got = self._receive_ready(self.idle_s)
            except Exception:  # never: _receive_ready catches per packet; belt and braces
                log.exception("NatNet receive loop")
                got = False
            now = time.monotonic()
            if not self.config.use_multicast and now >= next_keepalive:
                self._send(NAT_KEEPALIVE)
                next_keepalive = now + self.keepalive_s
            if not got or now - last_idle >= self.idle_s:
                last_idle = now
                with self._lock:
                    idle = list(self._idle_listeners)
                for cb in idle:
                    try:
                        cb(now)
                    except Exception:
                        with self._lock:
                            self._stats.listener_errors += 1
                        log.exception("NatNet idle listener failed")

    def _receive_ready(self, timeout: float, *, connecting: bool = False) -> bool:
        socks = [s for s in (self._cmd, self._data) if s is not None]
        if not socks:
            return False
        try:
            ready, _, _ = select.select(socks, [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return False
        frames = False
        for s in ready:
            try:
                datagram, addr = s.recvfrom(65536)
            except OSError:
                continue
            rx_wall, rx_mono = time.time(), time.monotonic()
            frames = self._datagram(datagram, addr, rx_wall, rx_mono, connecting) or frames
        return frames

    def _datagram(
        self, datagram: bytes, addr: tuple[str, int], rx_wall: float, rx_mono: float, connecting: bool
    ) -> bool:
        with self._lock:
            self._stats.packets += 1
        if addr[0] != self._server_ip:
            with self._lock:
                self._stats.foreign += 1
                first = addr[0] not in self._foreign_seen
                self._foreign_seen.add(addr[0])
            if first:
                log.warning(
                    "NatNet: ignoring packets from %s:%d (not the configured Motive server %s): a second NatNet "
                    "server on the network?",
                    addr[0],
                    addr[1],
                    self._server_ip,
                )
            return False
        try:
            mid, payload = split_packet(datagram)
            if mid == NAT_SERVERINFO:
                self.server = parse_server_info(payload)
                return False
            if mid not in KNOWN_MESSAGES:
                raise NatNetProtocolError("unknown_message", f"message id {mid}")
            if connecting or self.server is None:
                return False
            version = self.server.natnet_version
            if mid == NAT_MODELDEF:
                names, complete = parse_modeldef(payload, version)
                with self._lock:
                    self._names = names
                    self._stats.descriptions += 1
                self.descriptions_complete = complete
                self._modeldef_answered = True
                self.descriptions_received.set()
                return False
            if mid == NAT_FRAMEOFDATA:
                return self._frame(parse_frame(payload, version), rx_wall, rx_mono)
            return False
        except NatNetProtocolError as exc:
            with self._lock:
                self._stats.malformed[exc.reason] += 1
                n = sum(self._stats.malformed.values())
            if n <= 5 or n % 1000 == 0:
                log.warning("NatNet: dropped a malformed packet from %s (%s); %d so far", addr[0], exc, n)
            return False
        except Exception as exc:  # anything else a packet could provoke: dropped, counted, logged
            with self._lock:
                self._stats.malformed["error"] += 1
            log.warning("NatNet: dropped a packet from %s: %r", addr[0], exc)
            return False

    def _frame(self, data: FrameOfData, rx_wall: float, rx_mono: float) -> bool:
        restarted = False
        last = self._last_number
        if last is not None and data.frame_number <= last:
            if data.frame_number == last:
                with self._lock:
                    self._stats.repeated += 1
                return False
            if rx_mono - self._last_frame_mono < self.restart_after_s:
                with self._lock:
                    self._stats.stale += 1
                return False
            restarted = True
            with self._lock:
                self._stats.restarts += 1
            log.info("NatNet: frame numbers restarted (%d after %d)", data.frame_number, last)
        self._last_number = data.frame_number
        self._last_frame_mono = rx_mono
        if data.models_changed and (self._modeldef_answered or rx_mono - self._last_modeldef_request >= 1.0):
            self._request_modeldef(rx_mono)
        latency = None
        s = self.server
        if s is not None and s.clock_hz and data.stamp_transmit and data.stamp_exposure:
            dt = (data.stamp_transmit - data.stamp_exposure) / s.clock_hz
            if 0.0 <= dt < 1.0:
                latency = dt
        frame = MocapFrame(data, rx_wall, rx_mono, latency, restarted)
        with self._lock:
            self._stats.frames += 1
            listeners = list(self._frame_listeners)
        for cb in listeners:
            try:
                cb(frame)
            except Exception:
                with self._lock:
                    self._stats.listener_errors += 1
                log.exception("NatNet frame listener failed")
        return True


__all__ = [
    "ClientStats",
    "FrameOfData",
    "MocapFrame",
    "NatNetClient",
    "NatNetProtocolError",
    "RigidBodyData",
    "ServerInfo",
    "parse_frame",
    "parse_modeldef",
    "parse_server_info",
    "split_packet",
]
