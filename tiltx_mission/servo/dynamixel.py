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
    see :meth:`DynamixelBus.start_stream`): a sync read or a fast sync read (``read_mode``,
    default from the profile: ``auto`` probes the fast one at :meth:`~DynamixelBus.configure`
    and keeps it if every servo answers it well, else falls back to sync; see
    :meth:`StateReader.choose_read_mode`) of a 18-byte block at Indirect Data (208).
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
    :class:`DynamixelBus` (here) assembles parts that each own their state and hold references
    to the ones they call, as python-can's bus, notifier and cyclic tasks do; the bus itself
    owns only the order of the steps that span parts (``configure``, one cycle, the pipelined
    stream) and the ``ServoBus`` interface. Each part is a public attribute:

    - ``bus.transport`` — :class:`~tiltx_mission.servo.dynamixel_transport.Transport`
      (:mod:`~tiltx_mission.servo.dynamixel_transport`): the port, the owner thread
      (:mod:`~tiltx_mission.servo.owner`), every transaction with its retries and status
      checks, pings, the statistics. All bus I/O goes through it;
    - ``bus.reader`` — :class:`~tiltx_mission.servo.dynamixel_reads.StateReader`: the state read
      (sync and fast sync, pipelined in a stream), the read mode, decoding;
    - ``bus.goals`` — :class:`~tiltx_mission.servo.dynamixel_writes.GoalWriter`: torque, goals
      to ticks, the goal sync write of each cycle (the seam a test wraps to hold the bus thread
      up at a write);
    - ``bus.watchdog`` — :class:`~tiltx_mission.servo.dynamixel_writes.Watchdog`: Bus Watchdog
      (98), its trips and re-arming;
    - ``bus.configurator`` — :class:`~tiltx_mission.servo.dynamixel_setup.Configurator`: scan,
      the settings and configure steps, the state map, reboot, lost-RAM recovery;
    - ``bus.offsets`` — :class:`~tiltx_mission.servo.dynamixel_setup.Offsets`: the multi-turn
      offsets and the last raw positions;
    - :mod:`~tiltx_mission.servo.port` — :class:`~tiltx_mission.servo.port.SelectPortHandler`
      and the FTDI latency timer.

    docs/architecture.md, "Servo bus", draws them; ``python tests/arch_coupling.py --details
    "servo bus"`` measures that no part writes another's state.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Literal, TypeVar

import dynamixel_sdk as sdk

from tiltx_mission.profile import SERVO_ROLES, ReadMode, Servos
from tiltx_mission.servo.bus import BusError, CycleResult, ServoBus, ServoInfo, ServoReading, StopAfter
from tiltx_mission.servo.dynamixel_reads import StateReader
from tiltx_mission.servo.dynamixel_setup import Configurator, Offsets
from tiltx_mission.servo.dynamixel_transport import Transport
from tiltx_mission.servo.dynamixel_writes import GoalWriter, Watchdog

T = TypeVar("T")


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
        self.servos = servos
        self.ids: tuple[int, ...] = servos.ids
        self.roles: dict[int, str] = {servos.axis(r).id: r for r in SERVO_ROLES}
        self.transport = Transport(
            port,
            int(baud if baud is not None else servos.baud),
            self.ids,
            self.roles,
            latency_timer_ms=latency_timer_ms,
            retries=retries,
            scan_timeout_ms=scan_timeout_ms,
            port_class=port_class,
        )
        self.offsets = Offsets(self.ids)
        self.watchdog = Watchdog(self.transport, servos)
        self.configurator = Configurator(self.transport, servos, self.offsets)
        self.reader = StateReader(
            self.transport, servos, read_mode or servos.read_mode, self.configurator, self.offsets, self.watchdog
        )
        self.goals = GoalWriter(self.transport, self.watchdog, self.offsets)

    # ---- queries --------------------------------------------------------------------------------
    @property
    def port_name(self) -> str:
        return self.transport.port_name

    @property
    def baud(self) -> int:
        return self.transport.baud

    @property
    def retries(self) -> int:
        return self.transport.retries

    @property
    def latency_timer_ms(self) -> float:
        return self.transport.latency_timer_ms

    @property
    def stats(self) -> dict[str, int]:
        """Counters: transactions, retries, timeouts, corrupt replies, watchdog re-arms, goal
        writes skipped at rest, servos that lost their RAM."""
        return self.transport.stats

    @property
    def read_mode(self) -> Literal["sync", "fast"]:
        """The state read in use (``auto`` in the profile: sync until ``configure`` found the
        fast one works)."""
        return self.reader.read_mode

    @property
    def read_mode_requested(self) -> ReadMode:
        return self.reader.read_mode_requested

    @property
    def offset_ticks(self) -> dict[int, int]:
        """The multi-turn software offset of each servo, ticks (a copy)."""
        return self.offsets.as_dict()

    @property
    def port_handler(self) -> Any:
        """The open port (:class:`~tiltx_mission.servo.port.SelectPortHandler`); BusError if closed."""
        return self.transport.port_handler

    @property
    def is_open(self) -> bool:
        return self.transport.is_open

    @property
    def last_goal_write_s(self) -> float | None:
        return self.goals.last_write_s

    def role(self, dxl_id: int) -> str:
        return self.transport.role(dxl_id)

    def scan_timeout_ms(self) -> float:
        return self.transport.scan_timeout_ms()

    def desired_settings(self) -> dict[int, list[tuple[str, int]]]:
        """What ``configure`` writes to each servo: (item name, raw value), EEPROM first."""
        return self.configurator.desired_settings()

    def call_sync(self, fn: Callable[..., T], *args: Any, timeout: float = 10.0) -> T:
        """Run ``fn`` on the owner thread from non-async code and wait for it."""
        return self.transport.call_sync(fn, *args, timeout=timeout)

    # ---- lifecycle ------------------------------------------------------------------------
    def use_port(self, port: str) -> None:
        """The port to open, when it is known only after construction (an emulator's pty)."""
        self.transport.use_port(port)

    async def open(self) -> None:
        await self.transport.open()

    async def close(self) -> None:
        await self.transport.close()

    async def __aenter__(self) -> DynamixelBus:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def set_baud(self, baud: int) -> None:
        """Reopen the port at another baud (after writing the servos' Baud Rate)."""
        await self.transport.call(self.transport.set_baud, int(baud))

    # ---- setup ------------------------------------------------------------------------------------
    async def scan(self, ids: Iterable[int] | None = None) -> list[ServoInfo]:
        targets = list(range(0, 253) if ids is None else ids)
        return await self.transport.call(self.configurator.scan, targets)

    async def configure(self) -> None:
        await self.transport.call(self._configure)

    def _configure(self) -> None:
        self.configurator.check_present()
        # Watchdogs off while we work through the servos one by one (a servo that hears nothing
        # for 100 ms while the others are configured would trip), on again at the end.
        self.watchdog.disarm()
        self.configurator.write_settings()
        self.reader.choose_read_mode()
        self.watchdog.arm()

    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        await self.transport.call(self.configurator.reboot, int(id), bool(restore_multiturn))

    async def probe_fast_read(self) -> str | None:
        """Do the servos answer a fast sync read? None if they do, else why not
        (:meth:`StateReader.probe_fast`)."""
        return await self.transport.call(self.reader.probe_fast)

    async def read_item(self, dxl_id: int, name: str) -> int:
        """One control-table item by name (signed where the item is)."""
        return await self.transport.call(self.transport.read_item, dxl_id, name)

    async def write_item(self, dxl_id: int, name: str, value: int) -> int:
        """Write one item; returns the status error byte (alert bit included)."""
        return await self.transport.call(self.transport.write_item, dxl_id, name, value)

    async def clear_watchdog(self, ids: Iterable[int] | None = None) -> list[int]:
        """Re-arm servos whose bus watchdog tripped; returns their ids."""
        return await self.transport.call(self.watchdog.rearm, list(self.ids if ids is None else ids))

    # ---- torque, goals, states ----------------------------------------------------------------------
    async def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        await self.transport.call(self.goals.set_torque, bool(enabled), list(self.ids if ids is None else ids))

    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        ticks = self.goals.ticks(goals_rad)
        await self.transport.call(self.goals.write, ticks)

    async def read_states(self) -> dict[int, ServoReading]:
        return await self.transport.call(self.reader.read)

    # ---- cycles -------------------------------------------------------------------------------
    async def write_and_read(self, goals_rad: Mapping[int, float]) -> dict[int, ServoReading]:
        """One cycle in one owner-thread job: sync write of goals, then the state read."""
        ticks = self.goals.ticks(goals_rad)
        return await self.transport.call(self._write_and_read, ticks)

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
        if not self.transport.is_open:
            raise BusError(f"bus on {self.port_name} is not open")
        ticks = [self.goals.ticks(goals) for goals in cycles]
        return self.transport.submit(self._stream_cycles, ticks, list(due_s), stop, stop_after, late_s)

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
        reader = self.reader
        out: list[CycleResult] = []
        pending: tuple[float | None, bool, float] | None = None  # (goals written at, fast read?, request time)

        def take() -> bool:
            """The pending cycle's readings into ``out``; True if the stream must end here."""
            nonlocal pending
            assert pending is not None
            written, fast, t_request = pending
            pending = None
            try:
                readings = reader.take(fast, t_request)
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
                self.goals.write(cycle)  # looked up each cycle: the seam a test may wrap
                written = self.goals.last_write_s
                fast, t_request = reader.request()
            except BusError as exc:
                out.append((self.goals.last_write_s, exc))
                break
            pending = (written, fast, t_request)
        if pending is not None:
            take()
        return out

    def _write_and_read(self, ticks: dict[int, int]) -> dict[int, ServoReading]:
        self.goals.write(ticks)
        return self.reader.read()
