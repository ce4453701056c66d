"""A UDP relay between PX4 and a MAVLink client that a test controls: cut, restore, drop
chosen MAVLink messages.

Side A binds the address the vehicle sends to (PX4's API link: ``127.0.0.1:14540+N``) and answers
whoever last sent to it; side B sends from an ephemeral port to the client's address (e.g. our
MAVSDK on ``udpin://127.0.0.1:R``) and relays the client's answers back through side A. A cut drops
everything in both directions, as a radio link that fails would; :meth:`UdpRelay.restore` lets it
through again.

Filtering works on MAVLink frames, not datagrams: PX4 packs several messages into one UDP
datagram, so a datagram is split into frames (:func:`split_frames`, v1 and v2, signed or not),
the dropped ones removed and the rest sent on.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

V1_MAGIC = 0xFE
V2_MAGIC = 0xFD
V2_SIGNED = 0x01
COMMAND_ACK = 77


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink frames of a datagram, in order. Bytes that do not start a frame, and a
    truncated last frame, are kept as one opaque chunk each (passed on unchanged)."""
    out: list[bytes] = []
    i = 0
    junk_start: int | None = None
    n = len(data)
    while i < n:
        magic = data[i]
        size = 0
        if magic == V2_MAGIC and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & V2_SIGNED else 0)
        elif magic == V1_MAGIC and i + 2 <= n:
            size = 8 + data[i + 1]
        if size and i + size <= n:
            if junk_start is not None:
                out.append(data[junk_start:i])
                junk_start = None
            out.append(data[i : i + size])
            i += size
            continue
        if junk_start is None:
            junk_start = i
        i += 1
    if junk_start is not None:
        out.append(data[junk_start:])
    return out


def frame_msgid(frame: bytes) -> int | None:
    """The message id of a MAVLink frame, or None if ``frame`` is not one."""
    if len(frame) >= 12 and frame[0] == V2_MAGIC:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 8 and frame[0] == V1_MAGIC:
        return frame[5]
    return None


@dataclass
class RelayCounters:
    to_client: int = 0  # datagrams A -> B
    to_vehicle: int = 0  # datagrams B -> A
    dropped_cut: int = 0  # datagrams dropped while cut
    dropped_frames: int = 0  # frames removed by the filter


class UdpRelay:
    """See the module docstring. Thread-safe; ``start()`` runs it on a daemon thread."""

    def __init__(self, listen: tuple[str, int], forward_to: tuple[str, int]) -> None:
        self.listen = listen
        self.forward_to = forward_to
        self.counters = RelayCounters()
        self._lock = threading.Lock()
        self._cut = False
        self._restore_timer: threading.Timer | None = None
        self._drop_to_client: set[int] = set()
        self._delay_to_client: dict[int, float] = {}
        self._vehicle_peer: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.a.bind(listen)
        except OSError:
            self.a.close()
            raise
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.a.setblocking(False)
        self.b.setblocking(False)

    # --------------------------------------------------------------- control

    @property
    def is_cut(self) -> bool:
        with self._lock:
            return self._cut

    def cut(self) -> None:
        self._set_cut(True)

    def restore(self) -> None:
        self._set_cut(False)

    def _set_cut(self, cut: bool) -> None:
        with self._lock:
            self._cut = cut
            if self._restore_timer is not None:
                self._restore_timer.cancel()
                self._restore_timer = None

    def cut_for(self, wall_s: float) -> None:
        """Cut now and restore after ``wall_s`` wall-clock seconds."""
        self.cut()
        t = threading.Timer(wall_s, self.restore)
        t.daemon = True
        with self._lock:
            self._restore_timer = t
        t.start()

    def drop_to_client(self, msgids: Iterable[int]) -> None:
        """Remove frames with these message ids on the way to the client (empty: none)."""
        with self._lock:
            self._drop_to_client = set(msgids)

    def delay_to_client(self, msgid: int, wall_s: float | None) -> None:
        """Hold datagrams carrying ``msgid`` for ``wall_s`` before passing them (None: no delay)."""
        with self._lock:
            if wall_s is None:
                self._delay_to_client.pop(msgid, None)
            else:
                self._delay_to_client[msgid] = wall_s

    # --------------------------------------------------------------- running

    def start(self) -> UdpRelay:
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            if self._restore_timer is not None:
                self._restore_timer.cancel()
        if self._thread is not None:
            self._thread.join(2.0)
        self.a.close()
        self.b.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.a, self.b], [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in ready:
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break  # ICMP port unreachable from an earlier send
                    if s is self.a:
                        self._from_vehicle(data, addr)
                    else:
                        self._from_client(data)

    def _from_vehicle(self, data: bytes, addr: tuple[str, int]) -> None:
        with self._lock:
            self._vehicle_peer = addr
            if self._cut:
                self.counters.dropped_cut += 1
                return
            drop = set(self._drop_to_client)
            delays = dict(self._delay_to_client)
        if drop or delays:
            frames = split_frames(data)
            kept = [f for f in frames if frame_msgid(f) not in drop]
            with self._lock:
                self.counters.dropped_frames += len(frames) - len(kept)
            if not kept:
                return
            data = b"".join(kept)
            ids = [frame_msgid(f) for f in kept]
            delay = max((delays.get(i, 0.0) for i in ids if i is not None), default=0.0)
            if delay > 0:
                t = threading.Timer(delay, self._send_client, (data,))
                t.daemon = True
                t.start()
                return
        self._send_client(data)

    def _send_client(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            self.b.sendto(data, self.forward_to)
            with self._lock:
                self.counters.to_client += 1

    def _from_client(self, data: bytes) -> None:
        with self._lock:
            peer = self._vehicle_peer
            if self._cut:
                self.counters.dropped_cut += 1
                return
        if peer is None:
            return  # the vehicle has not spoken yet: nowhere to send
        with contextlib.suppress(OSError):
            self.a.sendto(data, peer)
            with self._lock:
                self.counters.to_vehicle += 1


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate()`` (for thread-side checks in tests) until true or raise."""
    deadline = time.monotonic() + timeout_s
    ev = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not {what} within {timeout_s:g} s")
        ev.wait(0.02)
