"""Bring-up and recovery of the servos: scan, configure (model check, EEPROM and RAM settings,
the indirect map, the read mode, the bus watchdog), reboot with the multi-turn restore, and
access to single control-table items for the bring-up tools. See "Multi-turn restore" in the
module docstring of :mod:`tiltx_mission.servo.dynamixel`."""

from __future__ import annotations

import time
from collections.abc import Iterable

import dynamixel_sdk as sdk

from tiltx_mission.profile import SERVO_ROLES
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.bus import BusError, ServoInfo, ServoMissing
from tiltx_mission.servo.dynamixel_core import log
from tiltx_mission.servo.dynamixel_reads import StateReads

CONFIGURE_PING_RETRIES = 2  # pings again of a servo silent at configure before it counts as missing


class Setup(StateReads):
    """The bus's scan, configure, reboot and register access (see the module docstring)."""

    # ---- scan / configure ---------------------------------------------------------------------
    async def scan(self, ids: Iterable[int] | None = None) -> list[ServoInfo]:
        targets = list(range(0, 253) if ids is None else ids)
        return await self._call(self._scan, targets)

    def _scan(self, ids: list[int]) -> list[ServoInfo]:
        found = []
        t = self.scan_timeout_ms()
        for i in ids:
            info = self._ping(i, t) or self._ping(i, t)  # one retry: a corrupt reply is not absence
            if info is not None:
                found.append(info)
        return found

    async def configure(self) -> None:
        await self._call(self._configure)

    def desired_settings(self) -> dict[int, list[tuple[str, int]]]:
        """What ``configure`` writes to each servo: (item name, raw value), EEPROM first."""
        s = self.servos
        out: dict[int, list[tuple[str, int]]] = {}
        for role in SERVO_ROLES:
            ax = s.axis(role)
            limit_ma = round(ax.current_limit_ma)
            items = [
                ("return_delay_time", s.return_delay_us // 2),
                ("operating_mode", ax.mode.register_value),
                ("current_limit", limit_ma),
                ("status_return_level", 2),
                ("profile_acceleration", ct.rev_min2_to_accel_units(ax.profile_acceleration_rev_min2)),
                ("profile_velocity", ct.rev_min_to_velocity_units(ax.profile_velocity_rev_min)),
                ("goal_current", limit_ma),
                ("bus_watchdog", s.bus_watchdog_ms // 20),
            ]
            out[ax.id] = items
        return out

    def _configure(self) -> None:
        t = self.scan_timeout_ms() * 3
        missing = [i for i in self.ids if self._ping(i, t) is None]
        for _ in range(CONFIGURE_PING_RETRIES):  # a reply late or lost once is not a missing servo
            if not missing:
                break
            self._drain()
            missing = [i for i in missing if self._ping(i, t) is None]
        if missing:
            raise ServoMissing(missing, self._missing_text(missing))
        # Watchdogs off while we work through the servos one by one (a servo that hears nothing
        # for 100 ms while the others are configured would trip), on again at the end.
        for dxl_id in self.ids:
            self._write_item(dxl_id, "bus_watchdog", 0)  # clears a tripped watchdog as well
        for dxl_id, items in self.desired_settings().items():
            model = self._read_item(dxl_id, "model_number")
            if model != self.servos.model_number:
                raise BusError(
                    f"{self._name(dxl_id)} is model {model}, the profile expects {self.servos.model_number} "
                    "(XL330-M288-T)"
                )
            eeprom = [(n, v) for n, v in items if ct.BY_NAME[n].eeprom and self._read_item(dxl_id, n) != v]
            if eeprom:  # EEPROM is writable only with torque off; otherwise torque is left as it is
                self._write_item(dxl_id, "torque_enable", 0)
                for name, value in eeprom:
                    self._write_item(dxl_id, name, value)
            for name, value in items:
                if ct.BY_NAME[name].eeprom or name == "bus_watchdog":
                    continue
                self._write_item(dxl_id, name, value)
            self._ensure_map([dxl_id])
        self._choose_read_mode()
        watchdog = self.servos.bus_watchdog_ms // 20
        if watchdog:
            for dxl_id in self.ids:
                self._write_item(dxl_id, "bus_watchdog", watchdog)
        self._last_tx = time.monotonic()

    # ---- reboot ---------------------------------------------------------------------------
    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        await self._call(self._reboot, int(id), bool(restore_multiturn))

    def _reboot(self, dxl_id: int, restore: bool) -> None:
        try:
            before = self._read_item(dxl_id, "present_position")
        except BusError:
            if dxl_id not in self._last_raw:
                raise
            before = self._last_raw[dxl_id]  # the last reading is the best we have
        self.port_handler.is_using = False
        self._sent_goals = None  # its Goal Position is gone with the reboot
        result, _error = self._ph.reboot(self.port_handler, dxl_id)
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:  # a late or garbled REBOOT status must not meet the pings
            self._drain()
        deadline = time.monotonic() + 3.0
        while self._ping(dxl_id, self.scan_timeout_ms()) is None:
            if time.monotonic() > deadline:
                raise ServoMissing([dxl_id], f"{self._name(dxl_id)} did not come back after REBOOT")
        after = self._read_item(dxl_id, "present_position")
        if restore:
            turns = round((before - after) / ct.TICKS_PER_REV)
            self.offset_ticks[dxl_id] = self.offset_ticks.get(dxl_id, 0) + turns * ct.TICKS_PER_REV
        else:
            self.offset_ticks[dxl_id] = 0
        self._last_raw[dxl_id] = after
        # RAM is back to defaults: restore our RAM settings and the indirect map, hold in place
        # (torque stays off)
        self._mapped.discard(dxl_id)
        self._restore_ram(dxl_id, after)
        log.info(
            "rebooted %s: position %d before, %d after, offset %d ticks",
            self._name(dxl_id),
            before,
            after,
            self.offset_ticks[dxl_id],
        )

    # ---- register access for bring-up tools -------------------------------------------------------
    async def read_item(self, dxl_id: int, name: str) -> int:
        """One control-table item by name (signed where the item is)."""
        return await self._call(self._read_item, dxl_id, name)

    async def write_item(self, dxl_id: int, name: str, value: int) -> int:
        """Write one item; returns the status error byte (alert bit included)."""
        return await self._call(self._write_item, dxl_id, name, value)
