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
"""

from __future__ import annotations

from collections.abc import Iterable

from tiltx_mission.profile import SERVO_ROLES, HardwareProfile, ReadMode
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator.faults import Fault, parse_fault
from tiltx_mission.servo.emulator.server import Emulator


class EmulatedBus(DynamixelBus):
    """A :class:`DynamixelBus` that owns its emulator (``.emulator``)."""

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
        self.emulator = Emulator(
            servos.ids,
            baud=servos.baud,
            wire_model=wire_model,
            latency_ms=latency_ms,
            time_scale=time_scale,
            link=link,
        )
        # the emulated arm starts stowed (ArmModel.stowed: straight down, or at the stow tilt a
        # short landing gear needs), as a team sets the real arm before power-up
        from tiltx_mission.kinematics import ArmModel
        from tiltx_mission.servo.control_table import RAD_PER_TICK

        model = ArmModel(profile)
        q = model.config_to_motors(*model.stowed.as_tuple())
        for k, role in enumerate(SERVO_ROLES):
            ax = servos.axis(role)
            self.emulator.servo(ax.id).pos = float(ax.zero_offset_ticks) + ax.direction * float(q[k]) / RAD_PER_TICK
            self.emulator.servo(ax.id).sync_output()
        self._faults = [f if isinstance(f, Fault) else parse_fault(f) for f in faults]
        self._configure_on_open = configure
        # Packet timeouts: the SDK's 16 ms assumption is kept by default so a loaded test machine
        # does not turn a late reply into a timeout; a healthy reply returns as soon as it is in.
        super().__init__(
            "", servos, servos.baud, latency_timer_ms=timeout_latency_ms, read_mode=read_mode, retries=retries
        )

    async def open(self) -> None:
        if self.is_open:
            return
        if not self.emulator.port:
            self.emulator.start()
            self.use_port(self.emulator.port)
        try:
            await super().open()
            if self._configure_on_open:
                await self.configure()
            for f in self._faults:
                self.emulator.apply(f)
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        try:
            await super().close()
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
