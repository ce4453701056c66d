"""The real servo backend: Dynamixel Protocol 2.0 through dynamixel-sdk (classic API).

Same code for the U2D2 on ``/dev/ttyUSB0`` and for the emulator on a pty.

Threading
    One owner thread per bus does all port I/O (a queue of jobs; each coroutine awaits a future),
    so the asyncio loop never blocks on the serial port and nothing else touches it. The SDK's
    ``PortHandler`` busy-spins in Python while it waits for a reply; :class:`SelectPortHandler`
    replaces that wait by ``select()`` on the port's fd up to the packet deadline (the benchmark
    measures the CPU difference).

Reads
    One transaction per cycle (pipelined in a stream: the reply is taken at the next cycle,
    see :meth:`DynamixelBus._stream_cycles`): a sync read or a fast sync read (``read_mode``,
    default from the profile: ``auto`` probes the fast one at :meth:`~DynamixelBus.configure`
    and keeps it if every servo answers it well, else falls back to sync; see
    :meth:`DynamixelBus._choose_read_mode`) of a 18-byte block at Indirect Data (208).
    ``configure`` points the servo's Indirect Addresses at Hardware Error Status (70), Torque
    Enable (64), Moving (122), Present Current, Velocity, Position, Input Voltage, Temperature,
    and a canary (:data:`control_table.STATE_MAP`), so
    register 70 comes **in the same transaction** as the positions. The alert bit (0x80) is taken
    from each status packet's error byte, which the stock ``GroupSyncRead`` drops: we issue the
    sync read with the SDK's ``syncReadTx`` and take each status packet with ``readRx`` (which
    returns the error byte), or parse the fast reply ourselves. Signed items (current, velocity,
    position) are converted from two's complement. The canary is the low byte of Indirect
    Address 1 (reads 70 while the map is in place): a servo that lost its RAM behind our back (a
    power cycle) is noticed at the next read, re-configured, and its multi-turn offset restored
    from the last position read (best effort; logged).

Multi-turn restore
    A REBOOT folds Present Position into one turn (the turn count is RAM on the servo). We read
    Present Position before the reboot and after it, compute ``turns = round((before − after) /
    4096)`` and keep the result as a per-servo *software* offset (``offset_ticks``), added to every
    position read and subtracted from every goal written. Not Homing Offset (20): that is EEPROM
    (wear, written only with torque off, ±255 turns) and would survive a power cycle that the
    restore logic does not know about.

Errors and retries
    A failed read is retried ``retries`` times (after draining late bytes). Then: a servo that
    does not answer a ping → :class:`ServoMissing` naming its id and role; otherwise
    :class:`BusTimeout` / :class:`BusCorrupt`. Status errors during configure/writes raise
    :class:`BusError` with the servo's error text; a servo in alert refusing torque raises
    :class:`ServoHardwareError`. ``read_states`` never raises for a hardware error: the bits are in
    each :class:`ServoReading` so the caller sees all five servos.

Bus watchdog
    ``configure`` writes Bus Watchdog (98) from the profile. If the servo heard nothing for longer
    than that, it stops and refuses goal writes. Register 98 is in the state block, so every read
    sees a trip (``ServoReading.watchdog_tripped``) even when the host's own clock says it was not
    quiet (USB latency, a late write); and a ``write_goals`` after a gap of more than half the
    watchdog reads 98 itself. Either way the tripped servos are re-armed (write 0, then the value)
    before the goals are written; servos re-armed that way are reported as tripped by the next
    read (``watchdog_tripped`` means "tripped since the last read": they stood still meanwhile).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import os
import queue
import select
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import dynamixel_sdk as sdk
import serial
from dynamixel_sdk import port_handler as sdk_port_handler

from tiltx_mission.profile import SERVO_ROLES, ReadMode, Servos
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import (
    BusCorrupt,
    BusError,
    BusTimeout,
    CycleResult,
    ServoBus,
    ServoHardwareError,
    ServoInfo,
    ServoMissing,
    ServoReading,
    StopAfter,
)

log = logging.getLogger(__name__)
T = TypeVar("T")
PING_STATUS_LEN = 14  # a ping's status packet: header 4, id, length 2, 0x55, error, 3 parameters, CRC 2
CONFIGURE_PING_RETRIES = 2  # pings again of a servo silent at configure before it counts as missing
GOAL_RESEND_S = 0.2  # goals equal to the last ones written go out again at least this often
FAST_FALLBACK_LIMIT = 3  # auto mode: fast reads that failed where a sync retry worked, before sync for good

EXTENDED_RANGE_TICKS = 1_048_575
WRITE_TIMEOUT_S = 0.1  # a packet that the OS cannot take within this is a TX failure


SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


def latency_timer_path(port: str) -> Path:
    """Where Linux keeps the FTDI latency timer of ``port`` (symlinks resolved)."""
    return SYSFS_USB_SERIAL / Path(os.path.realpath(port)).name / "latency_timer"


def read_latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer of a USB serial port (Linux sysfs), or None (pty, other OS)."""
    try:
        path = latency_timer_path(port)
    except OSError:
        return None
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


class SelectPortHandler(sdk.PortHandler):
    """``PortHandler`` that sleeps in ``select()`` until bytes arrive or the packet deadline
    passes, instead of spinning. Packet timeouts use ``latency_timer_ms`` (the SDK hard-codes
    16 ms) plus ``extra_timeout_ms`` (return delays of a group read)."""

    def __init__(self, port_name: str, latency_timer_ms: float = sdk_port_handler.LATENCY_TIMER) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = float(latency_timer_ms)
        self.extra_timeout_ms = 0.0
        self.low_latency = False
        self.waits = 0
        self._rx = bytearray()  # read from the OS, not yet asked for by the SDK

    def setupPort(self, cflag_baud: int) -> bool:
        ok = bool(super().setupPort(cflag_baud))
        # FTDI low-latency flag: a real ttyUSB accepts it, a pty raises (ENOTTY). Guarded.
        try:
            self.ser.set_low_latency_mode(True)
            self.low_latency = True
        except (ValueError, OSError, AttributeError, NotImplementedError):
            self.low_latency = False
        return ok

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0 + self.extra_timeout_ms
        )

    def clearPort(self) -> None:
        self._rx.clear()
        super().clearPort()

    def readPort(self, length: int) -> bytes:
        """At most ``length`` bytes. What the OS has is read in one go and kept: the status
        packets of a sync read come back to back, and the SDK asks for each in two or more
        pieces (header, then the rest) — one ``read()`` serves several of those asks."""
        buf = self._rx
        if len(buf) < length:
            self._fill()
            if not buf:
                remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
                if remaining_ms <= 0:
                    return b""
                self.waits += 1
                select.select([self.ser.fd], [], [], remaining_ms / 1000.0 + 0.0002)
                self._fill()
        out = bytes(buf[:length])
        del buf[:length]
        return out

    def _fill(self) -> None:
        with contextlib.suppress(BlockingIOError):
            self._rx += os.read(self.ser.fd, 4096)

    def writePort(self, packet: list[int] | bytes) -> int:
        """``os.write`` on the port's fd; bytes written. pyserial's ``write`` follows every write
        with a ``select()`` for writability even when all of it went out; this waits only when
        the OS buffer is full, at most ``WRITE_TIMEOUT_S`` (then the SDK reports a TX failure)."""
        data = memoryview(bytes(packet))
        fd = self.ser.fd
        sent = 0
        deadline = None
        while sent < len(data):
            try:
                sent += os.write(fd, data[sent:])
            except BlockingIOError:
                now = time.monotonic()
                deadline = now + WRITE_TIMEOUT_S if deadline is None else deadline
                if now >= deadline:
                    break
                select.select([], [fd], [], deadline - now)
            except OSError as exc:  # the adapter went away (EIO): what pyserial raises
                raise serial.SerialException(f"write failed: {exc}") from exc
        return sent


class _Owner:
    """The one thread that owns the port: runs submitted jobs in order.

    A job from a coroutine resolves an asyncio future straight from this thread with
    ``loop.call_soon_threadsafe`` (one hop back to the loop, fewer than ``wrap_future``'s two);
    a job from plain code resolves a ``concurrent.futures.Future``."""

    def __init__(self, name: str) -> None:
        self._q: queue.SimpleQueue[tuple[Any, Callable[..., Any], tuple[Any, ...], Any] | None]
        self._q = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            fut, fn, args, loop = item
            if loop is None:
                if not fut.set_running_or_notify_cancel():
                    continue
                try:
                    fut.set_result(fn(*args))
                except BaseException as exc:
                    fut.set_exception(exc)
                continue
            if fut.cancelled():  # the awaiting coroutine went away before the job started
                continue
            try:
                result = fn(*args)
            except BaseException as exc:
                with contextlib.suppress(RuntimeError):  # loop closed
                    loop.call_soon_threadsafe(_resolve, fut, None, exc)
            else:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(_resolve, fut, result, None)

    def submit(self, fn: Callable[..., T], *args: Any) -> concurrent.futures.Future[T]:
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        self._q.put((fut, fn, args, None))
        return fut

    def submit_async(self, fn: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[T] = loop.create_future()
        self._q.put((fut, fn, args, loop))
        return fut

    def stop(self) -> None:
        self._q.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)


def _resolve(fut: asyncio.Future[Any], result: Any, exc: BaseException | None) -> None:
    if fut.done():
        return
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(result)


class DynamixelBus(ServoBus):
    """Five XL330-M288-T on one Protocol 2.0 port (see the module docstring)."""

    def __init__(
        self,
        port: str,
        servos: Servos,
        baud: int | None = None,
        *,
        latency_timer_ms: float | None = None,
        read_mode: ReadMode | None = None,
        retries: int = 2,
        scan_timeout_ms: float | None = None,
        port_class: type[sdk.PortHandler] | None = None,
    ) -> None:
        self.port_name = port
        self.servos = servos
        self.baud = int(baud if baud is not None else servos.baud)
        self.ids: tuple[int, ...] = servos.ids
        self.roles: dict[int, str] = {servos.axis(r).id: r for r in SERVO_ROLES}
        self.read_mode_requested: ReadMode = read_mode or servos.read_mode
        self.read_mode: Literal["sync", "fast"] = "fast" if self.read_mode_requested == "fast" else "sync"
        """The read in use: ``auto`` is sync until :meth:`configure` found the fast one works."""
        self._fast_fallbacks = 0
        self._sent_goals: dict[int, int] | None = None  # the last goal sync write, until any other write
        self._sent_at = 0.0
        self.retries = max(0, int(retries))
        self._latency_arg = latency_timer_ms
        self.latency_timer_ms: float = 16.0
        self._scan_timeout_ms = scan_timeout_ms
        self._port_class = port_class  # None: SelectPortHandler; the benchmark compares the stock one
        self.offset_ticks: dict[int, int] = {i: 0 for i in self.ids}
        self.stats: dict[str, int] = {"transactions": 0, "retries": 0, "timeouts": 0, "corrupt": 0, "watchdog_rearm": 0}
        self._owner: _Owner | None = None
        self._port: Any = None  # SelectPortHandler (or the stock PortHandler for comparison)
        self._ph = sdk.PacketHandler(2.0)
        self._last_tx = 0.0
        self._last_raw: dict[int, int] = {}
        self._ping_corrupt = False
        self._mapped: set[int] = set()  # servos whose indirect addresses hold our state map
        self._tripped: set[int] = set()  # bus watchdog tripped in the last state read
        # re-armed after a trip no state read has shown (found at a write after a quiet line):
        # the next read reports them as tripped, so the caller knows they stood still meanwhile
        self._rearmed_unread: set[int] = set()

    # ---- plumbing -------------------------------------------------------------------------
    async def _call(self, fn: Callable[..., T], *args: Any) -> T:
        if self._owner is None:
            raise BusError(f"bus on {self.port_name} is not open")
        return await self._owner.submit_async(fn, *args)

    def call_sync(self, fn: Callable[..., T], *args: Any, timeout: float = 10.0) -> T:
        """Run ``fn`` on the owner thread from non-async code and wait for it."""
        if self._owner is None:
            raise BusError(f"bus on {self.port_name} is not open")
        return self._owner.submit(fn, *args).result(timeout)

    def role(self, dxl_id: int) -> str:
        return self.roles.get(dxl_id, f"id {dxl_id}")

    def _name(self, dxl_id: int) -> str:
        r = self.roles.get(dxl_id)
        return f"servo {dxl_id} ({r})" if r else f"servo {dxl_id}"

    @property
    def port_handler(self) -> Any:
        if self._port is None:
            raise BusError(f"bus on {self.port_name} is not open")
        return self._port

    # ---- lifecycle ------------------------------------------------------------------------
    async def open(self) -> None:
        if self._owner is not None:
            return
        self._owner = _Owner(f"dxl-bus:{self.port_name}")
        try:
            await self._call(self._open)
        except BaseException:
            self._owner.stop()
            self._owner = None
            raise

    def _open(self) -> None:
        lat = self._latency_arg
        if lat is None:
            lat = read_latency_timer_ms(self.port_name)
        self.latency_timer_ms = float(lat if lat is not None else sdk_port_handler.LATENCY_TIMER)
        if self._port_class is None or self._port_class is SelectPortHandler:
            port = SelectPortHandler(self.port_name, self.latency_timer_ms)
        else:
            port = self._port_class(self.port_name)
        port.extra_timeout_ms = len(self.ids) * 0.5  # up to 500 µs return delay per status packet
        port.baudrate = self.baud
        try:
            ok = port.openPort()
        except Exception as exc:
            raise BusError(f"cannot open servo port {self.port_name}: {exc}") from exc
        if not ok:
            raise BusError(f"cannot open servo port {self.port_name} at {self.baud} baud")
        self._port = port
        self._last_tx = time.monotonic()

    async def close(self) -> None:
        if self._owner is None:
            return
        try:
            await self._call(self._close)
        finally:
            self._owner.stop()
            self._owner = None

    def _close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.closePort()
        self._port = None

    async def __aenter__(self) -> DynamixelBus:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def set_baud(self, baud: int) -> None:
        """Reopen the port at another baud (after writing the servos' Baud Rate)."""
        await self._call(self._set_baud, int(baud))

    def _set_baud(self, baud: int) -> None:
        if not self.port_handler.setBaudRate(baud):
            raise BusError(f"{self.port_name}: cannot set {baud} baud")
        self.baud = baud

    # ---- low-level helpers (owner thread) ---------------------------------------------------
    def _check(self, dxl_id: int, result: int, error: int, what: str) -> None:
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result == sdk.COMM_RX_TIMEOUT:
            self.stats["timeouts"] += 1
            raise BusTimeout(f"{self._name(dxl_id)}: no reply to {what}")
        if result == sdk.COMM_RX_CORRUPT:
            self.stats["corrupt"] += 1
            raise BusCorrupt(f"{self._name(dxl_id)}: corrupt reply to {what}")
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"{self._name(dxl_id)}: {what}: {self._ph.getTxRxResult(result)}")
        num = error & 0x7F
        if num:
            raise BusError(f"{self._name(dxl_id)}: {what} refused: {proto.ERROR_NAMES.get(num, f'error {num}')}")

    def _retrying(self, fn: Callable[[], T]) -> T:
        last: BusError | None = None
        for attempt in range(1 + self.retries):
            self.port_handler.is_using = False  # the SDK flag can stay set after a failure
            try:
                return fn()
            except (BusTimeout, BusCorrupt) as exc:
                last = exc
                if attempt < self.retries:
                    self.stats["retries"] += 1
                self._drain()
        assert last is not None
        raise last

    def _drain(self) -> None:
        """Discard late bytes until the line has been quiet for a latency period or two."""
        port = self.port_handler
        fd = port.ser.fd
        quiet = (2.0 * self.latency_timer_ms + 3.0) / 1000.0
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], quiet)
            if not r:
                break
            with contextlib.suppress(BlockingIOError):
                os.read(fd, 4096)
        port.clearPort()  # and what the port handler had read ahead

    def _read(self, dxl_id: int, address: int, size: int) -> int:
        data, result, error = self._ph.readTxRx(self.port_handler, dxl_id, address, size)
        self._check(dxl_id, result, error, f"read {address}/{size}")
        return int.from_bytes(bytes(data[:size]), "little")

    def _write(self, dxl_id: int, address: int, size: int, value: int) -> int:
        """Write and return the status error byte (alert bit included)."""
        self._sent_goals = None  # torque, a goal, a re-armed watchdog...: the next goals go out
        data = list(ct.to_unsigned(value, size).to_bytes(size, "little"))
        result, error = self._ph.writeTxRx(self.port_handler, dxl_id, address, size, data)
        self._check(dxl_id, result, error, f"write {address}={value}")
        return int(error)

    def _read_item(self, dxl_id: int, name: str) -> int:
        it = ct.BY_NAME[name]
        try:
            raw = self._retrying(lambda: self._read(dxl_id, it.address, it.size))
        except BusTimeout as exc:  # one servo, no reply after the retries: it is missing
            raise ServoMissing([dxl_id], f"{self._missing_text([dxl_id])} (reading {name})") from exc
        return ct.to_signed(raw, it.size) if it.signed else raw

    def _write_item(self, dxl_id: int, name: str, value: int) -> int:
        it = ct.BY_NAME[name]
        try:
            return self._retrying(lambda: self._write(dxl_id, it.address, it.size, value))
        except BusTimeout as exc:
            raise ServoMissing([dxl_id], f"{self._missing_text([dxl_id])} (writing {name})") from exc

    def _answers(self, dxl_id: int, timeout_ms: float | None = None) -> bool:
        """Whether anything (even a corrupt packet) answers a ping: absent vs. a bad line."""
        self._ping_corrupt = False
        return self._ping(dxl_id, timeout_ms) is not None or self._ping_corrupt

    def _ping(self, dxl_id: int, timeout_ms: float | None = None) -> ServoInfo | None:
        port = self.port_handler
        port.is_using = False
        tx = [0] * 10
        tx[sdk.protocol2_packet_handler.PKT_ID] = dxl_id
        tx[5], tx[6], tx[7] = 3, 0, sdk.INST_PING
        result = self._ph.txPacket(port, tx)
        if result != sdk.COMM_SUCCESS:
            port.is_using = False
            return None
        if timeout_ms is None:
            port.setPacketTimeout(14)
        else:
            port.setPacketTimeoutMillis(timeout_ms)
        while True:
            rx, result = self._ph.rxPacket(port, False)
            # the ping's own status packet: that servo's, with the model and firmware (3 bytes of
            # parameters). Another packet of that servo — a late reply to an earlier instruction,
            # a REBOOT's status without parameters — is skipped.
            if result != sdk.COMM_SUCCESS or (rx[4] == dxl_id and len(rx) >= PING_STATUS_LEN):
                break
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            if result == sdk.COMM_RX_CORRUPT:
                self._ping_corrupt = True
                self._drain()
            return None
        model = rx[9] | rx[10] << 8
        return ServoInfo(id=dxl_id, model_number=model, firmware=rx[11])

    # ---- scan / configure ---------------------------------------------------------------------
    def scan_timeout_ms(self) -> float:
        if self._scan_timeout_ms is not None:
            return self._scan_timeout_ms
        wire_ms = (10 + 14) * 10_000.0 / self.baud  # ping + its status packet on the wire
        return wire_ms + 0.5 + 2.0 * self.latency_timer_ms + 3.0

    async def scan(self, ids: Iterable[int] | None = None) -> list[ServoInfo]:
        targets = list(range(0, 253) if ids is None else ids)
        return await self._call(self._scan, targets)

    def _scan(self, ids: list[int]) -> list[ServoInfo]:
        found = []
        t = self.scan_timeout_ms()
        for i in ids:
            info = self._ping(i, t) or self._ping(i, t)  # one retry: a corrupt reply is not absence
            if info is not None:
                found.append(info)
        return found

    async def configure(self) -> None:
        await self._call(self._configure)

    def desired_settings(self) -> dict[int, list[tuple[str, int]]]:
        """What ``configure`` writes to each servo: (item name, raw value), EEPROM first."""
        s = self.servos
        out: dict[int, list[tuple[str, int]]] = {}
        for role in SERVO_ROLES:
            ax = s.axis(role)
            limit_ma = round(ax.current_limit_ma)
            items = [
                ("return_delay_time", s.return_delay_us // 2),
                ("operating_mode", ax.mode.register_value),
                ("current_limit", limit_ma),
                ("status_return_level", 2),
                ("profile_acceleration", ct.rev_min2_to_accel_units(ax.profile_acceleration_rev_min2)),
                ("profile_velocity", ct.rev_min_to_velocity_units(ax.profile_velocity_rev_min)),
                ("goal_current", limit_ma),
                ("bus_watchdog", s.bus_watchdog_ms // 20),
            ]
            out[ax.id] = items
        return out

    def _configure(self) -> None:
        t = self.scan_timeout_ms() * 3
        missing = [i for i in self.ids if self._ping(i, t) is None]
        for _ in range(CONFIGURE_PING_RETRIES):  # a reply late or lost once is not a missing servo
            if not missing:
                break
            self._drain()
            missing = [i for i in missing if self._ping(i, t) is None]
        if missing:
            raise ServoMissing(missing, self._missing_text(missing))
        # Watchdogs off while we work through the servos one by one (a servo that hears nothing
        # for 100 ms while the others are configured would trip), on again at the end.
        for dxl_id in self.ids:
            self._write_item(dxl_id, "bus_watchdog", 0)  # clears a tripped watchdog as well
        for dxl_id, items in self.desired_settings().items():
            model = self._read_item(dxl_id, "model_number")
            if model != self.servos.model_number:
                raise BusError(
                    f"{self._name(dxl_id)} is model {model}, the profile expects {self.servos.model_number} "
                    "(XL330-M288-T)"
                )
            eeprom = [(n, v) for n, v in items if ct.BY_NAME[n].eeprom and self._read_item(dxl_id, n) != v]
            if eeprom:  # EEPROM is writable only with torque off; otherwise torque is left as it is
                self._write_item(dxl_id, "torque_enable", 0)
                for name, value in eeprom:
                    self._write_item(dxl_id, name, value)
            for name, value in items:
                if ct.BY_NAME[name].eeprom or name == "bus_watchdog":
                    continue
                self._write_item(dxl_id, name, value)
            self._ensure_map([dxl_id])
        self._choose_read_mode()
        watchdog = self.servos.bus_watchdog_ms // 20
        if watchdog:
            for dxl_id in self.ids:
                self._write_item(dxl_id, "bus_watchdog", watchdog)
        self._last_tx = time.monotonic()

    def _choose_read_mode(self) -> None:
        """``auto``: the fast sync read if :meth:`probe_fast_read` finds that every servo answers
        it, else the sync read."""
        if self.read_mode_requested != "auto":
            return
        why = self._probe_fast()
        ok = why is None
        self.read_mode = "fast" if ok else "sync"
        if ok:
            log.info("%s: the servos answer a fast sync read; using it", self.port_name)
        else:
            log.info("%s: no usable fast sync read (%s); using sync read", self.port_name, why)

    def _missing_text(self, ids: list[int]) -> str:
        names = ", ".join(self._name(i) for i in ids)
        return f"{names} not answering on {self.port_name} at {self.baud} baud"

    # ---- torque / goals / states ----------------------------------------------------------------
    async def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        await self._call(self._set_torque, bool(enabled), list(self.ids if ids is None else ids))

    def _set_torque(self, enabled: bool, ids: list[int]) -> None:
        for i in ids:
            if enabled:
                # hold where the shaft is: a stale Goal Position would make the servo jump
                raw = self._read_item(i, "present_position")
                self._write_item(i, "goal_position", raw)
            err = self._write_item(i, "torque_enable", 1 if enabled else 0)
            if enabled and err & proto.ERR_ALERT:
                bits = self._read_item(i, "hardware_error_status")
                if bits and self._read_item(i, "torque_enable") == 0:
                    raise ServoHardwareError(
                        i, bits, f"{self._name(i)} refuses torque: hardware error {ct.hw_error_text(bits)} (reboot it)"
                    )

    def _goal_ticks(self, dxl_id: int, rad: float) -> int:
        raw = ct.rad_to_ticks(rad) - self.offset_ticks.get(dxl_id, 0)
        if not -EXTENDED_RANGE_TICKS <= raw <= EXTENDED_RANGE_TICKS:
            raise ValueError(f"goal {rad:.3f} rad for {self._name(dxl_id)} is outside the servo's ±256 turns")
        return raw

    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        ticks = {i: self._goal_ticks(i, r) for i, r in goals_rad.items()}
        await self._call(self._write_goals, ticks)

    def _write_goals(self, ticks: dict[int, int]) -> None:
        """The goal sync write. Goals equal to the last ones written, with no other write since,
        are re-sent only every ``GOAL_RESEND_S`` (a sync write has no reply: a lost one is
        repaired by then): the arm at rest streams the same goals at 25 Hz, and its state read
        feeds the servos' bus watchdog as well as a write would (ROBOTIS: the watchdog counts
        every instruction packet). ``last_goal_write_s`` is then the cycle's time: those goals
        are the ones in effect."""
        self._maybe_rearm_watchdog()
        now = time.monotonic()
        if ticks == self._sent_goals and now - self._sent_at < GOAL_RESEND_S:
            self.stats["goal_writes_skipped"] = self.stats.get("goal_writes_skipped", 0) + 1
            self.last_goal_write_s = now
            return
        param: list[int] = []
        for i, raw in ticks.items():
            param.append(i)
            param += ct.to_unsigned(raw, 4).to_bytes(4, "little")
        self.port_handler.is_using = False
        # the SDK's sync write (what GroupSyncWrite.txPacket sends), without rebuilding its dict
        result = self._ph.syncWriteTxOnly(self.port_handler, ct.ADDR_GOAL_POSITION, 4, param, len(param))
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            self._sent_goals = None
            raise BusError(f"{self.port_name}: goal sync write failed: {self._ph.getTxRxResult(result)}")
        self.last_goal_write_s = self._sent_at = self._last_tx
        self._sent_goals = dict(ticks)

    def _maybe_rearm_watchdog(self) -> None:
        wd_s = self.servos.bus_watchdog_ms / 1000.0
        if wd_s <= 0:
            return
        if self._tripped:  # seen in the last state read: re-arm those now, no need to ask
            ids, self._tripped = sorted(self._tripped), set()
            self._rearm_watchdog(ids, known_tripped=True)
        if time.monotonic() - self._last_tx < 0.5 * wd_s:
            return
        self._rearm_watchdog(list(self.ids))

    def _rearm_watchdog(self, ids: list[int], known_tripped: bool = False) -> list[int]:
        """Re-arm those of ``ids`` whose bus watchdog tripped (write 0, then the value): read 98
        of each first, unless the state read already said so (``known_tripped``)."""
        rearmed = []
        value = self.servos.bus_watchdog_ms // 20
        for i in ids:
            try:
                if known_tripped or ct.to_signed(self._read_item(i, "bus_watchdog"), 1) < 0:
                    self._write_item(i, "bus_watchdog", 0)
                    self._write_item(i, "bus_watchdog", value)
                    rearmed.append(i)
            except BusError:
                continue  # a missing servo shows up in the next read
        if rearmed:
            if not known_tripped:
                self._rearmed_unread.update(rearmed)
            self.stats["watchdog_rearm"] += len(rearmed)
            log.warning("bus watchdog had tripped on %s; re-armed", rearmed)
        return rearmed

    async def clear_watchdog(self, ids: Iterable[int] | None = None) -> list[int]:
        """Re-arm servos whose bus watchdog tripped; returns their ids."""
        return await self._call(self._rearm_watchdog, list(self.ids if ids is None else ids))

    async def read_states(self) -> dict[int, ServoReading]:
        return await self._call(self._read_states)

    async def write_and_read(self, goals_rad: Mapping[int, float]) -> dict[int, ServoReading]:
        """One cycle in one owner-thread job: sync write of goals, then the state read."""
        ticks = {i: self._goal_ticks(i, r) for i, r in goals_rad.items()}
        return await self._call(self._write_and_read, ticks)

    def start_stream(
        self,
        cycles: Sequence[Mapping[int, float]],
        due_s: Sequence[float],
        stop: threading.Event,
        stop_after: StopAfter | None = None,
        late_s: float | None = None,
    ) -> asyncio.Future[list[CycleResult]]:
        """The whole stream as one owner-thread job (see :meth:`ServoBus.start_stream`): the
        thread waits for each cycle's time on ``stop``, so the event loop wakes once per stream,
        and a ``stop.set()`` ends the wait at once."""
        if self._owner is None:
            raise BusError(f"bus on {self.port_name} is not open")
        ticks = [{i: self._goal_ticks(i, r) for i, r in goals.items()} for goals in cycles]
        return self._owner.submit_async(self._stream_cycles, ticks, list(due_s), stop, stop_after, late_s)

    def _stream_cycles(
        self,
        ticks: list[dict[int, int]],
        due_s: list[float],
        stop: threading.Event,
        stop_after: StopAfter | None,
        late_s: float | None,
    ) -> list[CycleResult]:
        """Pipelined: a cycle writes its goals and sends its state read's request; its reply is
        taken at the start of the next cycle, before anything else goes out (it came in
        meanwhile). That is one wake-up of this thread per cycle instead of two (the cycle's
        time, then the reply): about 15 % less CPU per cycle here (median of
        ``bench_servo_loop``'s stream rows). The reply of the last
        cycle, and of the cycle before a stop or a stall, is awaited before the job returns, so
        the line is quiet for the next job. ``stop_after`` is asked about a cycle's readings
        before the next cycle's goals go out, as before; the readings' ``t_s`` is the time of
        their request (when the servos sampled them)."""
        out: list[CycleResult] = []
        pending: tuple[float | None, bool, float] | None = None  # (goals written at, fast read?, request time)

        def take() -> bool:
            """The pending cycle's readings into ``out``; True if the stream must end here."""
            nonlocal pending
            assert pending is not None
            written, fast, t_request = pending
            pending = None
            try:
                readings = self._take_states(fast, t_request)
            except BusError as exc:
                out.append((written, exc))
                return True
            out.append((written, readings))
            return stop_after is not None and stop_after(len(out) - 1, readings)

        for k, (cycle, due) in enumerate(zip(ticks, due_s, strict=True)):
            delay = due - time.monotonic()
            if k and late_s is not None and -delay > late_s:
                break  # a stall: these goals were for a time that has gone
            if stop.wait(delay) if delay > 0 else stop.is_set():
                break
            if pending is not None and take():
                break
            try:
                self._write_goals(cycle)
                written = self.last_goal_write_s
                fast, t_request = self._request_states()
            except BusError as exc:
                out.append((self.last_goal_write_s, exc))
                break
            pending = (written, fast, t_request)
        if pending is not None:
            take()
        return out

    def _write_and_read(self, ticks: dict[int, int]) -> dict[int, ServoReading]:
        self._write_goals(ticks)
        return self._read_states()

    def _read_states(self, fast_failed: bool = False) -> dict[int, ServoReading]:
        ids = list(self.ids)
        self._ensure_map([i for i in ids if i not in self._mapped])
        try:
            blocks = self._read_blocks(ids, fast_failed)
        except (BusTimeout, BusCorrupt) as exc:
            missing = [i for i in ids if not self._answers(i, self.scan_timeout_ms())]
            if missing:
                raise ServoMissing(missing, self._missing_text(missing)) from exc
            raise
        return self._states(ids, blocks, time.monotonic())

    def _request_states(self) -> tuple[bool, float]:
        """Send the state read's request and return without its reply (a stream takes it at its
        next cycle: :meth:`_take_states`); (fast read?, request time)."""
        ids = list(self.ids)
        self._ensure_map([i for i in ids if i not in self._mapped])
        fast = self.read_mode == "fast"
        self.port_handler.is_using = False
        self._group_read_request(ids, fast)
        return fast, self._last_tx

    def _take_states(self, fast: bool, t_request: float) -> dict[int, ServoReading]:
        """The reply to :meth:`_request_states`: it has come in meanwhile. A reply that is not
        there whole by its packet timeout, or is garbled, is read again the synchronous way,
        with the usual retries and the missing-servo check (:meth:`_read_states`)."""
        ids = list(self.ids)
        try:
            blocks = self._group_read_reply(ids, fast)
        except (BusTimeout, BusCorrupt):
            self.stats["retries"] += 1
            self._drain()
            return self._read_states(fast_failed=fast)
        finally:
            self.port_handler.is_using = False
        return self._states(ids, blocks, t_request)

    def _states(self, ids: list[int], blocks: dict[int, tuple[bytes, int]], t: float) -> dict[int, ServoReading]:
        out: dict[int, ServoReading] = {}
        for i in ids:
            data, err = blocks[i]
            if data[ct.OFS_CANARY] != ct.STATE_CANARY:
                data, err = self._recover_lost_ram(i)
            out[i] = self._decode(i, data, bool(err & proto.ERR_ALERT), t)
        return out

    def _ensure_map(self, ids: list[int]) -> None:
        """Point Indirect Address 1..17 at the state items (:data:`ct.STATE_MAP`): RAM, so after
        every reboot or power cycle again."""
        if not ids:
            return
        data = list(b"".join(a.to_bytes(2, "little") for a in ct.STATE_MAP))

        def write(i: int) -> None:
            result, error = self._ph.writeTxRx(self.port_handler, i, ct.ADDR_INDIRECT_ADDRESS, len(data), data)
            self._check(i, result, error, "write indirect addresses")

        for i in ids:
            # retried like every other transaction (the write is idempotent): one late reply on a
            # loaded machine must not fail the setup
            try:
                self._retrying(lambda i=i: write(i))  # type: ignore[misc]
            except BusTimeout as exc:
                raise ServoMissing([i], f"{self._missing_text([i])} (writing the indirect addresses)") from exc
            self._mapped.add(i)

    def _recover_lost_ram(self, dxl_id: int) -> tuple[bytes, int]:
        """The canary says the servo lost its RAM without our REBOOT (a power cycle or brown-out):
        its turn count is gone too. Restore the map and our RAM settings, and the multi-turn offset
        from the last position we read (best effort: right if the shaft moved less than half a
        turn meanwhile). Torque stays off, as the servo left it."""
        self.stats["ram_lost"] = self.stats.get("ram_lost", 0) + 1
        self._mapped.discard(dxl_id)
        after = self._read_item(dxl_id, "present_position")
        before = self._last_raw.get(dxl_id)
        if before is not None:
            turns = round((before - after) / ct.TICKS_PER_REV)
            self.offset_ticks[dxl_id] = self.offset_ticks.get(dxl_id, 0) + turns * ct.TICKS_PER_REV
        self._restore_ram(dxl_id, after)
        log.warning(
            "%s lost its RAM (power cycle?): position %s before, %d after; multi-turn offset now %d ticks; torque off",
            self._name(dxl_id),
            before,
            after,
            self.offset_ticks.get(dxl_id, 0),
        )
        data, result, error = self._ph.readTxRx(self.port_handler, dxl_id, ct.STATE_BLOCK_ADDRESS, ct.STATE_BLOCK_SIZE)
        self._check(dxl_id, result, error & ~proto.ERR_ALERT, "read state block")
        return bytes(data), int(error)

    def _restore_ram(self, dxl_id: int, raw_position: int) -> None:
        for name, value in self.desired_settings().get(dxl_id, []):
            if not ct.BY_NAME[name].eeprom and value != 0:
                self._write_item(dxl_id, name, value)
        self._write_item(dxl_id, "goal_position", raw_position)  # hold in place when torque comes on
        self._ensure_map([dxl_id])

    async def probe_fast_read(self) -> str | None:
        """Do the servos answer a fast sync read? None if they do, else why not. The probe is one
        fast sync read of Model Number (read-only, no indirect map needed): it must come back
        whole (the SDK's CRC, every servo's segment in order with its own CRC) and every model
        number must be the profile's. The fast read is a newer instruction (ROBOTIS added it to
        the SDK in 3.8); firmware without it stays silent, which costs one packet timeout."""
        return await self._call(self._probe_fast)

    def _probe_fast(self) -> str | None:
        ids = list(self.ids)
        it = ct.BY_NAME["model_number"]
        self.port_handler.is_using = False
        try:
            blocks = self._group_read(ids, True, it.address, it.size)
        except BusError as exc:
            self._drain()
            return str(exc)
        wrong = [i for i in ids if int.from_bytes(blocks[i][0], "little") != self.servos.model_number]
        if wrong:
            return f"{', '.join(self._name(i) for i in wrong)}: model number read back wrong"
        return None

    def _read_blocks(self, ids: list[int], fast_failed: bool = False) -> dict[int, tuple[bytes, int]]:
        """The state blocks, with ``retries`` (:meth:`_retrying`). In ``auto`` mode a retry after
        a failed fast read is a sync read; once sync retries have worked ``FAST_FALLBACK_LIMIT``
        times where the fast read failed, the bus stays on sync (logged). ``fast_failed``: a
        fast read failed already (a stream's pipelined one)."""

        def attempt() -> dict[int, tuple[bytes, int]]:
            nonlocal fast_failed
            fast = self.read_mode == "fast" and not (fast_failed and self.read_mode_requested == "auto")
            try:
                blocks = self._group_read(ids, fast)
            except (BusTimeout, BusCorrupt):
                fast_failed = fast_failed or fast
                raise
            if fast_failed and not fast:
                self._fast_fallbacks += 1
                if self._fast_fallbacks >= FAST_FALLBACK_LIMIT:
                    self.read_mode = "sync"
                    log.warning(
                        "%s: %d fast sync reads failed where a sync read then worked; using sync read from now on",
                        self.port_name,
                        self._fast_fallbacks,
                    )
            return blocks

        return self._retrying(attempt)

    def _group_read(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """``n`` bytes at ``addr`` of each servo (the state block by default) and its status
        error byte, with a sync read or a fast sync read."""
        self._group_read_request(ids, fast, addr, n)
        return self._group_read_reply(ids, fast, n)

    def _group_read_request(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> None:
        """Send a (fast) sync read's instruction packet; its packet timeout runs from now."""
        port = self.port_handler
        result = self._ph.syncReadTx(port, addr, n, ids, len(ids), fast)
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            port.is_using = False
            raise BusError(f"{self.port_name}: sync read request failed: {self._ph.getTxRxResult(result)}")

    def _group_read_reply(
        self, ids: list[int], fast: bool, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """The reply to :meth:`_group_read_request`: what has come in, then waiting up to the
        packet timeout that started with the request."""
        port = self.port_handler
        out: dict[int, tuple[bytes, int]] = {}
        if fast:
            rx, result = self._ph.rxPacket(port, True)
            self._raise_comm(ids[0], result, "fast sync read")
            # Each servo's segment ends in a CRC over the packet so far. The SDK checks the last
            # one only, which a garbled byte on the line need not break (the servos after it
            # compute theirs over what they heard): check each, as one running CRC.
            raw = bytes(rx)
            view = memoryview(raw)
            idx, crc, done = 8, 0, 0
            for i in ids:
                end = idx + 2 + n  # this segment's CRC starts here
                if end + 2 > len(raw) or raw[idx + 1] != i:
                    self.stats["corrupt"] += 1
                    raise BusCorrupt(f"fast sync read: segment of {self._name(i)} missing or out of order")
                crc = proto.crc16(view[done:end], crc)
                if crc != raw[end] | raw[end + 1] << 8:
                    self.stats["corrupt"] += 1
                    raise BusCorrupt(f"fast sync read: the segment of {self._name(i)} fails its CRC")
                crc = proto.crc16(view[end : end + 2], crc)
                done = end + 2
                out[i] = (raw[idx + 2 : end], raw[idx])
                idx = done
            return out
        for i in ids:
            data, result, error = self._ph.readRx(port, i, n)
            self._raise_comm(i, result, "sync read")
            out[i] = (bytes(data), int(error))
        return out

    def _raise_comm(self, dxl_id: int, result: int, what: str) -> None:
        if result == sdk.COMM_SUCCESS:
            return
        if result == sdk.COMM_RX_TIMEOUT:
            self.stats["timeouts"] += 1
            raise BusTimeout(f"{self._name(dxl_id)}: no status packet in {what}")
        if result == sdk.COMM_RX_CORRUPT:
            self.stats["corrupt"] += 1
            raise BusCorrupt(f"{self._name(dxl_id)}: corrupt status packet in {what}")
        raise BusError(f"{self._name(dxl_id)}: {what}: {self._ph.getTxRxResult(result)}")

    def _decode(self, dxl_id: int, d: bytes, alert: bool, t: float) -> ServoReading:
        hw_error, torque, moving, current, velocity, raw_pos, voltage, temperature, watchdog, _canary = (
            ct.STATE_STRUCT.unpack(d)
        )
        self._last_raw[dxl_id] = raw_pos
        tripped = watchdog < 0
        if tripped:
            self._tripped.add(dxl_id)
        if dxl_id in self._rearmed_unread:  # tripped since the last read, re-armed before this one
            self._rearmed_unread.discard(dxl_id)
            tripped = True
        return ServoReading(
            id=dxl_id,
            position_rad=ct.ticks_to_rad(raw_pos + self.offset_ticks.get(dxl_id, 0)),
            velocity_rad_s=velocity * ct.RAD_S_PER_VELOCITY_UNIT,
            current_a=current * ct.CURRENT_UNIT_A,
            temperature_c=float(temperature),
            voltage_v=voltage * ct.VOLTAGE_UNIT_V,
            hardware_error=hw_error,
            alert=alert,
            moving=bool(moving),
            t_s=t,
            torque_enabled=bool(torque),
            watchdog_tripped=tripped,
        )

    # ---- reboot ---------------------------------------------------------------------------
    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        await self._call(self._reboot, int(id), bool(restore_multiturn))

    def _reboot(self, dxl_id: int, restore: bool) -> None:
        try:
            before = self._read_item(dxl_id, "present_position")
        except BusError:
            if dxl_id not in self._last_raw:
                raise
            before = self._last_raw[dxl_id]  # the last reading is the best we have
        self.port_handler.is_using = False
        self._sent_goals = None  # its Goal Position is gone with the reboot
        result, _error = self._ph.reboot(self.port_handler, dxl_id)
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:  # a late or garbled REBOOT status must not meet the pings
            self._drain()
        deadline = time.monotonic() + 3.0
        while self._ping(dxl_id, self.scan_timeout_ms()) is None:
            if time.monotonic() > deadline:
                raise ServoMissing([dxl_id], f"{self._name(dxl_id)} did not come back after REBOOT")
        after = self._read_item(dxl_id, "present_position")
        if restore:
            turns = round((before - after) / ct.TICKS_PER_REV)
            self.offset_ticks[dxl_id] = self.offset_ticks.get(dxl_id, 0) + turns * ct.TICKS_PER_REV
        else:
            self.offset_ticks[dxl_id] = 0
        self._last_raw[dxl_id] = after
        # RAM is back to defaults: restore our RAM settings and the indirect map, hold in place
        # (torque stays off)
        self._mapped.discard(dxl_id)
        self._restore_ram(dxl_id, after)
        log.info(
            "rebooted %s: position %d before, %d after, offset %d ticks",
            self._name(dxl_id),
            before,
            after,
            self.offset_ticks[dxl_id],
        )

    # ---- register access for bring-up tools -------------------------------------------------------
    async def read_item(self, dxl_id: int, name: str) -> int:
        """One control-table item by name (signed where the item is)."""
        return await self._call(self._read_item, dxl_id, name)

    async def write_item(self, dxl_id: int, name: str, value: int) -> int:
        """Write one item; returns the status error byte (alert bit included)."""
        return await self._call(self._write_item, dxl_id, name, value)
