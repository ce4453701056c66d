"""The servo-bus interface: the one boundary between the arm's logic and its five servos.

Like python-can's ``BusABC``: one small abstract class, and backends behind it. The real backend
(:mod:`tiltx_mission.servo.dynamixel`) talks Protocol 2.0 through dynamixel-sdk to a U2D2 — or,
for simulation, to the emulator on a pseudo-terminal (same code, other port). Above this
interface nothing knows which one it has.

Units: positions are motor-shaft angles in radians (Present Position ticks × 2π/4096, signed,
multi-turn), velocities rad/s, currents A, temperatures °C, voltages V. Ids are Dynamixel ids.
Zero offsets and directions of the axes (profile ``servos.*.zero_offset_ticks``, ``direction``)
are applied above this layer, by the manipulator controller.

All methods are coroutines; a backend does its port I/O on one owner thread, so the event loop
never blocks on the bus and nothing else touches the port.

Errors: every bus failure is a :class:`BusError` (a ``HardwareError``). ``read_states`` raises
only for communication (:class:`BusTimeout`, :class:`BusCorrupt`, :class:`ServoMissing` naming
the silent ids); a servo's hardware error is *data* — ``hardware_error`` bits and ``alert`` in its
:class:`ServoReading` — so the caller always sees all servos. ``set_torque(True)`` on a servo in
shutdown raises :class:`ServoHardwareError`; ``reboot`` clears it.
"""

from __future__ import annotations

import abc
import asyncio
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from tiltx_mission.errors import HardwareError


@dataclass(frozen=True)
class ServoInfo:
    id: int
    model_number: int
    firmware: int


class ServoReading(NamedTuple):
    """One servo's state from one read transaction. (A named tuple, immutable like the frozen
    dataclass it was, and built four times faster: five are built every servo tick, on the bus
    thread; docs/pi_budget.md.)"""

    id: int
    position_rad: float
    velocity_rad_s: float
    current_a: float
    temperature_c: float
    voltage_v: float
    hardware_error: int  # Hardware Error Status (70) bits
    alert: bool  # the alert bit (0x80) of the status packet's error byte
    moving: bool
    t_s: float  # monotonic time of the read
    torque_enabled: bool | None = None  # Torque Enable (64), when the backend reads it each cycle
    watchdog_tripped: bool | None = None  # Bus Watchdog (98) tripped: goals refused until re-armed


class BusError(HardwareError):
    """Base class of servo-bus failures."""


class BusTimeout(BusError):
    """No status packet in time (COMM_RX_TIMEOUT): unplugged, unpowered or wrong baud."""


class BusCorrupt(BusError):
    """A status packet with a bad CRC or cut short (COMM_RX_CORRUPT)."""


class ServoMissing(BusError):
    """A servo that should be on the bus does not answer."""

    def __init__(self, ids: Iterable[int], message: str | None = None) -> None:
        self.ids = tuple(ids)
        super().__init__(message or f"servo(s) {list(self.ids)} not answering")


class ServoHardwareError(BusError):
    """A servo reports a hardware error (register 70: overload, overheating, voltage, ...)."""

    def __init__(self, id: int, bits: int, message: str | None = None) -> None:
        self.id = id
        self.bits = bits
        super().__init__(message or f"servo {id} hardware error 0x{bits:02x}")


CycleResult = tuple[float | None, "dict[int, ServoReading] | BusError"]
"""One cycle of :meth:`ServoBus.start_stream`: (``last_goal_write_s`` after it, its readings or its error)."""
StopAfter = Callable[[int, "dict[int, ServoReading]"], bool]
"""``stop_after(k, readings)``: True ends a stream after cycle k (a fault the caller must see now)."""


class ServoBus(abc.ABC):
    """Five servos on one bus. Lifecycle: open → configure → torque on → (write/read)* → close."""

    @property
    def last_goal_write_s(self) -> float | None:
        """Monotonic time (``time.monotonic()``) at which the last goals went out on the wire; kept
        by the backend, None before the first write or when the backend does not know."""
        return None

    @abc.abstractmethod
    async def open(self) -> None: ...

    @abc.abstractmethod
    async def close(self) -> None: ...

    @abc.abstractmethod
    async def scan(self, ids: Iterable[int] | None = None) -> list[ServoInfo]:
        """Ping ``ids`` (all when None) and return those that answer."""

    @abc.abstractmethod
    async def configure(self) -> None:
        """Check model numbers and write modes, limits, profiles, return delay, watchdog."""

    @abc.abstractmethod
    async def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None: ...

    @abc.abstractmethod
    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        """Goal positions of all servos in one transaction (sync write)."""

    @abc.abstractmethod
    async def read_states(self) -> dict[int, ServoReading]:
        """State of all servos in one transaction (sync or fast sync read)."""

    @abc.abstractmethod
    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        """Reboot one servo (clears a hardware error); restore its multi-turn position.
        Torque stays off afterwards."""

    async def write_and_read(self, goals_rad: Mapping[int, float]) -> dict[int, ServoReading]:
        """One control cycle: goals of all servos, then the state of all servos. Backends may do
        both in one job on their owner thread (DynamixelBus does)."""
        await self.write_goals(goals_rad)
        return await self.read_states()

    def start_stream(
        self,
        cycles: Sequence[Mapping[int, float]],
        due_s: Sequence[float],
        stop: threading.Event,
        stop_after: StopAfter | None = None,
        late_s: float | None = None,
    ) -> asyncio.Future[list[CycleResult]]:
        """Several control cycles (:meth:`write_and_read`), cycle k not before ``due_s[k]``
        (``time.monotonic()``): the controller's ticks, a batch at a time. The stream ends early,
        before the next cycle, once ``stop`` is set, or when that cycle's time passed more than
        ``late_s`` ago (after a stall: its goals were sampled for a time that has gone, and sending
        the late cycles back to back would make the goals jump); after a cycle whose readings make
        ``stop_after(k, readings)`` true; or after a cycle that raised :class:`BusError`. The
        result has one ``(last_goal_write_s after the cycle, readings or the BusError)`` per cycle
        that ran. Backends with an owner thread run the whole stream as one job on it, the thread
        itself waiting for each cycle's time (DynamixelBus); this default paces with asyncio."""
        return asyncio.ensure_future(self._stream(list(cycles), list(due_s), stop, stop_after, late_s))

    async def _stream(
        self,
        cycles: list[Mapping[int, float]],
        due_s: list[float],
        stop: threading.Event,
        stop_after: StopAfter | None,
        late_s: float | None,
    ) -> list[CycleResult]:
        out: list[CycleResult] = []
        for k, (goals, due) in enumerate(zip(cycles, due_s, strict=True)):
            delay = due - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            elif k and late_s is not None and -delay > late_s:
                break
            if stop.is_set():
                break
            try:
                readings = await self.write_and_read(goals)
            except BusError as exc:
                out.append((self.last_goal_write_s, exc))
                break
            out.append((self.last_goal_write_s, readings))
            if stop_after is not None and stop_after(k, readings):
                break
        return out
