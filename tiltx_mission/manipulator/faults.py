"""Faults from the servos' readings, and the fault state: :class:`FaultMonitor`.

A reading must show every servo answering, without a hardware error or alert bit, with torque on
(:func:`reading_fault`, pure); a bus error counts when it persists for ``bus_error_ticks`` ticks
in a row (:meth:`FaultMonitor.bus_error`). :class:`FaultMonitor` owns the fault state: the
reason, the kind (missing, hardware, torque, bus, tracking, limit or internal) and the run of
failed bus transactions. Entering a fault (:meth:`FaultMonitor.enter`) sets the reason and the
kind once and then tells its listener (the controller's ``on_fault``); :meth:`FaultMonitor.clear`
leaves it. Whether a fault may be left is :func:`servo_problem` of the last readings (pure).

The streamer (:mod:`~tiltx_mission.manipulator.streaming`) is the one that enters and clears
faults, from its tick: the status it reports is ``fault`` while the monitor has one. Tracking
errors are judged in :mod:`~tiltx_mission.manipulator.tracking`."""

from __future__ import annotations

from collections.abc import Callable

from tiltx_mission.manipulator.maps import ArmMaps, log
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


def hardware_reason(maps: ArmMaps, sid: int, bits: int) -> str:
    return f"servo {maps.names([sid])} hardware error 0x{bits:02x} ({describe_hardware_error(bits)})"


def reading_fault(maps: ArmMaps, readings: dict[int, ServoReading], torque_expected: bool) -> tuple[str, str] | None:
    """(kind, reason) of the first fault a reading of the servos shows, None when every servo
    answered without a hardware error or alert (and, when ``torque_expected``, with torque on)."""
    missing = [i for i in maps.ids if i not in readings]
    if missing:
        return "missing", f"servo(s) {maps.names(missing)} not answering"
    for i in maps.ids:
        r = readings[i]
        if r.hardware_error:
            return "hardware", hardware_reason(maps, i, r.hardware_error)
        if r.alert:
            return "hardware", f"servo {maps.names([i])} raised its alert bit"
        if r.torque_enabled is False and torque_expected:
            return "torque", f"servo {maps.names([i])} has torque off"
    return None


def servo_problem(
    maps: ArmMaps, readings: dict[int, ServoReading], online: dict[int, bool], torque_expected: bool
) -> str | None:
    """What in the last readings still stands in the way of leaving a fault (None: nothing): a
    servo offline or not read, in hardware error, or (``torque_expected``) with torque off."""
    for i in maps.ids:
        if not online.get(i, False) or i not in readings:
            return f"servo {maps.names([i])} not answering"
        r = readings[i]
        if r.hardware_error:
            return hardware_reason(maps, i, r.hardware_error)
        if r.torque_enabled is False and torque_expected:
            return f"servo {maps.names([i])} has torque off"
    return None


class FaultMonitor:
    """The fault state (see the module docstring). ``listener(kind, reason)`` is called once when
    a fault is entered, after the state shows it (from the streaming task: keep it short)."""

    def __init__(self, bus_error_ticks: int, listener: Callable[[str, str], None] | None = None) -> None:
        self.bus_error_ticks = int(bus_error_ticks)
        self._listener = listener
        self._reason: str | None = None
        self._kind: str | None = None
        self._bus_errors = 0

    @property
    def active(self) -> bool:
        return self._reason is not None

    @property
    def reason(self) -> str | None:
        return self._reason

    @property
    def kind(self) -> str | None:
        """missing, hardware, torque, bus, tracking, limit or internal (None without a fault)."""
        return self._kind

    @property
    def bus_errors(self) -> int:
        """Failed bus transactions in a row (0 after a good one)."""
        return self._bus_errors

    def enter(self, kind: str, reason: str) -> bool:
        """Enter a fault (the first one counts: False when already in one)."""
        if self._reason is not None:
            return False
        self._reason, self._kind = reason, kind
        if self._listener is not None:
            try:
                self._listener(kind, reason)
            except Exception:
                log.exception("manipulator on_fault callback failed")
        return True

    def clear(self) -> None:
        self._reason = self._kind = None

    def bus_error(self, e: BusError) -> None:
        """A bus transaction failed; the ``bus_error_ticks``-th in a row is a fault."""
        self._bus_errors += 1
        if self._bus_errors >= self.bus_error_ticks and self._reason is None:
            self.enter("bus", f"bus error for {self._bus_errors} ticks in a row: {type(e).__name__}: {e}")

    def bus_ok(self) -> None:
        self._bus_errors = 0
