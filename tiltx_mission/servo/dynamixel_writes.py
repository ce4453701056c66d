"""What commands the servos: the bus watchdog, torque, and the goals of each cycle.

:class:`Watchdog` owns Bus Watchdog (98): off while configure works through the servos, on at
its end, which servos the last state read saw tripped, which ones were re-armed before any read
saw the trip (the next read reports them as tripped), and the re-arming itself (write 0, then
the value). The state reader tells it what each reading's register 98 said
(:meth:`Watchdog.report`); the goal writer asks it to re-arm before goals go out
(:meth:`Watchdog.before_goals`).

:class:`GoalWriter` owns the goals last written: torque on and off (holding where the shaft
is), the conversion of goals to ticks (the multi-turn offset, the servo's range), and the goal
sync write of each cycle (goals equal to the last ones written go out again only every
``GOAL_RESEND_S``). Its :meth:`GoalWriter.write` is the one call through which a cycle's goals
reach the line: the bus's cycles and streams call it through ``bus.goals``, so a test may wrap
it (hold the bus thread up before or after a write, count the writes).

See "Bus watchdog" in the module docstring of :mod:`tiltx_mission.servo.dynamixel`.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Mapping

from tiltx_mission.profile import Servos
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import BusError, ServoHardwareError
from tiltx_mission.servo.dynamixel_setup import Offsets
from tiltx_mission.servo.dynamixel_transport import Transport, log

GOAL_RESEND_S = 0.2  # goals equal to the last ones written go out again at least this often

EXTENDED_RANGE_TICKS = 1_048_575
_GOAL_PARAM = struct.Struct("<Bi")  # a sync write's id and its 4-byte Goal Position (signed: ±256 turns fit)


class Watchdog:
    """Bus Watchdog (98): arming, trips seen, re-arming (see the module docstring). Owner-thread
    methods."""

    def __init__(self, transport: Transport, servos: Servos) -> None:
        self._transport = transport
        self._ids = servos.ids
        self._value = servos.bus_watchdog_ms // 20  # register units of 20 ms; 0: off
        self._period_s = servos.bus_watchdog_ms / 1000.0
        self._tripped: set[int] = set()  # bus watchdog tripped in the last state read
        # re-armed after a trip no state read has shown (found at a write after a quiet line):
        # the next read reports them as tripped, so the caller knows they stood still meanwhile
        self._rearmed_unread: set[int] = set()

    def disarm(self) -> None:
        """Every servo's watchdog off (a servo that hears nothing for 100 ms while the others are
        configured one by one would trip); clears a tripped watchdog as well."""
        for dxl_id in self._ids:
            self._transport.write_item(dxl_id, "bus_watchdog", 0)

    def arm(self) -> None:
        """Every servo's watchdog on at the profile's value (none when it is 0)."""
        if self._value:
            for dxl_id in self._ids:
                self._transport.write_item(dxl_id, "bus_watchdog", self._value)

    def report(self, dxl_id: int, tripped: bool) -> bool:
        """A state read's register 98 of one servo (``tripped``: it read −1); whether the reading
        reports the servo as tripped since the last read (also when it was re-armed before any
        read saw the trip)."""
        if tripped:
            self._tripped.add(dxl_id)
        if dxl_id in self._rearmed_unread:  # tripped since the last read, re-armed before this one
            self._rearmed_unread.discard(dxl_id)
            return True
        return tripped

    def before_goals(self) -> None:
        """Before goals go out: re-arm the servos the last read saw tripped, and after a quiet
        line (more than half the watchdog since the last instruction) ask every servo."""
        if self._period_s <= 0:
            return
        if self._tripped:  # seen in the last state read: re-arm those now, no need to ask
            ids, self._tripped = sorted(self._tripped), set()
            self.rearm(ids, known_tripped=True)
        if time.monotonic() - self._transport.last_tx < 0.5 * self._period_s:
            return
        self.rearm(list(self._ids))

    def rearm(self, ids: list[int], known_tripped: bool = False) -> list[int]:
        """Re-arm those of ``ids`` whose bus watchdog tripped (write 0, then the value): read 98
        of each first, unless the state read already said so (``known_tripped``). Their ids."""
        t = self._transport
        rearmed = []
        for i in ids:
            try:
                if known_tripped or ct.to_signed(t.read_item(i, "bus_watchdog"), 1) < 0:
                    t.write_item(i, "bus_watchdog", 0)
                    t.write_item(i, "bus_watchdog", self._value)
                    rearmed.append(i)
            except BusError:
                continue  # a missing servo shows up in the next read
        if rearmed:
            if not known_tripped:
                self._rearmed_unread.update(rearmed)
            t.count("watchdog_rearm", len(rearmed))
            log.warning("bus watchdog had tripped on %s; re-armed", rearmed)
        return rearmed


class GoalWriter:
    """Torque and the goals of each cycle (see the module docstring). :meth:`ticks` runs
    anywhere; the others on the owner thread."""

    def __init__(self, transport: Transport, watchdog: Watchdog, offsets: Offsets) -> None:
        self._transport = transport
        self._watchdog = watchdog
        self._offsets = offsets
        self._sent_goals: dict[int, int] | None = None  # the last goal sync write, until it failed
        self._sent_at = 0.0
        self._sent_writes = 0  # the transport's single writes when they went out
        self._last_write_s: float | None = None

    @property
    def last_write_s(self) -> float | None:
        """``time.monotonic()`` when the goals in effect went out (None before the first);
        ``ServoBus.last_goal_write_s``."""
        return self._last_write_s

    def set_torque(self, enabled: bool, ids: list[int]) -> None:
        t = self._transport
        for i in ids:
            if enabled:
                # hold where the shaft is: a stale Goal Position would make the servo jump
                raw = t.read_item(i, "present_position")
                t.write_item(i, "goal_position", raw)
            err = t.write_item(i, "torque_enable", 1 if enabled else 0)
            if enabled and err & proto.ERR_ALERT:
                bits = t.read_item(i, "hardware_error_status")
                if bits and t.read_item(i, "torque_enable") == 0:
                    raise ServoHardwareError(
                        i, bits, f"{t.name(i)} refuses torque: hardware error {ct.hw_error_text(bits)} (reboot it)"
                    )

    def ticks(self, goals_rad: Mapping[int, float]) -> dict[int, int]:
        """Goals in radians as Goal Position ticks (the multi-turn offset taken off); ValueError
        for a goal outside the servo's ±256 turns."""
        out = {}
        for i, rad in goals_rad.items():
            raw = ct.rad_to_ticks(rad) - self._offsets.ticks(i)
            if not -EXTENDED_RANGE_TICKS <= raw <= EXTENDED_RANGE_TICKS:
                raise ValueError(f"goal {rad:.3f} rad for {self._transport.name(i)} is outside the servo's ±256 turns")
            out[i] = raw
        return out

    def write(self, ticks: dict[int, int]) -> None:
        """The goal sync write of a cycle, the watchdog re-armed first where it tripped. Goals
        equal to the last ones written, with no other write since (:attr:`Transport.writes`), are
        re-sent only every ``GOAL_RESEND_S`` (a sync write has no reply: a lost one is repaired by
        then): the arm at rest streams the same goals at 25 Hz, and its state read feeds the
        servos' bus watchdog as well as a write would (ROBOTIS: the watchdog counts every
        instruction packet). :attr:`last_write_s` is then the cycle's time: those goals are the
        ones in effect."""
        self._watchdog.before_goals()
        t = self._transport
        now = time.monotonic()
        if ticks == self._sent_goals and t.writes == self._sent_writes and now - self._sent_at < GOAL_RESEND_S:
            t.count("goal_writes_skipped")
            self._last_write_s = now
            return
        param = b"".join([_GOAL_PARAM.pack(i, raw) for i, raw in ticks.items()])
        try:
            sent = t.sync_write(ct.ADDR_GOAL_POSITION, 4, param, "goal sync write")
        except BusError:
            self._sent_goals = None
            raise
        self._last_write_s = self._sent_at = sent
        self._sent_goals = dict(ticks)
        self._sent_writes = t.writes
