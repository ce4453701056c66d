"""The embedded default servo bus: the real :class:`DynamixelBus` talking to the emulator.

    from tiltx_mission.servo.sim import start_emulated_bus

    async with start_emulated_bus(profile, time_scale=1.0) as bus:   # emulator up, bus open, configured
        await bus.set_torque(True)
        states = await bus.read_states()
        bus.emulator.inject(2, "overload")                             # fault injection

``start_emulated_bus`` returns an :class:`EmulatedBus` that is not started yet: ``async with`` (or
``await bus.start()`` … ``await bus.stop()``, the same as ``open``/``close``) starts the emulator on
a pty with the profile's ids and baud, opens the bus on it and, unless ``configure=False``, runs
``configure()``. The emulated servos start at their axis zero (``zero_offset_ticks``).

:class:`EmulatedBus` is two parts, not a subclass: the :class:`~.emulator.server.Emulator`
(``.emulator``) and the real :class:`DynamixelBus` on its pty (``.dynamixel``). It owns their
lifecycle (the emulator comes up before the bus opens and goes down after it closes); the
``ServoBus`` interface is the DynamixelBus's, and so is everything else a DynamixelBus offers
(``stats``, ``read_mode``, its parts ``transport``, ``goals``...): what the EmulatedBus does
not define it takes from its DynamixelBus, as python-can's ``ThreadSafeBus`` wraps a bus.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from tiltx_mission.profile import SERVO_ROLES, HardwareProfile, ReadMode
from tiltx_mission.servo.bus import CycleResult, ServoBus, ServoInfo, ServoReading, StopAfter
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator.faults import Fault, parse_fault
from tiltx_mission.servo.emulator.server import Emulator


def stowed_emulator(
    profile: HardwareProfile,
    *,
    time_scale: float = 1.0,
    wire_model: bool = True,
    latency_ms: float = 1.0,
    link: str | None = None,
) -> Emulator:
    """An emulator (not started) with the profile's ids and baud whose arm stands stowed
    (ArmModel.stowed: straight down, or at the stow tilt a short landing gear needs), as a team
    sets the real arm before power-up."""
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.servo.control_table import RAD_PER_TICK

    servos = profile.servos
    emulator = Emulator(
        servos.ids, baud=servos.baud, wire_model=wire_model, latency_ms=latency_ms, time_scale=time_scale, link=link
    )
    model = ArmModel(profile)
    q = model.config_to_motors(*model.stowed.as_tuple())
    for k, role in enumerate(SERVO_ROLES):
        ax = servos.axis(role)
        shaft = emulator.servo(ax.id)
        shaft.pos = float(ax.zero_offset_ticks) + ax.direction * float(q[k]) / RAD_PER_TICK
        shaft.sync_output()
    return emulator


class EmulatedBus(ServoBus):
    """The emulator and a :class:`DynamixelBus` on its pty, as one bus (see the module docstring)."""

    def __init__(
        self,
        profile: HardwareProfile,
        *,
        time_scale: float = 1.0,
        wire_model: bool = True,
        latency_ms: float = 1.0,
        faults: Iterable[str | Fault] = (),
        configure: bool = True,
        read_mode: ReadMode | None = None,
        timeout_latency_ms: float = 16.0,
        retries: int = 2,
        link: str | None = None,
    ) -> None:
        servos = profile.servos
        self.emulator = stowed_emulator(
            profile, time_scale=time_scale, wire_model=wire_model, latency_ms=latency_ms, link=link
        )
        self._faults = [f if isinstance(f, Fault) else parse_fault(f) for f in faults]
        self._configure_on_open = configure
        # Packet timeouts: the SDK's 16 ms assumption is kept by default so a loaded test machine
        # does not turn a late reply into a timeout; a healthy reply returns as soon as it is in.
        # The port is the emulator's pty, known once it runs (open).
        self.dynamixel = DynamixelBus(
            "", servos, servos.baud, latency_timer_ms=timeout_latency_ms, read_mode=read_mode, retries=retries
        )

    def __getattr__(self, name: str) -> Any:
        """What an EmulatedBus does not define is its DynamixelBus's (``stats``, ``read_mode``,
        ``transport``, ``goals``, ``call_sync``...)."""
        if name == "dynamixel":  # not set yet (during __init__): no recursion
            raise AttributeError(name)
        return getattr(self.dynamixel, name)

    # ---- lifecycle: the emulator's and the bus's ------------------------------------------------
    async def open(self) -> None:
        if self.dynamixel.is_open:
            return
        if not self.emulator.port:
            self.emulator.start()
            self.dynamixel.use_port(self.emulator.port)
        try:
            await self.dynamixel.open()
            if self._configure_on_open:
                await self.dynamixel.configure()
            for f in self._faults:
                self.emulator.apply(f)
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        try:
            await self.dynamixel.close()
        finally:
            self.emulator.stop()

    async def start(self) -> EmulatedBus:
        await self.open()
        return self

    async def stop(self) -> None:
        await self.close()

    async def __aenter__(self) -> EmulatedBus:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---- the ServoBus interface: the DynamixelBus's -----------------------------------------------
    @property
    def last_goal_write_s(self) -> float | None:
        return self.dynamixel.last_goal_write_s

    async def scan(self, ids: Iterable[int] | None = None) -> list[ServoInfo]:
        return await self.dynamixel.scan(ids)

    async def configure(self) -> None:
        await self.dynamixel.configure()

    async def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        await self.dynamixel.set_torque(enabled, ids)

    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        await self.dynamixel.write_goals(goals_rad)

    async def read_states(self) -> dict[int, ServoReading]:
        return await self.dynamixel.read_states()

    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        await self.dynamixel.reboot(id, restore_multiturn)

    async def write_and_read(self, goals_rad: Mapping[int, float]) -> dict[int, ServoReading]:
        return await self.dynamixel.write_and_read(goals_rad)

    def start_stream(
        self,
        cycles: Sequence[Mapping[int, float]],
        due_s: Sequence[float],
        stop: threading.Event,
        stop_after: StopAfter | None = None,
        late_s: float | None = None,
    ) -> asyncio.Future[list[CycleResult]]:
        return self.dynamixel.start_stream(cycles, due_s, stop, stop_after, late_s)


def start_emulated_bus(
    profile: HardwareProfile,
    time_scale: float = 1.0,
    wire_model: bool = True,
    faults: Iterable[str | Fault] = (),
    *,
    latency_ms: float = 1.0,
    configure: bool = True,
    read_mode: ReadMode | None = None,
) -> EmulatedBus:
    """The embedded default bus for ``profile`` (see the module docstring)."""
    return EmulatedBus(
        profile,
        time_scale=time_scale,
        wire_model=wire_model,
        latency_ms=latency_ms,
        faults=faults,
        configure=configure,
        read_mode=read_mode,
    )
