"""A second MAVLink client, as QGroundControl or the safety pilot would be: pymavlink over UDP to
PX4's ground-station link (``udpout`` to ``127.0.0.1:18570+N``; PX4 answers the address that
talks to it), or ``udpin`` for a vehicle that sends to us (the built-in simulator).

It reads PX4's HEARTBEAT (flight mode, armed) and records every mode it sees, sends commands
and waits for their COMMAND_ACK, sets parameters with PX4's encoding (integers bytewise in the
float field) and checks the PARAM_VALUE echo, and can stream MANUAL_CONTROL as a joystick
(PX4 refuses the pilot's manual modes, e.g. POSCTL, without stick input).

PX4's UDP links send only to the first client they hear from, for the rest of PX4's run: use one
client per PX4 on its ground-station port (a second one can send commands but hears nothing).

``heartbeat=False`` makes it a silent observer: PX4 counts a ground station by its heartbeats, so
an observer does not keep PX4's data link alive while a test cuts the API link.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from pymavlink.dialects.v20 import common as mav

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.px4_modes import MODE_TO_PX4, decode_custom_mode

T = TypeVar("T")

INT_TYPES = {
    mav.MAV_PARAM_TYPE_UINT8,
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_UINT16,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_UINT32,
    mav.MAV_PARAM_TYPE_INT32,
}


def encode_param(value: float, ptype: int) -> float:
    """The float field PX4 expects for a parameter of ``ptype`` (bytewise for integers)."""
    if ptype in INT_TYPES:
        return float(struct.unpack("<f", struct.pack("<i", round(value)))[0])
    return float(value)


def decode_param(raw: float, ptype: int) -> float:
    if ptype in INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


@dataclass
class ParamValue:
    name: str
    raw: float
    ptype: int


class _Out:
    def __init__(self, gcs: MavlinkGcs) -> None:
        self.gcs = gcs

    def write(self, buf: bytes) -> None:
        self.gcs._write(buf)


class MavlinkGcs:
    """See the module docstring. ``url``: ``udpout:HOST:PORT`` or ``udpin:HOST:PORT``."""

    def __init__(
        self,
        url: str,
        target_system: int,
        *,
        source_system: int = 255,
        source_component: int = mav.MAV_COMP_ID_MISSIONPLANNER,
        heartbeat: bool = True,
    ) -> None:
        kind, _, rest = url.replace("://", ":").partition(":")
        host, _, port = rest.rpartition(":")
        if kind not in ("udpout", "udpin") or not host or not port.isdigit():
            raise ValueError(f"{url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        self.target_system = target_system
        self.heartbeat = heartbeat
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer: tuple[str, int] | None
        if kind == "udpin":
            self.sock.bind((host, int(port)))
            self.peer = None
        else:
            self.sock.bind(("127.0.0.1", 0))
            self.peer = (host, int(port))
        self.sock.settimeout(0.1)
        self._send_lock = threading.Lock()
        self.mav = mav.MAVLink(_Out(self), srcSystem=source_system, srcComponent=source_component)
        self._rx = mav.MAVLink(None)
        self._rx.robust_parsing = True
        self._cond = threading.Condition()
        self.modes: list[tuple[float, FlightMode]] = []  # (monotonic time, mode) at each change
        self.armed: bool | None = None
        self.last_heartbeat: float | None = None
        self.status_texts: list[str] = []
        self._acks: list[tuple[int, int]] = []
        self._params: dict[str, ParamValue] = {}
        self._manual: tuple[int, int, int, int] | None = None
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._reader, name="gcs-rx", daemon=True),
            threading.Thread(target=self._ticker, name="gcs-tx", daemon=True),
        ]

    # --------------------------------------------------------------- lifecycle

    def start(self) -> MavlinkGcs:
        """Start the reader and the heartbeat/joystick threads (again: no-op)."""
        if self._threads[0].is_alive() or self._stop.is_set():
            return self
        for t in self._threads:
            t.start()
        if not self.heartbeat:
            # PX4 answers whoever talks to it: say something that is not a heartbeat.
            self.request_message(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(2.0)
        self.sock.close()

    def __enter__(self) -> MavlinkGcs:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------- wire

    def _write(self, buf: bytes) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(OSError):
            self.sock.sendto(buf, self.peer)

    def send(self, msg: mav.MAVLink_message) -> None:
        with self._send_lock:
            self.mav.send(msg)

    def _ticker(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                self.send(
                    self.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                )
                next_hb = now + 1.0
            manual = self._manual
            if manual is not None:
                self.send(self.mav.manual_control_encode(self.target_system, *manual, 0))
            self._stop.wait(0.05)  # 20 Hz, as a joystick through QGC

    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if self.peer is None:
                self.peer = addr
            for m in self._rx.parse_buffer(data) or []:
                self._handle(m)

    def _handle(self, m: mav.MAVLink_message) -> None:
        if m.get_srcSystem() != self.target_system:
            return
        t = m.get_type()
        with self._cond:
            if t == "HEARTBEAT" and m.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1:
                self.last_heartbeat = time.monotonic()
                self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                mode = decode_custom_mode(m.custom_mode)
                if not self.modes or self.modes[-1][1] != mode:
                    self.modes.append((time.monotonic(), mode))
            elif t == "COMMAND_ACK":
                self._acks.append((m.command, m.result))
            elif t == "PARAM_VALUE":
                name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode()
                self._params[name] = ParamValue(name, m.param_value, m.param_type)
            elif t == "STATUSTEXT":
                text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
                self.status_texts.append(text.rstrip("\x00"))
            else:
                return
            self._cond.notify_all()

    def _wait(self, predicate: Callable[[], T | None], timeout_s: float, what: str) -> T:
        """Wait (on received messages) until ``predicate()`` is not None and return it."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                value = predicate()
                if value is not None:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{what}: nothing within {timeout_s:g} s")
                self._cond.wait(left)

    def _retry(self, send: Callable[[int], None], predicate: Callable[[], T | None], timeout_s: float, what: str) -> T:
        """Send (attempt number as argument), wait up to 1 s for an answer, resend until ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        attempt = 0
        while True:
            send(attempt)
            try:
                return self._wait(predicate, min(1.0, max(0.05, deadline - time.monotonic())), what)
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"{what}: no answer within {timeout_s:g} s") from None
            attempt = min(attempt + 1, 255)

    # --------------------------------------------------------------- state

    @property
    def mode(self) -> FlightMode | None:
        with self._cond:
            return self.modes[-1][1] if self.modes else None

    def modes_since(self, t: float) -> list[FlightMode]:
        with self._cond:
            return [m for (tm, m) in self.modes if tm >= t]

    def wait_heartbeat(self, timeout_s: float = 20.0) -> float:
        return self._wait(lambda: self.last_heartbeat, timeout_s, "vehicle heartbeat")

    def wait_disarmed(self, timeout_s: float) -> None:
        self._wait(lambda: True if self.armed is False else None, timeout_s, "disarmed")

    def wait_mode(self, modes: set[FlightMode], timeout_s: float, since: float | None = None) -> FlightMode:
        """The first of ``modes`` seen (since the monotonic time ``since``, default: now)."""
        t0 = time.monotonic() if since is None else since

        def seen() -> FlightMode | None:
            return next((m for (tm, m) in self.modes if tm >= t0 and m in modes), None)

        return self._wait(seen, timeout_s, f"mode in {sorted(modes)}")

    # --------------------------------------------------------------- commands

    def command_long(self, command: int, params: tuple[float, ...] = (), timeout_s: float = 5.0) -> int:
        """Send COMMAND_LONG (resent with a rising confirmation, as a GCS does) and return the
        MAV_RESULT of its final ack."""
        p = (list(params) + [0.0] * 7)[:7]
        with self._cond:
            start = len(self._acks)

        def result() -> int | None:
            return next((r for c, r in self._acks[start:] if c == command and r != mav.MAV_RESULT_IN_PROGRESS), None)

        return self._retry(
            lambda n: self.send(self.mav.command_long_encode(self.target_system, 1, command, n, *p)),
            result,
            timeout_s,
            f"command {command}",
        )

    def set_mode(self, mode: FlightMode, timeout_s: float = 5.0) -> int:
        """DO_SET_MODE to a PX4 mode (what QGC's mode menu and an RC mode switch do)."""
        main, sub = MODE_TO_PX4[mode]
        return self.command_long(
            mav.MAV_CMD_DO_SET_MODE, (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)), timeout_s
        )

    def request_message(self, msgid: int) -> None:
        self.send(
            self.mav.command_long_encode(self.target_system, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, msgid, 0, 0, 0, 0, 0, 0)
        )

    def inject_failure(self, unit: int, failure_type: int, instance: int = 0, timeout_s: float = 5.0) -> int:
        """MAV_CMD_INJECT_FAILURE (PX4 needs SYS_FAILURE_EN = 1)."""
        return self.command_long(
            mav.MAV_CMD_INJECT_FAILURE, (float(unit), float(failure_type), float(instance)), timeout_s
        )

    # --------------------------------------------------------------- parameters

    def param_get(self, name: str, timeout_s: float = 5.0) -> ParamValue:
        with self._cond:
            self._params.pop(name, None)
        return self._retry(
            lambda _n: self.send(self.mav.param_request_read_encode(self.target_system, 1, name.encode(), -1)),
            lambda: self._params.get(name),
            timeout_s,
            f"parameter {name}",
        )

    def param_value(self, name: str, timeout_s: float = 5.0) -> float:
        p = self.param_get(name, timeout_s)
        return decode_param(p.raw, p.ptype)

    def param_set(self, name: str, value: float, timeout_s: float = 5.0) -> float:
        """Set ``name`` with its own type's encoding and return the value the vehicle echoes;
        raises ValueError if the echo differs."""
        ptype = self.param_get(name, timeout_s).ptype
        raw = encode_param(value, ptype)
        with self._cond:
            self._params.pop(name, None)
        echo = self._retry(
            lambda _n: self.send(self.mav.param_set_encode(self.target_system, 1, name.encode(), raw, ptype)),
            lambda: self._params.get(name),
            timeout_s,
            f"PARAM_SET {name}",
        )
        got = decode_param(echo.raw, echo.ptype)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise ValueError(f"parameter {name}: set {value}, vehicle reports {got}")
        return got

    # --------------------------------------------------------------- sticks

    def sticks(self, x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> None:
        """Stream MANUAL_CONTROL at 20 Hz (x pitch, y roll, r yaw in -1000..1000; z throttle
        0..1000, 500 = centred for POSCTL)."""
        self._manual = (x, y, z, r)

    def release_sticks(self) -> None:
        self._manual = None
