"""Faults from the servos' readings, the fault state, and recovery.

A reading must show every servo answering, without a hardware error or alert bit, with torque on
(``_check_readings``); a bus error counts when it persists for ``bus_error_ticks`` ticks in a row
(``_bus_error``). Entering the fault (``_set_fault``) sets the status, the reason and the kind
(missing, hardware, torque, bus, tracking, limit or internal) once, and calls ``on_fault``.
Recovery: :meth:`~FaultHandling.clear_fault` (refused while a servo is still missing or in
error) and :meth:`~FaultHandling.reset_faults` (reboot the servos in error, restoring their
multi-turn position, torque back on, then clear). Tracking errors are judged in
:mod:`~tiltx_mission.manipulator.tracking`; the tick that raises the faults is in
:mod:`~tiltx_mission.manipulator.streaming`."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from tiltx_mission.manipulator.core import ControllerCore
from tiltx_mission.manipulator.errors import ManipulatorFault
from tiltx_mission.manipulator.maps import log
from tiltx_mission.messages import MoveStatus
from tiltx_mission.profile import SERVO_ROLES
from tiltx_mission.servo.bus import BusError, ServoReading

HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def describe_hardware_error(bits: int) -> str:
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit)]
    return ", ".join(names) if names else "unknown"


class FaultHandling(ControllerCore):
    """The controller's fault detection, fault state and recovery (see the module docstring)."""

    if TYPE_CHECKING:  # the streaming layer's (streaming.py)

        async def wait_ticks(self, n: int = 1) -> None: ...

    def _roles(self, ids: Iterable[int]) -> str:
        names = []
        for i in ids:
            names.append(f"{SERVO_ROLES[self.ids.index(i)]} (id {i})" if i in self.ids else f"id {i}")
        return ", ".join(names)

    def _hw_reason(self, sid: int, bits: int) -> str:
        return f"servo {self._roles([sid])} hardware error 0x{bits:02x} ({describe_hardware_error(bits)})"

    def _check_readings(self, readings: dict[int, ServoReading], raise_now: bool = False) -> bool:
        """True when every servo answered without a hardware error or alert; else fault."""
        missing = [i for i in self.ids if i not in readings]
        reason = None
        kind = None
        if missing:
            kind, reason = "missing", f"servo(s) {self._roles(missing)} not answering"
        else:
            for i in self.ids:
                r = readings[i]
                if r.hardware_error:
                    kind, reason = "hardware", self._hw_reason(i, r.hardware_error)
                    break
                if r.alert:
                    kind, reason = "hardware", f"servo {self._roles([i])} raised its alert bit"
                    break
                if r.torque_enabled is False and self._active:
                    kind, reason = "torque", f"servo {self._roles([i])} has torque off"
                    break
        if reason is None:
            return True
        if raise_now:
            raise ManipulatorFault(reason)
        assert kind is not None
        self._set_fault(kind, reason)
        return False

    def _bus_error(self, e: BusError) -> None:
        self._bus_errors += 1
        if self._bus_errors >= self.bus_error_ticks and self._status != MoveStatus.fault:
            self._set_fault("bus", f"bus error for {self._bus_errors} ticks in a row: {type(e).__name__}: {e}")

    def _set_fault(self, kind: str, reason: str) -> None:
        if self._status == MoveStatus.fault:
            return
        self._status = MoveStatus.fault
        self._fault = reason
        self._fault_kind = kind
        if self.on_fault is not None:
            try:
                self.on_fault(kind, reason)
            except Exception:
                log.exception("manipulator on_fault callback failed")

    def clear_fault(self) -> None:
        """Leave the fault state (after the cause is gone): the last safe goal stays commanded.
        Refused while the last read still shows a hardware error or a missing servo."""
        if self._status != MoveStatus.fault:
            return
        if not self._readings_ok():
            raise ManipulatorFault(f"cannot clear the fault: {self._current_servo_problem()}")
        self._status = MoveStatus.idle
        self._fault = None
        self._fault_kind = None

    async def reset_faults(self, reboot: bool = True) -> list[int]:
        """Recover from a servo fault: reboot every servo that reports a hardware error (the bus
        restores its multi-turn position), turn its torque back on, and leave the fault state
        holding the last safe goal. Returns the rebooted ids. Raises ManipulatorFault if a servo
        is still missing or still in error afterwards."""
        rebooted: list[int] = []
        if reboot:
            for i in self.ids:
                r = self._readings.get(i)
                if r is not None and (r.hardware_error or r.alert):
                    await self.bus.reboot(i, restore_multiturn=True)
                    rebooted.append(i)
            if rebooted:
                await self.bus.set_torque(True, rebooted)
        if self._active:
            await self.wait_ticks(2)  # fresh readings after the reboot
        if self._status == MoveStatus.fault:
            self.clear_fault()
        return rebooted

    def _readings_ok(self) -> bool:
        return self._current_servo_problem() is None

    def _current_servo_problem(self) -> str | None:
        for i in self.ids:
            if not self._online.get(i, False) or i not in self._readings:
                return f"servo {self._roles([i])} not answering"
            r = self._readings[i]
            if r.hardware_error:
                return self._hw_reason(i, r.hardware_error)
            if r.torque_enabled is False and self._active:
                return f"servo {self._roles([i])} has torque off"
        return None
