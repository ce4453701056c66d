"""Bring-up and recovery of the servos, and the multi-turn offsets.

:class:`Offsets` owns the per-servo *software* multi-turn offset (``offset_ticks``: added to
every position read, subtracted from every goal written) and the last raw position each servo
reported, from which a lost turn count is restored. See "Multi-turn restore" in the module
docstring of :mod:`tiltx_mission.servo.dynamixel`.

:class:`Configurator` owns what the bus writes to set the servos up: the settings the profile
asks for (:meth:`~Configurator.desired_settings`), the indirect map that gathers the state
items into one block (which servos have it: RAM, so gone after a reboot or a power cycle),
scan, the configure steps, reboot with the multi-turn restore, and the recovery of a servo that
lost its RAM behind our back. It works through the :class:`~.dynamixel_transport.Transport` and
tells :class:`Offsets` what it found; the bus watchdog's register is the
:class:`~.dynamixel_writes.Watchdog`'s, and the order of a whole ``configure`` is the bus's
(:meth:`tiltx_mission.servo.dynamixel.DynamixelBus.configure`).
"""

from __future__ import annotations

import time

from tiltx_mission.profile import SERVO_ROLES, Servos
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.bus import BusError, ServoInfo, ServoMissing
from tiltx_mission.servo.dynamixel_transport import Transport, log

CONFIGURE_PING_RETRIES = 2  # pings again of a servo silent at configure before it counts as missing


class Offsets:
    """Multi-turn software offsets and the last raw positions (see the module docstring)."""

    def __init__(self, ids: tuple[int, ...]) -> None:
        self._ticks: dict[int, int] = {i: 0 for i in ids}
        self._last_raw: dict[int, int] = {}

    def ticks(self, dxl_id: int) -> int:
        """The offset of one servo, ticks."""
        return self._ticks.get(dxl_id, 0)

    def as_dict(self) -> dict[int, int]:
        """Every servo's offset, ticks (a copy)."""
        return dict(self._ticks)

    def last_raw(self, dxl_id: int) -> int | None:
        """The last raw Present Position the servo reported (ticks, without the offset)."""
        return self._last_raw.get(dxl_id)

    def saw(self, dxl_id: int, raw: int) -> None:
        """A raw Present Position just read."""
        self._last_raw[dxl_id] = raw

    def unfold(self, dxl_id: int, raw: int) -> int:
        """A raw Present Position just read (kept: :meth:`saw`) as the multi-turn position, ticks:
        the raw one plus the offset (one call per servo and cycle)."""
        self._last_raw[dxl_id] = raw
        return raw + self._ticks.get(dxl_id, 0)

    def keep_turns(self, dxl_id: int, before: int, after: int) -> None:
        """The servo's position folded from ``before`` to ``after`` (raw ticks): keep the whole
        turns it lost in the offset."""
        turns = round((before - after) / ct.TICKS_PER_REV)
        self._ticks[dxl_id] = self._ticks.get(dxl_id, 0) + turns * ct.TICKS_PER_REV

    def reset(self, dxl_id: int) -> None:
        self._ticks[dxl_id] = 0


class Configurator:
    """Scan, configure steps, reboot, the state map and lost-RAM recovery (see the module
    docstring). Owner-thread methods."""

    def __init__(self, transport: Transport, servos: Servos, offsets: Offsets) -> None:
        self._transport = transport
        self._servos = servos
        self._ids = servos.ids
        self._offsets = offsets
        self._mapped: set[int] = set()  # servos whose indirect addresses hold our state map

    # ---- scan / configure ---------------------------------------------------------------------
    def scan(self, ids: list[int]) -> list[ServoInfo]:
        t = self._transport
        found = []
        timeout = t.scan_timeout_ms()
        for i in ids:
            info = t.ping(i, timeout) or t.ping(i, timeout)  # one retry: a corrupt reply is not absence
            if info is not None:
                found.append(info)
        return found

    def desired_settings(self) -> dict[int, list[tuple[str, int]]]:
        """What ``configure`` writes to each servo: (item name, raw value), EEPROM first."""
        s = self._servos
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

    def check_present(self) -> None:
        """Ping every servo (again, after a drain, up to ``CONFIGURE_PING_RETRIES`` times for those
        silent: a reply late or lost once is not a missing servo); :class:`ServoMissing` names
        those that stay silent."""
        t = self._transport
        timeout = t.scan_timeout_ms() * 3
        missing = [i for i in self._ids if t.ping(i, timeout) is None]
        for _ in range(CONFIGURE_PING_RETRIES):
            if not missing:
                break
            t.drain()
            missing = [i for i in missing if t.ping(i, timeout) is None]
        if missing:
            raise ServoMissing(missing, t.missing_text(missing))

    def write_settings(self) -> None:
        """Each servo: its model checked, the EEPROM items that differ (torque off only then),
        the RAM items but the bus watchdog (the :class:`~.dynamixel_writes.Watchdog`'s), the
        state map."""
        t = self._transport
        for dxl_id, items in self.desired_settings().items():
            model = t.read_item(dxl_id, "model_number")
            if model != self._servos.model_number:
                raise BusError(
                    f"{t.name(dxl_id)} is model {model}, the profile expects {self._servos.model_number} (XL330-M288-T)"
                )
            eeprom = [(n, v) for n, v in items if ct.BY_NAME[n].eeprom and t.read_item(dxl_id, n) != v]
            if eeprom:  # EEPROM is writable only with torque off; otherwise torque is left as it is
                t.write_item(dxl_id, "torque_enable", 0)
                for name, value in eeprom:
                    t.write_item(dxl_id, name, value)
            for name, value in items:
                if ct.BY_NAME[name].eeprom or name == "bus_watchdog":
                    continue
                t.write_item(dxl_id, name, value)
            self.map_state([dxl_id])

    # ---- the state map ---------------------------------------------------------------------------
    def map_state(self, ids: list[int]) -> None:
        """Point Indirect Address 1..17 of each of ``ids`` at the state items
        (:data:`ct.STATE_MAP`): RAM, so after every reboot or power cycle again."""
        if not ids:
            return
        data = list(b"".join(a.to_bytes(2, "little") for a in ct.STATE_MAP))
        for i in ids:
            # retried like every other transaction (the write is idempotent): one late reply on a
            # loaded machine must not fail the setup
            self._transport.write_block(
                i, ct.ADDR_INDIRECT_ADDRESS, data, "write indirect addresses", "writing the indirect addresses"
            )
            self._mapped.add(i)

    def ensure_mapped(self, ids: list[int]) -> None:
        """:meth:`map_state` for those of ``ids`` that do not have the map (before each read)."""
        self.map_state([i for i in ids if i not in self._mapped])

    # ---- reboot, lost RAM ------------------------------------------------------------------------
    def reboot(self, dxl_id: int, restore: bool) -> None:
        t, offsets = self._transport, self._offsets
        try:
            before = t.read_item(dxl_id, "present_position")
        except BusError:
            last = offsets.last_raw(dxl_id)
            if last is None:
                raise
            before = last  # the last reading is the best we have
        t.reboot(dxl_id)
        deadline = time.monotonic() + 3.0
        while t.ping(dxl_id, t.scan_timeout_ms()) is None:
            if time.monotonic() > deadline:
                raise ServoMissing([dxl_id], f"{t.name(dxl_id)} did not come back after REBOOT")
        after = t.read_item(dxl_id, "present_position")
        if restore:
            offsets.keep_turns(dxl_id, before, after)
        else:
            offsets.reset(dxl_id)
        offsets.saw(dxl_id, after)
        # RAM is back to defaults: restore our RAM settings and the indirect map, hold in place
        # (torque stays off)
        self._mapped.discard(dxl_id)
        self._restore_ram(dxl_id, after)
        log.info(
            "rebooted %s: position %d before, %d after, offset %d ticks",
            t.name(dxl_id),
            before,
            after,
            offsets.ticks(dxl_id),
        )

    def recover_lost_ram(self, dxl_id: int) -> tuple[bytes, int]:
        """The canary says the servo lost its RAM without our REBOOT (a power cycle or brown-out):
        its turn count is gone too. Restore the map and our RAM settings, and the multi-turn offset
        from the last position we read (best effort: right if the shaft moved less than half a
        turn meanwhile). Torque stays off, as the servo left it. Returns the state block read
        again (and its status error byte)."""
        t, offsets = self._transport, self._offsets
        t.count("ram_lost")
        self._mapped.discard(dxl_id)
        after = t.read_item(dxl_id, "present_position")
        before = offsets.last_raw(dxl_id)
        if before is not None:
            offsets.keep_turns(dxl_id, before, after)
        self._restore_ram(dxl_id, after)
        log.warning(
            "%s lost its RAM (power cycle?): position %s before, %d after; multi-turn offset now %d ticks; torque off",
            t.name(dxl_id),
            before,
            after,
            offsets.ticks(dxl_id),
        )
        return t.read_block(dxl_id, ct.STATE_BLOCK_ADDRESS, ct.STATE_BLOCK_SIZE, "read state block")

    def _restore_ram(self, dxl_id: int, raw_position: int) -> None:
        for name, value in self.desired_settings().get(dxl_id, []):
            if not ct.BY_NAME[name].eeprom and value != 0:
                self._transport.write_item(dxl_id, name, value)
        self._transport.write_item(dxl_id, "goal_position", raw_position)  # hold in place when torque comes on
        self.map_state([dxl_id])
