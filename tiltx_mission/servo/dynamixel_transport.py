"""The bus's transport: the port, its owner thread, and every transaction on the line.

:class:`Transport` owns the serial port (:class:`~tiltx_mission.servo.port.SelectPortHandler`
under dynamixel-sdk's ``PacketHandler``), the one owner thread that does all port I/O
(:mod:`~tiltx_mission.servo.owner`), the retries (late bytes drained after a failure), the
status checks that turn a result into :class:`BusTimeout`, :class:`BusCorrupt` or
:class:`BusError`, and the statistics. The other parts of the bus
(:mod:`~tiltx_mission.servo.dynamixel`) hold a reference to it and go through it for every
byte: none of them touches the port or the SDK. Like python-can's ``BusABC`` under its
``Notifier`` and cyclic send tasks: one transport, parts that call it.

What it offers (owner-thread methods unless said otherwise):

* jobs to the owner thread: :meth:`call` (from a coroutine), :meth:`call_sync` (from plain
  code), :meth:`submit` (a future for a long job, the stream);
* single transactions with ``retries``: :meth:`read_item`, :meth:`write_item` (a servo silent
  after the retries is :class:`ServoMissing`), :meth:`write_block`, :meth:`read_block`;
* group transactions: :meth:`group_read` (sync or fast sync read; request and reply apart for a
  pipelined read: :meth:`group_read_request`, :meth:`group_read_reply`), :meth:`sync_write`;
* :meth:`ping`, :meth:`answers`, :meth:`reboot` (the instruction only), :meth:`drain`;
* queries for the other parts: :attr:`last_tx` (when the line last carried an instruction: the
  watchdog's clock), :attr:`writes` (how many single-servo writes and reboots so far: the goal
  writer's "nothing else written since"), :meth:`name` and :meth:`missing_text` (how errors name
  a servo), :meth:`scan_timeout_ms`;
* :attr:`stats`, counted by the parts through :meth:`count`.

dynamixel-sdk's ``PortHandler.is_using`` is that library's API (a flag its ``txPacket`` refuses
to send under, and which can stay set after a failed transaction): it is cleared in one place,
:meth:`_release`, before each transaction.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import select
import time
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import dynamixel_sdk as sdk
from dynamixel_sdk import port_handler as sdk_port_handler

from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import BusCorrupt, BusError, BusTimeout, ServoInfo, ServoMissing
from tiltx_mission.servo.owner import _Owner
from tiltx_mission.servo.packets import FastPacketHandler
from tiltx_mission.servo.port import SelectPortHandler, read_latency_timer_ms

log = logging.getLogger("tiltx_mission.servo.dynamixel")
"""The bus's one logger, for all its parts (named as before the split: log filters and tests
that capture it keep working)."""
T = TypeVar("T")
PING_STATUS_LEN = 14  # a ping's status packet: header 4, id, length 2, 0x55, error, 3 parameters, CRC 2


class Transport:
    """The port, the owner thread, retries and statistics (see the module docstring)."""

    def __init__(
        self,
        port: str,
        baud: int,
        ids: tuple[int, ...],
        roles: Mapping[int, str],
        *,
        latency_timer_ms: float | None = None,
        retries: int = 2,
        scan_timeout_ms: float | None = None,
        port_class: type[sdk.PortHandler] | None = None,
    ) -> None:
        self._port_name = port
        self._baud = int(baud)
        self._ids = ids
        self._roles = dict(roles)
        self.retries = max(0, int(retries))
        self._latency_arg = latency_timer_ms
        self._latency_timer_ms: float = 16.0
        self._scan_timeout_ms = scan_timeout_ms
        self._port_class = port_class  # None: SelectPortHandler; the benchmark compares the stock one
        self.stats: dict[str, int] = {"transactions": 0, "retries": 0, "timeouts": 0, "corrupt": 0, "watchdog_rearm": 0}
        self._worker: _Owner | None = None
        self._port: Any = None  # SelectPortHandler (or the stock PortHandler for comparison)
        self._packets = FastPacketHandler()  # the SDK's Protocol 2.0 handler, its CRC and stuffing loops cut
        self._last_tx = 0.0
        self._writes = 0
        self._ping_corrupt = False
        self._read_requests: dict[tuple[tuple[int, ...], bool, int, int], bytes] = {}  # the state reads' packets

    # ---- what the other parts may ask -------------------------------------------------------
    @property
    def port_name(self) -> str:
        return self._port_name

    @property
    def baud(self) -> int:
        return self._baud

    @property
    def latency_timer_ms(self) -> float:
        """The adapter's latency timer the packet timeouts use (from sysfs at open, else 16 ms)."""
        return self._latency_timer_ms

    @property
    def last_tx(self) -> float:
        """``time.monotonic()`` of the last instruction on the line (or of the open)."""
        return self._last_tx

    @property
    def writes(self) -> int:
        """Single-servo register writes and reboots so far (not the goal sync writes, nor the
        state map's write): what the goal writer compares to know that nothing else was
        written since its last goals."""
        return self._writes

    @property
    def is_open(self) -> bool:
        return self._worker is not None

    @property
    def port_handler(self) -> Any:
        if self._port is None:
            raise BusError(f"bus on {self._port_name} is not open")
        return self._port

    @property
    def packet_handler(self) -> Any:
        """dynamixel-sdk's Protocol 2.0 ``PacketHandler`` (a test may wrap one of its calls)."""
        return self._packets

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to ``stats[key]`` (the parts' counters live here, in one dict)."""
        self.stats[key] = self.stats.get(key, 0) + n

    def role(self, dxl_id: int) -> str:
        return self._roles.get(dxl_id, f"id {dxl_id}")

    def name(self, dxl_id: int) -> str:
        """How errors and logs name a servo: ``servo 3 (tendon3)``."""
        r = self._roles.get(dxl_id)
        return f"servo {dxl_id} ({r})" if r else f"servo {dxl_id}"

    def missing_text(self, ids: list[int]) -> str:
        names = ", ".join(self.name(i) for i in ids)
        return f"{names} not answering on {self._port_name} at {self._baud} baud"

    def scan_timeout_ms(self) -> float:
        """How long a ping waits: the wire time of a ping and its reply plus the latency timer's
        round trip, unless given (``scan_timeout_ms``, ``servo scan --timeout-ms``)."""
        if self._scan_timeout_ms is not None:
            return self._scan_timeout_ms
        wire_ms = (10 + 14) * 10_000.0 / self._baud  # ping + its status packet on the wire
        return wire_ms + 0.5 + 2.0 * self._latency_timer_ms + 3.0

    # ---- lifecycle (event loop) -----------------------------------------------------------------
    def use_port(self, port: str) -> None:
        """The port to open, when it is known only after construction (an emulator's pty)."""
        if self._worker is not None:
            raise BusError(f"bus on {self._port_name} is open: close it before changing the port")
        self._port_name = port

    async def open(self) -> None:
        if self._worker is not None:
            return
        self._worker = _Owner(f"dxl-bus:{self._port_name}")
        try:
            await self.call(self._open_port)
        except BaseException:
            self._worker.stop()
            self._worker = None
            raise

    async def close(self) -> None:
        if self._worker is None:
            return
        try:
            await self.call(self._close_port)
        finally:
            self._worker.stop()
            self._worker = None

    def _open_port(self) -> None:
        lat = self._latency_arg
        if lat is None:
            lat = read_latency_timer_ms(self._port_name)
        self._latency_timer_ms = float(lat if lat is not None else sdk_port_handler.LATENCY_TIMER)
        if self._port_class is None or self._port_class is SelectPortHandler:
            port = SelectPortHandler(self._port_name, self._latency_timer_ms)
        else:
            port = self._port_class(self._port_name)
        port.extra_timeout_ms = len(self._ids) * 0.5  # up to 500 µs return delay per status packet
        port.baudrate = self._baud
        try:
            ok = port.openPort()
        except Exception as exc:
            raise BusError(f"cannot open servo port {self._port_name}: {exc}") from exc
        if not ok:
            raise BusError(f"cannot open servo port {self._port_name} at {self._baud} baud")
        self._port = port
        self._last_tx = time.monotonic()

    def _close_port(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.closePort()
        self._port = None

    def set_baud(self, baud: int) -> None:
        """Reopen the port at another baud (owner thread)."""
        if not self.port_handler.setBaudRate(baud):
            raise BusError(f"{self._port_name}: cannot set {baud} baud")
        self._baud = baud

    # ---- jobs to the owner thread -----------------------------------------------------------------
    async def call(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on the owner thread and await its result."""
        return await self.submit(fn, *args)

    def submit(self, fn: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        """Queue ``fn(*args)`` on the owner thread; the asyncio future of its result."""
        if self._worker is None:
            raise BusError(f"bus on {self._port_name} is not open")
        return self._worker.submit_async(fn, *args)

    def call_sync(self, fn: Callable[..., T], *args: Any, timeout: float = 10.0) -> T:
        """Run ``fn`` on the owner thread from non-async code and wait for it."""
        if self._worker is None:
            raise BusError(f"bus on {self._port_name} is not open")
        return self._worker.submit(fn, *args).result(timeout)

    # ---- single transactions (owner thread) ---------------------------------------------------
    @staticmethod
    def _release(port: Any) -> None:
        port.is_using = False  # arch-ok: dynamixel-sdk's API; the SDK flag can stay set after a failure

    def _check(self, dxl_id: int, result: int, error: int, what: str) -> None:
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result == sdk.COMM_RX_TIMEOUT:
            self.stats["timeouts"] += 1
            raise BusTimeout(f"{self.name(dxl_id)}: no reply to {what}")
        if result == sdk.COMM_RX_CORRUPT:
            self.stats["corrupt"] += 1
            raise BusCorrupt(f"{self.name(dxl_id)}: corrupt reply to {what}")
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"{self.name(dxl_id)}: {what}: {self._packets.getTxRxResult(result)}")
        num = error & 0x7F
        if num:
            raise BusError(f"{self.name(dxl_id)}: {what} refused: {proto.ERROR_NAMES.get(num, f'error {num}')}")

    def retrying(self, fn: Callable[[], T]) -> T:
        """``fn()`` with ``retries`` more attempts after a timeout or a corrupt reply, the line
        drained of late bytes after each failure; the last failure raised."""
        last: BusError | None = None
        for attempt in range(1 + self.retries):
            self._release(self.port_handler)
            try:
                return fn()
            except (BusTimeout, BusCorrupt) as exc:
                last = exc
                if attempt < self.retries:
                    self.stats["retries"] += 1
                self.drain()
        assert last is not None
        raise last

    def drain(self) -> None:
        """Discard late bytes until the line has been quiet for a latency period or two."""
        port = self.port_handler
        fd = port.ser.fd
        quiet = (2.0 * self._latency_timer_ms + 3.0) / 1000.0
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], quiet)
            if not r:
                break
            with contextlib.suppress(BlockingIOError):
                os.read(fd, 4096)
        port.clearPort()  # and what the port handler had read ahead

    def _read_once(self, dxl_id: int, address: int, size: int) -> int:
        data, result, error = self._packets.readTxRx(self.port_handler, dxl_id, address, size)
        self._check(dxl_id, result, error, f"read {address}/{size}")
        return int.from_bytes(bytes(data[:size]), "little")

    def _write_once(self, dxl_id: int, address: int, size: int, value: int) -> int:
        """Write and return the status error byte (alert bit included)."""
        self._writes += 1  # torque, a goal, a re-armed watchdog...: the next goals go out
        data = list(ct.to_unsigned(value, size).to_bytes(size, "little"))
        result, error = self._packets.writeTxRx(self.port_handler, dxl_id, address, size, data)
        self._check(dxl_id, result, error, f"write {address}={value}")
        return int(error)

    def read_item(self, dxl_id: int, name: str) -> int:
        """One control-table item by name (signed where the item is), with the retries."""
        it = ct.BY_NAME[name]
        try:
            raw = self.retrying(lambda: self._read_once(dxl_id, it.address, it.size))
        except BusTimeout as exc:  # one servo, no reply after the retries: it is missing
            raise ServoMissing([dxl_id], f"{self.missing_text([dxl_id])} (reading {name})") from exc
        return ct.to_signed(raw, it.size) if it.signed else raw

    def write_item(self, dxl_id: int, name: str, value: int) -> int:
        """Write one item, with the retries; the status error byte (alert bit included)."""
        it = ct.BY_NAME[name]
        try:
            return self.retrying(lambda: self._write_once(dxl_id, it.address, it.size, value))
        except BusTimeout as exc:
            raise ServoMissing([dxl_id], f"{self.missing_text([dxl_id])} (writing {name})") from exc

    def write_block(self, dxl_id: int, address: int, data: list[int], what: str, doing: str) -> None:
        """Write ``data`` at ``address`` of one servo, with the retries (an idempotent write: one
        late reply on a loaded machine must not fail it); ``what`` names the transaction in its
        errors, ``doing`` in the :class:`ServoMissing` after the retries. Not counted in
        :attr:`writes`."""

        def once() -> None:
            result, error = self._packets.writeTxRx(self.port_handler, dxl_id, address, len(data), data)
            self._check(dxl_id, result, error, what)

        try:
            self.retrying(once)
        except BusTimeout as exc:
            raise ServoMissing([dxl_id], f"{self.missing_text([dxl_id])} ({doing})") from exc

    def read_block(self, dxl_id: int, address: int, size: int, what: str) -> tuple[bytes, int]:
        """One read of ``size`` bytes, no retry: the bytes and the status error byte (its alert
        bit is data, the other error bits raise)."""
        data, result, error = self._packets.readTxRx(self.port_handler, dxl_id, address, size)
        self._check(dxl_id, result, error & ~proto.ERR_ALERT, what)
        return bytes(data), int(error)

    def reboot(self, dxl_id: int) -> None:
        """Send REBOOT to one servo (counted in :attr:`writes`: its goal is gone with it). A late
        or garbled status is drained, so that it does not meet the pings that follow."""
        port = self.port_handler
        self._release(port)
        self._writes += 1
        result, _error = self._packets.reboot(port, dxl_id)
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            self.drain()

    # ---- pings ------------------------------------------------------------------------------------
    def answers(self, dxl_id: int, timeout_ms: float | None = None) -> bool:
        """Whether anything (even a corrupt packet) answers a ping: absent vs. a bad line."""
        self._ping_corrupt = False
        return self.ping(dxl_id, timeout_ms) is not None or self._ping_corrupt

    def ping(self, dxl_id: int, timeout_ms: float | None = None) -> ServoInfo | None:
        """Ping one servo: its model and firmware, or None if no (good) reply came in time."""
        port = self.port_handler
        self._release(port)
        tx = [0] * 10
        tx[sdk.protocol2_packet_handler.PKT_ID] = dxl_id
        tx[5], tx[6], tx[7] = 3, 0, sdk.INST_PING
        result = self._packets.txPacket(port, tx)
        if result != sdk.COMM_SUCCESS:
            self._release(port)
            return None
        if timeout_ms is None:
            port.setPacketTimeout(14)
        else:
            port.setPacketTimeoutMillis(timeout_ms)
        while True:
            rx, result = self._packets.rxPacket(port, False)
            # the ping's own status packet: that servo's, with the model and firmware (3 bytes of
            # parameters). Another packet of that servo — a late reply to an earlier instruction,
            # a REBOOT's status without parameters — is skipped.
            if result != sdk.COMM_SUCCESS or (rx[4] == dxl_id and len(rx) >= PING_STATUS_LEN):
                break
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            if result == sdk.COMM_RX_CORRUPT:
                self._ping_corrupt = True
                self.drain()
            return None
        model = rx[9] | rx[10] << 8
        return ServoInfo(id=dxl_id, model_number=model, firmware=rx[11])

    # ---- group transactions ------------------------------------------------------------------------
    def _send(self, port: Any, packet: bytes, what: str) -> None:
        """One instruction packet as the SDK's ``txPacket`` sends it (the port's input cleared —
        once for packets sent back to back, as a cycle's goals and read request are — and the
        whole packet written), built by :mod:`~tiltx_mission.servo.protocol` (the same bytes:
        ``tests/servo/test_protocol.py`` compares them with the SDK's). The stream's two packets
        of each cycle go out this way: the SDK builds each packet as a list, byte by byte,
        which was most of a cycle's Python work (docs/pi_budget.md)."""
        self.stats["transactions"] += 1
        if not getattr(port, "cleared", False):  # (two packets in a row, nothing read between: cleared once)
            port.clearPort()
        sent = port.writePort(packet)
        self._last_tx = time.monotonic()
        if sent != len(packet):
            raise BusError(f"{self._port_name}: {what} failed: {self._packets.getTxRxResult(sdk.COMM_TX_FAIL)}")

    def sync_write(self, address: int, size: int, param: bytes | list[int], what: str) -> float:
        """One sync write (no reply): ``param`` is each servo's id and its ``size`` bytes. The
        ``time.monotonic()`` it went out."""
        port = self.port_handler
        self._release(port)
        # what the SDK's syncWriteTxOnly sends (dynamixel-sdk stuffs no instruction packet)
        head = bytes((address & 0xFF, address >> 8, size & 0xFF, size >> 8))
        self._send(
            port,
            proto.build_packet(proto.BROADCAST_ID, proto.INST_SYNC_WRITE, head + bytes(param), stuffing=False),
            what,
        )
        return self._last_tx

    def group_read(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """``n`` bytes at ``addr`` of each servo (the state block by default) and its status
        error byte, with a sync read or a fast sync read. No retry (see :meth:`retrying`)."""
        self.group_read_request(ids, fast, addr, n)
        return self.group_read_reply(ids, fast, n)

    def group_read_request(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> None:
        """Send a (fast) sync read's instruction packet; its packet timeout runs from now. The
        packet is the SDK's ``syncReadTx``'s, built once for each set of ids and kept."""
        port = self.port_handler
        self._release(port)
        key = (tuple(ids), fast, addr, n)
        packet = self._read_requests.get(key)
        if packet is None:
            inst = proto.INST_FAST_SYNC_READ if fast else proto.INST_SYNC_READ
            head = bytes((addr & 0xFF, addr >> 8, n & 0xFF, n >> 8))
            packet = self._read_requests[key] = proto.build_packet(
                proto.BROADCAST_ID, inst, head + bytes(ids), stuffing=False
            )
        self._send(port, packet, "sync read request")
        port.setPacketTimeout((11 + n) * len(ids))  # the SDK's syncReadTx's

    def group_read_reply(
        self, ids: list[int], fast: bool, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """The reply to :meth:`group_read_request`: what has come in, then waiting up to the
        packet timeout that started with the request."""
        port = self.port_handler
        try:
            if fast:
                return self._fast_reply(port, ids, n)
            out: dict[int, tuple[bytes, int]] = {}
            for i in ids:
                data, result, error = self._packets.readRx(port, i, n)
                self._raise_comm(i, result, "sync read")
                out[i] = (bytes(data), int(error))
            return out
        finally:
            self._release(port)

    def _fast_reply(self, port: Any, ids: list[int], n: int) -> dict[int, tuple[bytes, int]]:
        """The fast sync read's one status packet: each servo's error byte, id, ``n`` bytes and
        a CRC. A reply that is there whole by its deadline with the header and length it must
        have is taken in one piece (:meth:`SelectPortHandler.peek`); anything else — late,
        short (a broken chain), stray bytes before it — is left to the SDK's ``rxPacket``, as
        before (counted: ``stats["fast_replies_by_sdk"]``). Either way each segment's CRC is
        checked."""
        expect = 8 + len(ids) * (n + 4)  # header 4, id, length 2, 0x55; per servo: error, id, data, CRC 2
        length = expect - 7
        if isinstance(port, SelectPortHandler):
            raw = port.peek(expect)
            if (
                len(raw) == expect
                and raw.startswith(proto.HEADER)
                and raw[4:8] == bytes((proto.BROADCAST_ID, length & 0xFF, length >> 8, proto.INST_STATUS))
            ):
                port.consume(expect)
                return self._fast_segments(raw, ids, n)
            self.stats["fast_replies_by_sdk"] = self.stats.get("fast_replies_by_sdk", 0) + 1
        rx, result = self._packets.rxPacket(port, True)
        self._raise_comm(ids[0], result, "fast sync read")
        return self._fast_segments(bytes(rx), ids, n)

    def _fast_segments(self, raw: bytes, ids: list[int], n: int) -> dict[int, tuple[bytes, int]]:
        # Each servo's segment ends in a CRC over the packet so far. The SDK checks the last
        # one only, which a garbled byte on the line need not break (the servos after it
        # compute theirs over what they heard): check each, as one running CRC.
        out: dict[int, tuple[bytes, int]] = {}
        view = memoryview(raw)
        idx, crc, done = 8, 0, 0
        for i in ids:
            end = idx + 2 + n  # this segment's CRC starts here
            if end + 2 > len(raw) or raw[idx + 1] != i:
                self.stats["corrupt"] += 1
                raise BusCorrupt(f"fast sync read: segment of {self.name(i)} missing or out of order")
            crc = proto.crc16(view[done:end], crc)
            if crc != raw[end] | raw[end + 1] << 8:
                self.stats["corrupt"] += 1
                raise BusCorrupt(f"fast sync read: the segment of {self.name(i)} fails its CRC")
            crc = proto.crc16(view[end : end + 2], crc)
            done = end + 2
            out[i] = (raw[idx + 2 : end], raw[idx])
            idx = done
        return out

    def _raise_comm(self, dxl_id: int, result: int, what: str) -> None:
        if result == sdk.COMM_SUCCESS:
            return
        if result == sdk.COMM_RX_TIMEOUT:
            self.stats["timeouts"] += 1
            raise BusTimeout(f"{self.name(dxl_id)}: no status packet in {what}")
        if result == sdk.COMM_RX_CORRUPT:
            self.stats["corrupt"] += 1
            raise BusCorrupt(f"{self.name(dxl_id)}: corrupt status packet in {what}")
        raise BusError(f"{self.name(dxl_id)}: {what}: {self._packets.getTxRxResult(result)}")
