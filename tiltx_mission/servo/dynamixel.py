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

Where things live
    :class:`DynamixelBus` (here: the lifecycle — open, close, baud — and the cycles: one
    write-and-read, the pipelined stream) is built from layers, one concern a module of this
    package, sharing one state:

    - :mod:`~tiltx_mission.servo.dynamixel_core` — the state (``__init__``), the jobs to the owner
      thread, single transactions with their retries and status checks, pings;
    - :mod:`~tiltx_mission.servo.dynamixel_reads` — the state read: indirect map, sync and fast
      sync read, the read mode, decoding, a servo that lost its RAM;
    - :mod:`~tiltx_mission.servo.dynamixel_writes` — torque, the goal sync write, the bus
      watchdog's re-arming;
    - :mod:`~tiltx_mission.servo.dynamixel_setup` — scan, configure, reboot (multi-turn restore),
      single-item register access;
    - :mod:`~tiltx_mission.servo.port` — :class:`~tiltx_mission.servo.port.SelectPortHandler`
      and the FTDI latency timer;
    - :mod:`~tiltx_mission.servo.owner` — the owner thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Mapping, Sequence

from dynamixel_sdk import port_handler as sdk_port_handler

from tiltx_mission.servo.bus import BusError, CycleResult, ServoReading, StopAfter
from tiltx_mission.servo.dynamixel_setup import Setup
from tiltx_mission.servo.dynamixel_writes import GoalWrites
from tiltx_mission.servo.owner import _Owner
from tiltx_mission.servo.port import SelectPortHandler, read_latency_timer_ms


class DynamixelBus(Setup, GoalWrites):
    """Five XL330-M288-T on one Protocol 2.0 port (see the module docstring)."""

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

    # ---- cycles -------------------------------------------------------------------------------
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
