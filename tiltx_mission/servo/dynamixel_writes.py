"""Writes that command the servos: torque on and off (holding where the shaft is), the goal sync
write of each cycle (goals equal to the last ones written go out again only every
``GOAL_RESEND_S``), and the re-arming of a tripped bus watchdog before goals go out. See "Bus
watchdog" in the module docstring of :mod:`tiltx_mission.servo.dynamixel`."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping

import dynamixel_sdk as sdk

from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import BusError, ServoHardwareError
from tiltx_mission.servo.dynamixel_core import DynamixelCore, log

GOAL_RESEND_S = 0.2  # goals equal to the last ones written go out again at least this often

EXTENDED_RANGE_TICKS = 1_048_575


class GoalWrites(DynamixelCore):
    """The bus's torque and goal writes, and the bus watchdog (see the module docstring)."""

    # ---- torque / goals / watchdog --------------------------------------------------------------
    async def set_torque(self, enabled: bool, ids: Iterable[int] | None = None) -> None:
        await self._call(self._set_torque, bool(enabled), list(self.ids if ids is None else ids))

    def _set_torque(self, enabled: bool, ids: list[int]) -> None:
        for i in ids:
            if enabled:
                # hold where the shaft is: a stale Goal Position would make the servo jump
                raw = self._read_item(i, "present_position")
                self._write_item(i, "goal_position", raw)
            err = self._write_item(i, "torque_enable", 1 if enabled else 0)
            if enabled and err & proto.ERR_ALERT:
                bits = self._read_item(i, "hardware_error_status")
                if bits and self._read_item(i, "torque_enable") == 0:
                    raise ServoHardwareError(
                        i, bits, f"{self._name(i)} refuses torque: hardware error {ct.hw_error_text(bits)} (reboot it)"
                    )

    def _goal_ticks(self, dxl_id: int, rad: float) -> int:
        raw = ct.rad_to_ticks(rad) - self.offset_ticks.get(dxl_id, 0)
        if not -EXTENDED_RANGE_TICKS <= raw <= EXTENDED_RANGE_TICKS:
            raise ValueError(f"goal {rad:.3f} rad for {self._name(dxl_id)} is outside the servo's ±256 turns")
        return raw

    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        ticks = {i: self._goal_ticks(i, r) for i, r in goals_rad.items()}
        await self._call(self._write_goals, ticks)

    def _write_goals(self, ticks: dict[int, int]) -> None:
        """The goal sync write. Goals equal to the last ones written, with no other write since,
        are re-sent only every ``GOAL_RESEND_S`` (a sync write has no reply: a lost one is
        repaired by then): the arm at rest streams the same goals at 25 Hz, and its state read
        feeds the servos' bus watchdog as well as a write would (ROBOTIS: the watchdog counts
        every instruction packet). ``last_goal_write_s`` is then the cycle's time: those goals
        are the ones in effect."""
        self._maybe_rearm_watchdog()
        now = time.monotonic()
        if ticks == self._sent_goals and now - self._sent_at < GOAL_RESEND_S:
            self.stats["goal_writes_skipped"] = self.stats.get("goal_writes_skipped", 0) + 1
            self.last_goal_write_s = now
            return
        param: list[int] = []
        for i, raw in ticks.items():
            param.append(i)
            param += ct.to_unsigned(raw, 4).to_bytes(4, "little")
        self.port_handler.is_using = False
        # the SDK's sync write (what GroupSyncWrite.txPacket sends), without rebuilding its dict
        result = self._ph.syncWriteTxOnly(self.port_handler, ct.ADDR_GOAL_POSITION, 4, param, len(param))
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            self._sent_goals = None
            raise BusError(f"{self.port_name}: goal sync write failed: {self._ph.getTxRxResult(result)}")
        self.last_goal_write_s = self._sent_at = self._last_tx
        self._sent_goals = dict(ticks)

    def _maybe_rearm_watchdog(self) -> None:
        wd_s = self.servos.bus_watchdog_ms / 1000.0
        if wd_s <= 0:
            return
        if self._tripped:  # seen in the last state read: re-arm those now, no need to ask
            ids, self._tripped = sorted(self._tripped), set()
            self._rearm_watchdog(ids, known_tripped=True)
        if time.monotonic() - self._last_tx < 0.5 * wd_s:
            return
        self._rearm_watchdog(list(self.ids))

    def _rearm_watchdog(self, ids: list[int], known_tripped: bool = False) -> list[int]:
        """Re-arm those of ``ids`` whose bus watchdog tripped (write 0, then the value): read 98
        of each first, unless the state read already said so (``known_tripped``)."""
        rearmed = []
        value = self.servos.bus_watchdog_ms // 20
        for i in ids:
            try:
                if known_tripped or ct.to_signed(self._read_item(i, "bus_watchdog"), 1) < 0:
                    self._write_item(i, "bus_watchdog", 0)
                    self._write_item(i, "bus_watchdog", value)
                    rearmed.append(i)
            except BusError:
                continue  # a missing servo shows up in the next read
        if rearmed:
            if not known_tripped:
                self._rearmed_unread.update(rearmed)
            self.stats["watchdog_rearm"] += len(rearmed)
            log.warning("bus watchdog had tripped on %s; re-armed", rearmed)
        return rearmed

    async def clear_watchdog(self, ids: Iterable[int] | None = None) -> list[int]:
        """Re-arm servos whose bus watchdog tripped; returns their ids."""
        return await self._call(self._rearm_watchdog, list(self.ids if ids is None else ids))
