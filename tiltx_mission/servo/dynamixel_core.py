"""The Dynamixel bus's core: its state, and single transactions on the owner thread.

:class:`DynamixelCore` sets everything the bus holds in ``__init__`` (port, ids and roles, the
read mode, the multi-turn offsets, statistics, the state-map and watchdog bookkeeping) and does
one servo's transactions: a read or write of a control-table item with ``retries`` (late bytes
drained after a failure), the status check that turns a result into :class:`BusTimeout`,
:class:`BusCorrupt` or :class:`BusError`, pings, and the text that names missing servos. Jobs
reach the owner thread (:mod:`~tiltx_mission.servo.owner`) through ``_call`` and ``call_sync``.

:class:`~tiltx_mission.servo.dynamixel.DynamixelBus` is built from layers, one concern a module
of this package, each a subclass of :class:`DynamixelCore` sharing this one state (used on the
owner thread only); the bus's module docstring lists them."""

from __future__ import annotations

import contextlib
import logging
import os
import select
import time
from collections.abc import Callable
from typing import Any, Literal, TypeVar

import dynamixel_sdk as sdk

from tiltx_mission.profile import SERVO_ROLES, ReadMode, Servos
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import (
    BusCorrupt,
    BusError,
    BusTimeout,
    ServoBus,
    ServoInfo,
    ServoMissing,
)
from tiltx_mission.servo.owner import _Owner

log = logging.getLogger("tiltx_mission.servo.dynamixel")
"""The bus's one logger, for all its modules (named as before the split: log filters and tests
that capture it keep working)."""
T = TypeVar("T")
PING_STATUS_LEN = 14  # a ping's status packet: header 4, id, length 2, 0x55, error, 3 parameters, CRC 2


class DynamixelCore(ServoBus):
    """The bus's state and single transactions (see the module docstring)."""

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

    # ---- the ping timeout, missing servos ------------------------------------------------------
    def scan_timeout_ms(self) -> float:
        if self._scan_timeout_ms is not None:
            return self._scan_timeout_ms
        wire_ms = (10 + 14) * 10_000.0 / self.baud  # ping + its status packet on the wire
        return wire_ms + 0.5 + 2.0 * self.latency_timer_ms + 3.0

    def _missing_text(self, ids: list[int]) -> str:
        names = ", ".join(self._name(i) for i in ids)
        return f"{names} not answering on {self.port_name} at {self.baud} baud"
