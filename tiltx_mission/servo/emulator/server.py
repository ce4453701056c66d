"""The emulator: several XL330-M288-T on one pseudo-terminal, served by one I/O thread.

The host (dynamixel-sdk, or any Dynamixel tool) opens :attr:`Emulator.port` (the pty's slave
side, or the ``link`` symlink) exactly as it would open ``/dev/ttyUSB0``.

Wire model (``wire_model=True``; wall-clock time):
  an instruction occupies the wire for ``bytes × 10 / baud``; each status packet follows the
  servo's Return Delay Time (register 9) and takes ``bytes × 10 / baud``; the host sees a packet
  at the next tick of the USB adapter's latency timer (``latency_ms``; the grid runs freely from
  the emulator's start, as the FTDI timer does). Formula and sizes: :mod:`tiltx_mission.servo.timing`.
  With ``wire_model=False`` replies are written at once.
Baud: with ``strict_baud`` a servo only hears packets when the baud the host set through termios
  (visible on the master side) equals its Baud Rate register (8), like a real bus.
Time scale: motion and temperature integrate on ``ScaledClock(time_scale)`` (or the ``clock``
  given, e.g. a ``FakeClock`` in tests); bus watchdog, reboot time and the wire model are wall-clock.
Fault injection: :meth:`Emulator.inject` (``emulator.inject(2, "unplug")``) or a spec string
  (:func:`~tiltx_mission.servo.emulator.faults.parse_fault`), from any thread while running.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable
from pathlib import Path

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as p
from tiltx_mission.servo import timing
from tiltx_mission.servo.emulator.faults import Fault, parse_fault
from tiltx_mission.servo.emulator.model import AMBIENT_C, VirtualServo

log = logging.getLogger(__name__)

_READS = frozenset((p.INST_READ, p.INST_SYNC_READ, p.INST_FAST_SYNC_READ, p.INST_BULK_READ, p.INST_FAST_BULK_READ))
REBOOT_TIME_S = 0.02  # wall time a rebooting servo stays off the bus
TICK_S = 0.005  # physics / watchdog integration when the bus is idle
MIN_STEP_S = 0.0005  # simulated seconds: a packet integrates first if this much went by

_TERMIOS_BAUDS: dict[int, int] = {}
for _name in dir(termios):
    if _name.startswith("B") and _name[1:].isdigit():
        _TERMIOS_BAUDS[getattr(termios, _name)] = int(_name[1:])


class Emulator:
    def __init__(
        self,
        ids: Iterable[int] = (1, 2, 3, 4, 5),
        *,
        baud: int = 1_000_000,
        wire_model: bool = True,
        latency_ms: float = 1.0,
        time_scale: float = 1.0,
        clock: Clock | None = None,
        strict_baud: bool = True,
        link: str | Path | None = None,
        return_delay_us: int | None = None,
        seed: int = 0,
        fast_read: bool = True,
    ) -> None:
        if baud not in ct.BAUD_TO_CODE:
            raise ValueError(f"baud {baud} is not an XL330 baud rate ({sorted(ct.BAUD_TO_CODE.values())})")
        self.ids = tuple(ids)
        self.baud = baud
        self.wire_model = wire_model
        self.latency_s = max(0.0, latency_ms) / 1000.0
        self.clock: Clock = clock if clock is not None else ScaledClock(time_scale)
        self.strict_baud = strict_baud
        self.fast_read = fast_read
        """False: firmware without Fast Sync/Bulk Read — such a broadcast gets no answer."""
        self.link = Path(link) if link else None
        self.servos: dict[int, VirtualServo] = {}
        for i in self.ids:
            s = VirtualServo(i, ct.BAUD_TO_CODE[baud], seed)
            if return_delay_us is not None:
                s.set("return_delay_time", return_delay_us // 2)
            self.servos[i] = s
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._running = False
        self._master = -1
        self._slave = -1
        self._wake_r = -1
        self._wake_w = -1
        self._parser = p.PacketParser()
        self._outbox: collections.deque[tuple[float, bytes]] = collections.deque()
        self._wire_free = 0.0
        self._t_epoch = time.monotonic()
        self._t_sim = 0.0
        self._t_integrated_wall = 0.0
        self.port = ""
        self.stats: collections.Counter[str] = collections.Counter()
        self.watchdog_trips: collections.Counter[int] = collections.Counter()

    # ---- lifecycle ------------------------------------------------------------------------
    def start(self) -> Emulator:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        attrs = termios.tcgetattr(self._slave)
        speed = _termios_speed(self.baud)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        os.set_blocking(self._master, False)
        self._wake_r, self._wake_w = os.pipe()
        self.port = os.ttyname(self._slave)
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
            self.link.symlink_to(self.port)
            self.port = str(self.link)
        self._t_epoch = time.monotonic()
        now_wall = time.monotonic()
        for s in self.servos.values():
            s.last_comm_wall = now_wall
        self._t_sim = self.clock.now()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if not self._running:
            return
        self._running = False
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink():
                    self.link.unlink()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- inspection & fault injection (any thread) ------------------------------------------
    def servo(self, dxl_id: int) -> VirtualServo:
        """The servo that started with id ``dxl_id`` (faults are addressed the same way)."""
        return self.servos[dxl_id]

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Block until ``predicate()`` (evaluated under the emulator's lock) is true."""
        with self._changed:
            return self._changed.wait_for(predicate, timeout)

    def inject(self, dxl_id: int | None, kind: str, value: float | None = None) -> None:
        """Inject a fault (kinds: :mod:`~tiltx_mission.servo.emulator.faults`) into servo
        ``dxl_id`` (None = all servos, where that makes sense)."""
        fault = parse_fault(kind if dxl_id is None and value is None else _spec(kind, dxl_id, value))
        self.apply(fault)

    def inject_spec(self, spec: str) -> None:
        self.apply(parse_fault(spec))

    def apply(self, fault: Fault) -> None:
        with self._changed:
            if fault.id is not None and fault.id not in self.servos:
                raise KeyError(f"no servo {fault.id} on this emulator (ids {list(self.servos)})")
            targets = [self.servos[fault.id]] if fault.id is not None else list(self.servos.values())
            for s in targets:
                k = fault.kind
                if k == "unplug":
                    s.unplugged = True
                elif k == "replug":
                    if s.unplugged:
                        s.unplugged = False
                        s.reboot()
                elif k == "noreply":
                    s.mute = True
                elif k == "corrupt":
                    s.corrupt_rate = float(fault.value or 0.0)
                elif k == "overload":
                    s.hardware_fault(ct.HW_OVERLOAD)
                elif k == "overheat":
                    s.temp_c = s.get("temperature_limit") + 3.0
                    s.hardware_fault(ct.HW_OVERHEATING)
                elif k == "low_voltage":
                    s.low_voltage = True
                elif k == "stall":
                    s.stalled = True
                elif k == "load":
                    s.load_a = float(fault.value or 0.0)
                elif k == "clear":
                    s.mute = False
                    s.corrupt_rate = 0.0
                    s.low_voltage = False
                    s.stalled = False
                    s.load_a = 0.0
                    s.temp_c = min(s.temp_c, AMBIENT_C + 5.0)
                    if s.unplugged:
                        s.unplugged = False
                        s.reboot()
                s.sync_output()
            self.stats[f"fault_{fault.kind}"] += 1
            self._changed.notify_all()

    def set_load(self, dxl_id: int, load_a: float) -> None:
        self.apply(Fault("load", dxl_id, load_a))

    def line_baud(self) -> int | None:
        """The baud the host set on the port (termios on the master side)."""
        try:
            return _TERMIOS_BAUDS.get(termios.tcgetattr(self._master)[4])
        except termios.error:
            return None

    def reply_delay_s(self, instruction_bytes: int, status_bytes: Iterable[int], return_delay_s: float) -> float:
        """Modelled time from the instruction's first byte to the host seeing the last status
        packet, on an idle bus aligned with the latency grid (the formula in ``timing``)."""
        tb = timing.byte_time_s(self.baud)
        t = instruction_bytes * tb
        for n in status_bytes:
            t += return_delay_s + n * tb
        return timing.round_up_to_latency(t, self.latency_s)

    # ---- the I/O thread ---------------------------------------------------------------------
    def _run(self) -> None:
        _tight_timer_slack()
        try:
            while self._running:
                now = time.monotonic()
                timeout = TICK_S
                if self._outbox:
                    timeout = max(0.0, min(timeout, self._outbox[0][0] - now))
                r, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
                if self._wake_r in r:
                    break
                data = b""
                if self._master in r:
                    try:
                        data = os.read(self._master, 4096)
                    except BlockingIOError:
                        data = b""
                    except OSError:
                        data = b""
                now = time.monotonic()
                with self._changed:
                    if data:
                        self._receive(data, now)
                    if now - self._t_integrated_wall >= TICK_S:
                        self._integrate(now)
                    self._changed.notify_all()
                self._flush(time.monotonic())
        except Exception:  # pragma: no cover - a bug; keep it visible
            log.exception("emulator I/O thread failed")
            raise

    def _integrate(self, now_wall: float, watchdog: bool = True) -> None:
        """The servos up to the clock's now; and, with ``watchdog``, the bus watchdog checked
        (not before a packet just taken in: when this thread was held up, the host's bytes
        waited in the pty, and the servos did hear them in time)."""
        self._t_integrated_wall = now_wall
        t = self.clock.now()
        dt = t - self._t_sim
        self._t_sim = t
        for s in self.servos.values():
            s.step(dt)  # all of it: a thread held up must not leave the servos behind in time
            wd = s.get("bus_watchdog")
            if (
                watchdog
                and wd > 0
                and s.torque
                and not s.watchdog_tripped
                and not s.unplugged
                and now_wall - s.last_comm_wall > wd * ct.WATCHDOG_UNIT_S
            ):
                s.trip_watchdog()
                self.watchdog_trips[s.id] += 1

    def _flush(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now:
            _, data = self._outbox.popleft()
            try:
                os.write(self._master, data)
                self.stats["bytes_out"] += len(data)
            except (BlockingIOError, OSError):
                self.stats["dropped_out"] += 1

    def _receive(self, data: bytes, now: float) -> None:
        self.stats["bytes_in"] += len(data)
        line = self.line_baud() if self.strict_baud else None
        before = self._parser.crc_errors
        packets = self._parser.feed(data)
        self.stats["crc_errors"] += self._parser.crc_errors - before
        tb = timing.byte_time_s(line or self.baud)
        for pkt in packets:
            self.stats["packets"] += 1
            if self.clock.now() - self._t_sim >= MIN_STEP_S:
                # the servos move up to now first: a read answers with the state of now, and a
                # goal written takes effect from now — not from the last integration, which
                # under --time-scale X (or after the thread was held up) can be far back
                self._integrate(now, watchdog=False)
            start = max(now, self._wire_free) if self.wire_model else now
            t = start + len(pkt.raw) * tb
            replies = self._handle(pkt, line, now)
            for s, raw in replies:
                rdt = s.get("return_delay_time") * ct.RETURN_DELAY_UNIT_S if s is not None else 0.0
                if raw is None:  # a servo that is silent: the chain waits its return delay anyway
                    continue
                t += rdt + len(raw) * tb
                self._send(raw, t, s)
            self._wire_free = t

    def _send(self, raw: bytes, t_wire_end: float, s: VirtualServo | None) -> None:
        if s is not None and s.corrupt_rate > 0 and s.rng.random() < s.corrupt_rate:
            buf = bytearray(raw)
            i = s.rng.randrange(8, len(buf))
            buf[i] ^= 1 << s.rng.randrange(8)
            raw = bytes(buf)
            self.stats["corrupted"] += 1
        if self.wire_model:
            lat = self.latency_s
            rel = t_wire_end - self._t_epoch
            deliver = self._t_epoch + (math.ceil(rel / lat) * lat if lat > 0 else rel)
        else:
            deliver = 0.0
        if self._outbox and self._outbox[-1][0] >= deliver:
            deliver = self._outbox[-1][0]
            t, prev = self._outbox.pop()
            self._outbox.append((t, prev + raw))
        else:
            self._outbox.append((deliver, raw))

    # ---- instruction handling -----------------------------------------------------------------
    def _listeners(self, line_baud: int | None, now: float) -> dict[int, VirtualServo]:
        out = {}
        for s in self.servos.values():
            if s.unplugged or now < s.booting_until:
                continue
            if line_baud is not None and ct.BAUD_CODES.get(s.get("baud_rate")) != line_baud:
                continue
            out[s.id] = s
        return out

    def _handle(
        self, pkt: p.Packet, line_baud: int | None, now: float
    ) -> list[tuple[VirtualServo | None, bytes | None]]:
        """Process one instruction packet; return the status packets in wire order
        (``None`` raw = a listed servo that does not answer)."""
        here = self._listeners(line_baud, now)
        if (
            self.strict_baud
            and line_baud is not None
            and not here
            and any(not s.unplugged for s in self.servos.values())
        ):
            self.stats["wrong_baud"] += 1
        inst = pkt.instruction
        params = pkt.params
        bcast = pkt.id == p.BROADCAST_ID
        out: list[tuple[VirtualServo | None, bytes | None]] = []

        # status level and id as they were before this packet (a write of ID 7 answers from the old id)
        levels = {id(s): s.get("status_return_level") for s in here.values()}
        old_ids = {id(s): s.id for s in here.values()}

        def status(s: VirtualServo, err: int, data: bytes = b"", *, is_read: bool = False) -> None:
            level = levels.get(id(s), s.get("status_return_level"))
            if inst != p.INST_PING and (level == 0 or (level == 1 and not is_read)):
                return
            if s.mute:
                out.append((s, None))
                return
            out.append((s, p.build_status(old_ids.get(id(s), s.id), s.error_byte(err), data)))

        if inst in (
            p.INST_SYNC_READ,
            p.INST_FAST_SYNC_READ,
            p.INST_SYNC_WRITE,
            p.INST_BULK_READ,
            p.INST_BULK_WRITE,
            p.INST_FAST_BULK_READ,
        ):
            if not bcast:
                return out
            if not self.fast_read and inst in (p.INST_FAST_SYNC_READ, p.INST_FAST_BULK_READ):
                return out
            return self._handle_group(inst, params, here, now)

        targets = list(here.values()) if bcast else ([here[pkt.id]] if pkt.id in here else [])
        for s in targets:
            s.last_comm_wall = now
        if inst == p.INST_PING:
            for s in sorted(targets, key=lambda s: s.id):
                data = ct.to_unsigned(s.get("model_number"), 2).to_bytes(2, "little") + bytes(
                    [s.get("firmware_version")]
                )
                status(s, 0, data)
            return out
        if bcast and inst not in (
            p.INST_WRITE,
            p.INST_REG_WRITE,
            p.INST_ACTION,
            p.INST_REBOOT,
            p.INST_FACTORY_RESET,
            p.INST_CLEAR,
        ):
            return out
        for s in targets:
            err = 0
            data = b""
            is_read = False
            reboot_after = False
            if inst == p.INST_READ:
                is_read = True
                if len(params) != 4:
                    err = p.ERR_DATA_LENGTH
                else:
                    addr = params[0] | params[1] << 8
                    length = params[2] | params[3] << 8
                    err, data = s.read(addr, length)
            elif inst == p.INST_WRITE:
                if len(params) < 3:
                    err = p.ERR_DATA_LENGTH
                else:
                    addr = params[0] | params[1] << 8
                    err = self._write(s, addr, bytes(params[2:]))
            elif inst == p.INST_REG_WRITE:
                if len(params) < 3:
                    err = p.ERR_DATA_LENGTH
                else:
                    addr = params[0] | params[1] << 8
                    err = s.check_write(addr, bytes(params[2:]))
                    if not err:
                        s.registered = (addr, bytes(params[2:]))
                        s.set("registered_instruction", 1)
            elif inst == p.INST_ACTION:
                if s.registered is not None:
                    addr, d = s.registered
                    s.registered = None
                    s.set("registered_instruction", 0)
                    err = self._write(s, addr, d)
            elif inst == p.INST_REBOOT:
                reboot_after = True
            elif inst == p.INST_FACTORY_RESET:
                if s.torque:
                    err = p.ERR_ACCESS
                else:
                    s.factory_reset(params[0] if params else 0xFF)
            elif inst == p.INST_CLEAR:
                if len(params) == 5 and params[0] == 0x01 and bytes(params[1:]) == b"\x44\x58\x4c\x22":
                    if s.moving_now():
                        err = p.ERR_RESULT_FAIL
                    else:
                        s.pos = float(s.pos % ct.TICKS_PER_REV)
                        s.sync_output()
                else:
                    err = p.ERR_DATA_RANGE
            else:
                err = p.ERR_INSTRUCTION
            if not bcast:
                status(s, err, data, is_read=is_read)
            if reboot_after:
                s.reboot()
                s.booting_until = now + REBOOT_TIME_S
                self.stats["reboots"] += 1
        return out

    def _write(self, s: VirtualServo, addr: int, data: bytes) -> int:
        old_baud = s.get("baud_rate")
        err = s.write(addr, data)
        if not err and s.get("baud_rate") != old_baud:
            self.stats["baud_changes"] += 1
        return err

    def _handle_group(
        self, inst: int, params: bytes, here: dict[int, VirtualServo], now: float
    ) -> list[tuple[VirtualServo | None, bytes | None]]:
        out: list[tuple[VirtualServo | None, bytes | None]] = []
        if inst in (p.INST_SYNC_READ, p.INST_FAST_SYNC_READ, p.INST_SYNC_WRITE):
            if len(params) < 4:
                return out
            addr = params[0] | params[1] << 8
            length = params[2] | params[3] << 8
            rest = params[4:]
            if inst == p.INST_SYNC_WRITE:
                self.stats["sync_writes"] += 1
                step = 1 + length
                for k in range(0, len(rest) - step + 1, step):
                    s = here.get(rest[k])
                    if s is not None:
                        s.last_comm_wall = now
                        self._write(s, addr, bytes(rest[k + 1 : k + step]))
                return out
            ids = list(rest)
            self.stats["group_reads"] += 1
            if inst == p.INST_SYNC_READ:
                for i in ids:
                    s = here.get(i)
                    if s is None:
                        continue  # absent: later servos still answer after their own wait
                    s.last_comm_wall = now
                    err, data = s.read(addr, length)
                    if s.get("status_return_level") == 0:
                        continue
                    out.append((s, None if s.mute else p.build_status(i, s.error_byte(err), data)))
                return out
            return self._fast_sync_read(ids, addr, length, here, now)
        if inst in (p.INST_BULK_READ, p.INST_FAST_BULK_READ):
            entries = [
                (params[k], params[k + 1] | params[k + 2] << 8, params[k + 3] | params[k + 4] << 8)
                for k in range(0, len(params) - 4, 5)
            ]
            if inst == p.INST_BULK_READ:
                for i, addr, length in entries:
                    s = here.get(i)
                    if s is None:
                        continue
                    s.last_comm_wall = now
                    err, data = s.read(addr, length)
                    out.append((s, None if s.mute else p.build_status(i, s.error_byte(err), data)))
                return out
            return self._fast_read_chain([(i, a, n) for i, a, n in entries], here, now)
        if inst == p.INST_BULK_WRITE:
            k = 0
            while k + 5 <= len(params):
                i = params[k]
                addr = params[k + 1] | params[k + 2] << 8
                length = params[k + 3] | params[k + 4] << 8
                s = here.get(i)
                if s is not None:
                    s.last_comm_wall = now
                    self._write(s, addr, bytes(params[k + 5 : k + 5 + length]))
                k += 5 + length
        return out

    def _fast_sync_read(
        self, ids: list[int], addr: int, length: int, here: dict[int, VirtualServo], now: float
    ) -> list[tuple[VirtualServo | None, bytes | None]]:
        return self._fast_read_chain([(i, addr, length) for i in ids], here, now)

    def _fast_read_chain(
        self, entries: list[tuple[int, int, int]], here: dict[int, VirtualServo], now: float
    ) -> list[tuple[VirtualServo | None, bytes | None]]:
        """One status packet for all: ``FF FF FD 00 FE LEN 55`` then ``ERR ID DATA CRC`` per
        servo, each CRC running over the packet so far (the last one is the packet's CRC). A
        missing servo breaks the chain: the packet stops before it. No byte stuffing (the SDK
        does not remove any on the fast path)."""
        total_len = 1 + sum(n + 4 for _, _, n in entries)
        pkt = bytearray(p.HEADER + bytes([p.BROADCAST_ID, total_len & 0xFF, total_len >> 8, p.INST_STATUS]))
        first: VirtualServo | None = None
        complete = True
        for i, addr, n in entries:
            s = here.get(i)
            if s is None or s.mute:
                complete = False
                break
            s.last_comm_wall = now
            first = first or s
            err, data = s.read(addr, n)
            data = data if len(data) == n else bytes(n)
            pkt += bytes([s.error_byte(err), i]) + data
            crc = p.crc16(pkt)
            if s is not first and s.corrupt_rate > 0 and s.rng.random() < s.corrupt_rate:
                # this servo's segment garbled on the wire (the first one's: by _send, as any packet)
                pkt[-1 - s.rng.randrange(n)] ^= 1 << s.rng.randrange(8)
                self.stats["corrupted"] += 1
            pkt += bytes([crc & 0xFF, crc >> 8])
        if first is None:
            return []
        if not complete:
            self.stats["fast_chain_broken"] += 1
        return [(first, bytes(pkt))]


def _spec(kind: str, dxl_id: int | None, value: float | None) -> str:
    parts = [kind]
    if dxl_id is not None:
        parts.append(str(dxl_id))
    if value is not None:
        parts.append(repr(float(value)))
    return ":".join(parts)


def _termios_speed(baud: int) -> int:
    for code, b in _TERMIOS_BAUDS.items():
        if b == baud:
            return code
    raise ValueError(f"no termios constant for {baud} baud")


def _tight_timer_slack() -> None:
    """Linux rounds a thread's timer wake-ups up by its timer slack (50 µs by default); the wire
    model wants replies on time, so ask for 1 µs for this thread (best effort)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass
