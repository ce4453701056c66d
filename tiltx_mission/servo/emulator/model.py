"""One emulated XL330-M288-T: control table, motion, current, temperature, faults.

Physics runs on *simulated* time (the emulator's :class:`~tiltx_mission.clock.ScaledClock`):
``step(dt)`` integrates ``dt`` simulated seconds. Communication timing (bus watchdog, reboot
time, the wire model) is wall-clock time and lives in the server.

Model (plausible, not identified on a real servo):

* Motion toward the goal is a trapezoidal profile: speed up to Profile Velocity (112; 0 = the
  Velocity Limit 44), capped at the no-load speed ``MAX_SPEED_REV_MIN`` (~103 rev/min at 5 V),
  acceleration Profile Acceleration (108; 0 = unlimited). The goal is in the Present Position frame
  (Homing Offset 20 included). Extended (4) and current-based position (5) modes are multi-turn;
  position mode (3) requires goals within the position limits (48/52).
* Present Current = tendon load + inertia·acceleration + viscous·velocity + friction, capped at
  Current Limit (38) and, in current-based position mode, at |Goal Current| (102).
* Temperature: first-order, dT/dt = (K·I² − (T − T_amb)) / τ. Above Temperature Limit (31) →
  overheating.
* Hardware errors set a bit of register 70; when that bit is in Shutdown (63) torque goes off;
  while 70 ≠ 0 every status packet carries the alert bit. Only REBOOT clears 70.
* REBOOT: RAM (≥ 64) back to defaults, 70 cleared, and Present Position folded into one turn
  (the turn count lives in RAM on the real servo) — the shaft itself does not move.
"""

from __future__ import annotations

import math
import random
import struct

from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as p

MAX_SPEED_REV_MIN = 103.0
TICKS_PER_S_PER_REV_MIN = ct.TICKS_PER_REV / 60.0
AMBIENT_C = 25.0
THERMAL_GAIN_C_PER_A2 = 45.0  # steady-state rise at 1 A
THERMAL_TAU_S = 90.0
INERTIA_A_PER_RAD_S2 = 0.01
VISCOUS_A_PER_RAD_S = 0.006
FRICTION_A = 0.03
NOMINAL_VOLTAGE_V = 5.0
LOW_VOLTAGE_V = 3.2
VOLTAGE_DROOP_V_PER_A = 0.15
STALL_CURRENT_RISE_A_S = 1.5
OVERLOAD_AFTER_S = 1.0  # at the current cap this long → overload
SUBSTEP_S = 0.002  # integration sub-step where the motion has no closed form (simulated seconds)
MAX_SUBSTEPS = 100  # per step: a long step is sub-stepped more coarsely, never more often


_UFMT = {1: "<B", 2: "<H", 4: "<I"}
_SFMT = {1: "<b", 2: "<h", 4: "<i"}
# name -> (address, unsigned format, read format, mask)
_FMT = {
    it.name: (it.address, _UFMT[it.size], (_SFMT if it.signed else _UFMT)[it.size], (1 << (8 * it.size)) - 1)
    for it in ct.ITEMS
}


class VirtualServo:
    def __init__(self, dxl_id: int, baud_code: int = 3, seed: int = 0) -> None:
        self.table = bytearray(ct.TABLE_SIZE)
        for it in ct.ITEMS:
            self._put(it, it.default)
        self._put(ct.BY_NAME["id"], dxl_id)
        self._put(ct.BY_NAME["baud_rate"], baud_code)
        # physics (raw ticks: Present Position without Homing Offset)
        self.pos = 0.0
        self.vel = 0.0
        self.acc = 0.0
        self.current_a = 0.0
        self.temp_c = AMBIENT_C
        self.load_a = 0.0
        self.at_cap_s = 0.0
        # faults
        self.unplugged = False
        self.mute = False  # processes instructions but never answers
        self.corrupt_rate = 0.0
        self.low_voltage = False
        self.stalled = False
        self.rng = random.Random(seed * 7919 + dxl_id)
        # communication state (wall clock, set by the server)
        self.last_comm_wall = 0.0
        self.booting_until = 0.0
        self.watchdog_tripped = False
        self.registered: tuple[int, bytes] | None = None
        self.dirty = False
        self.sync_output()

    # ---- control table access -------------------------------------------------------------
    def _put(self, it: ct.Item, value: int) -> None:
        addr, ufmt, _, mask = _FMT[it.name]
        struct.pack_into(ufmt, self.table, addr, value & mask)

    def get(self, name: str) -> int:
        addr, _, fmt, _ = _FMT[name]
        value: int = struct.unpack_from(fmt, self.table, addr)[0]
        return value

    def set(self, name: str, value: int) -> None:
        addr, ufmt, _, mask = _FMT[name]
        struct.pack_into(ufmt, self.table, addr, value & mask)

    @property
    def id(self) -> int:
        return self.get("id")

    @property
    def torque(self) -> bool:
        return self.get("torque_enable") == 1

    @property
    def mode(self) -> int:
        return self.get("operating_mode")

    @property
    def hw_error(self) -> int:
        return self.get("hardware_error_status")

    def error_byte(self, err: int = 0) -> int:
        return (err & 0x7F) | (p.ERR_ALERT if self.hw_error else 0)

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length < 1 or address < 0 or address + length > ct.TABLE_SIZE:
            return p.ERR_ACCESS, b""
        if self.dirty:
            self.sync_output()
        out = bytearray(self.table[address : address + length])
        lo = max(address, ct.ADDR_INDIRECT_DATA)
        hi = min(address + length, ct.ADDR_INDIRECT_DATA + ct.INDIRECT_SLOTS)
        for a in range(lo, hi):  # indirect data: the byte its indirect address points at
            k = a - ct.ADDR_INDIRECT_DATA
            target = (
                self.table[ct.ADDR_INDIRECT_ADDRESS + 2 * k] | self.table[ct.ADDR_INDIRECT_ADDRESS + 2 * k + 1] << 8
            )
            out[a - address] = self.table[target]
        return p.ERR_NONE, bytes(out)

    def check_write(self, address: int, data: bytes) -> int:
        """The error number a WRITE of ``data`` at ``address`` would get (0 = accepted)."""
        end = address + len(data)
        if not data or address < 0 or end > ct.TABLE_SIZE:
            return p.ERR_ACCESS
        a = address
        while a < end:
            it = ct.BY_ADDRESS.get(a)
            if it is None:
                return p.ERR_ACCESS  # not an item (reserved) or the middle of one
            if a + it.size > end:
                return p.ERR_DATA_LENGTH
            if not it.writable:
                return p.ERR_ACCESS
            if it.name.startswith("indirect_data_"):
                k = a - ct.ADDR_INDIRECT_DATA
                target = int.from_bytes(
                    self.table[ct.ADDR_INDIRECT_ADDRESS + 2 * k : ct.ADDR_INDIRECT_ADDRESS + 2 * k + 2], "little"
                )
                t_it = ct.BY_ADDRESS.get(target)
                if t_it is None or t_it.size != 1 or not t_it.writable or t_it.name.startswith("indirect_data_"):
                    return p.ERR_ACCESS  # not emulated: write-through to multi-byte items
                err = self.check_write(target, data[a - address : a - address + 1])
                if err:
                    return err
            if it.eeprom and self.torque:
                return p.ERR_ACCESS  # EEPROM is locked while torque is on
            raw = int.from_bytes(data[a - address : a - address + it.size], "little")
            value = ct.to_signed(raw, it.size) if it.signed else raw
            if it.name == "bus_watchdog" and (value == 0 or 1 <= value <= 127):
                pass
            elif it.lo is not None and it.hi is not None and not it.lo <= value <= it.hi:
                return p.ERR_DATA_RANGE
            err = self._check_limits(it, value)
            if err:
                return err
            a += it.size
        return p.ERR_NONE

    def _check_limits(self, it: ct.Item, value: int) -> int:
        if it.name in ("goal_position", "goal_velocity", "goal_current", "goal_pwm") and self.watchdog_tripped:
            return p.ERR_DATA_RANGE  # goals are refused until Bus Watchdog is written 0
        if (
            it.name == "goal_position"
            and self.mode == ct.MODE_POSITION
            and not (self.get("min_position_limit") <= value <= self.get("max_position_limit"))
        ):
            return p.ERR_DATA_LIMIT
        if it.name == "goal_current" and abs(value) > self.get("current_limit"):
            return p.ERR_DATA_LIMIT
        if it.name == "goal_velocity" and abs(value) > self.get("velocity_limit"):
            return p.ERR_DATA_LIMIT
        return p.ERR_NONE

    def write(self, address: int, data: bytes) -> int:
        err = self.check_write(address, data)
        if err:
            return err
        a = address
        end = address + len(data)
        while a < end:
            it = ct.BY_ADDRESS[a]
            raw = int.from_bytes(data[a - address : a - address + it.size], "little")
            value = ct.to_signed(raw, it.size) if it.signed else raw
            self._apply(it, value)
            a += it.size
        self.dirty = True  # outputs (moving status, present position with a new offset) follow lazily
        return p.ERR_NONE

    def _apply(self, it: ct.Item, value: int) -> None:
        name = it.name
        if name.startswith("indirect_data_"):
            k = it.address - ct.ADDR_INDIRECT_DATA
            target = int.from_bytes(
                self.table[ct.ADDR_INDIRECT_ADDRESS + 2 * k : ct.ADDR_INDIRECT_ADDRESS + 2 * k + 2], "little"
            )
            self._apply(ct.BY_ADDRESS[target], value)
            return
        if name == "torque_enable" and value == 1 and self.hw_error & self.get("shutdown"):
            return  # a servo in shutdown ignores torque on until rebooted
        if name == "torque_enable" and value == 1 and not self.torque:
            self.vel = 0.0  # like the real servo, it then heads for Goal Position as it stands
        if name == "bus_watchdog" and value == 0:
            self.watchdog_tripped = False
        if name == "operating_mode" and value != self.mode:
            self.pos = float(self.pos % ct.TICKS_PER_REV) if value == ct.MODE_POSITION else self.pos
        self._put(it, value)

    # ---- lifecycle ------------------------------------------------------------------------
    def reboot(self) -> None:
        """RAM to defaults, hardware error cleared, position folded into one turn."""
        keep = bytes(self.table[:64])
        for it in ct.ITEMS:
            if not it.eeprom:
                self._put(it, it.default)
        self.table[:64] = keep
        self.pos = float(self.pos % ct.TICKS_PER_REV)
        self.vel = 0.0
        self.acc = 0.0
        self.current_a = 0.0
        self.at_cap_s = 0.0
        self.watchdog_tripped = False
        self.registered = None
        self.set("goal_position", round(self.pos) + self.get("homing_offset"))
        self.sync_output()

    def moving_now(self) -> bool:
        return abs(self.vel) > 1.0

    def factory_reset(self, option: int) -> None:
        keep_id = self.get("id")
        keep_baud = self.get("baud_rate")
        for it in ct.ITEMS:
            self._put(it, it.default)
        if option in (0x01, 0x02):
            self.set("id", keep_id)
        if option == 0x02:
            self.set("baud_rate", keep_baud)
        self.reboot()

    def hardware_fault(self, bits: int) -> None:
        self.set("hardware_error_status", self.hw_error | bits)
        if bits & self.get("shutdown"):
            self.set("torque_enable", 0)
            self.vel = 0.0

    def trip_watchdog(self) -> None:
        """The host went quiet for longer than Bus Watchdog: stop where we are."""
        self.watchdog_tripped = True
        self.set("bus_watchdog", -1)
        self.set("goal_position", round(self.pos) + self.get("homing_offset"))
        self.vel = 0.0

    # ---- physics --------------------------------------------------------------------------
    def _current_cap_a(self) -> float:
        cap = self.get("current_limit")
        if self.mode == ct.MODE_CURRENT_BASED_POSITION:
            cap = min(cap, abs(self.get("goal_current")))
        return cap * ct.CURRENT_UNIT_A

    def step(self, dt: float) -> None:
        """Integrate ``dt`` simulated seconds, however long: the whole interval is always
        integrated (a servo whose emulator thread was held up has still moved for all that time).

        The cost does not grow with ``dt`` where the motion has a closed form — at rest, torque
        off, unplugged, velocity mode, and the position modes with Profile Acceleration 0 (the
        shipped profile: the servo heads for its goal at its speed cap) — so a ``--time-scale X``
        run, whose steps are X times longer, costs the same CPU per wall second as a run at
        scale 1 (with 2 ms sub-steps it cost X times more: at X = 50 more than the core the
        emulator shares with the supervisor). There the interval is advanced exactly and only
        its last ``SUBSTEP_S`` is sub-stepped as before, so the current and acceleration read
        back are those of the last 2 ms. Otherwise (a finite Profile Acceleration, a stall) it
        is sub-stepped, at most ``MAX_SUBSTEPS`` times."""
        if dt <= 0:
            return
        n = math.ceil(dt / SUBSTEP_S)
        if n > 2 and self._exact_motion():
            self._advance_exact(dt - SUBSTEP_S)
            self._step(SUBSTEP_S)
        else:
            # sub-steps keep the profile integration stable at coarse ticks
            n = max(1, min(n, MAX_SUBSTEPS))
            h = dt / n
            for _ in range(n):
                self._step(h)
        self.sync_output()

    def _exact_motion(self) -> bool:
        """True when :meth:`_advance_exact` integrates any interval exactly (see :meth:`step`)."""
        if self.unplugged or not self.torque:
            return True
        if self.stalled:
            return False
        mode = self.mode
        if mode in (ct.MODE_POSITION, ct.MODE_EXTENDED_POSITION, ct.MODE_CURRENT_BASED_POSITION):
            return self.get("profile_acceleration") <= 0
        return True  # velocity mode (constant speed); current / PWM modes: the shaft holds

    def _advance_exact(self, h: float) -> None:
        """``h`` seconds in one go, in the cases of :meth:`_exact_motion`: the same motion as the
        sub-steps of :meth:`_step` (which move ``min(v·h, |error|)`` toward the goal per step),
        split at the arrival; temperature first-order, solved exactly over each phase."""
        if self.unplugged:
            self.vel = self.acc = self.current_a = 0.0
            self._heat(h, 0.0)
            return
        cap = self._current_cap_a()
        if not self.torque:
            self.vel = self.acc = self.current_a = 0.0
            self.at_cap_s = 0.0
            self._phase(h, 0.0, cap)
            return
        mode = self.mode
        phases: list[tuple[float, float]] = []  # (duration, velocity in ticks/s)
        if mode == ct.MODE_VELOCITY:
            v_goal = self.get("goal_velocity") * ct.VELOCITY_UNIT_REV_MIN * TICKS_PER_S_PER_REV_MIN
            vmax = self._speed_cap_ticks_s()
            v = max(-vmax, min(vmax, v_goal))
            self.pos += v * h
            phases.append((h, v))
        elif mode in (ct.MODE_POSITION, ct.MODE_EXTENDED_POSITION, ct.MODE_CURRENT_BASED_POSITION):
            target = float(self.get("goal_position") - self.get("homing_offset"))
            err = target - self.pos
            vmax = self._speed_cap_ticks_s()
            t_arrive = abs(err) / vmax if vmax > 0 else math.inf
            if err and t_arrive <= h:
                self.pos = target
                phases += [(t_arrive, math.copysign(vmax, err)), (h - t_arrive, 0.0)]
            elif err:
                self.pos += math.copysign(vmax * h, err)
                phases.append((h, math.copysign(vmax, err)))
            else:
                phases.append((h, 0.0))
        else:
            phases.append((h, 0.0))
        for d, v in phases:
            self.vel = v
            i = self.load_a + VISCOUS_A_PER_RAD_S * v * ct.RAD_PER_TICK
            if abs(v) > 1.0:
                i += math.copysign(FRICTION_A, v)
            if d > 0:
                self._phase(d, max(-cap, min(cap, i)), cap)
        self.acc = 0.0

    def _phase(self, d: float, current_a: float, cap: float) -> None:
        """``d`` seconds at a constant current: overload, temperature and voltage as in
        :meth:`_step`."""
        self.current_a = current_a
        if self.torque and cap > 0 and abs(current_a) >= 0.98 * cap:
            self.at_cap_s += d
            if self.at_cap_s >= OVERLOAD_AFTER_S:
                self.hardware_fault(ct.HW_OVERLOAD)
        else:
            self.at_cap_s = 0.0
        self._heat(d, current_a)
        if self.temp_c > self.get("temperature_limit"):
            self.hardware_fault(ct.HW_OVERHEATING)
        v = self.voltage_v
        if not self.get("min_voltage_limit") * 0.1 <= v <= self.get("max_voltage_limit") * 0.1:
            self.hardware_fault(ct.HW_INPUT_VOLTAGE)

    def _heat(self, d: float, current_a: float) -> None:
        t_inf = AMBIENT_C + THERMAL_GAIN_C_PER_A2 * current_a**2
        self.temp_c = t_inf + (self.temp_c - t_inf) * math.exp(-d / THERMAL_TAU_S)

    def _step(self, h: float) -> None:
        if self.unplugged:
            self.vel = 0.0
            self.acc = 0.0
            self.current_a = 0.0
            self.temp_c += (AMBIENT_C - self.temp_c) * h / THERMAL_TAU_S
            return
        cap = self._current_cap_a()
        v_old = self.vel
        if not self.torque:
            self.vel = 0.0
            self.acc = 0.0
            self.current_a = 0.0
            self.at_cap_s = 0.0
        elif self.stalled:
            self.vel = 0.0
            self.acc = 0.0
            target = self.get("goal_position") - self.get("homing_offset")
            if abs(target - self.pos) > 2:
                self.current_a = min(cap, abs(self.current_a) + STALL_CURRENT_RISE_A_S * h)
            else:
                self.current_a = self.load_a
        else:
            self._move(h)
            self.acc = (self.vel - v_old) / h
            rad_s = self.vel * ct.RAD_PER_TICK
            rad_s2 = self.acc * ct.RAD_PER_TICK
            i = self.load_a + INERTIA_A_PER_RAD_S2 * rad_s2 + VISCOUS_A_PER_RAD_S * rad_s
            if abs(self.vel) > 1.0:
                i += math.copysign(FRICTION_A, self.vel)
            self.current_a = max(-cap, min(cap, i))
        # overload: at the current cap for too long
        if self.torque and cap > 0 and abs(self.current_a) >= 0.98 * cap:
            self.at_cap_s += h
            if self.at_cap_s >= OVERLOAD_AFTER_S:
                self.hardware_fault(ct.HW_OVERLOAD)
        else:
            self.at_cap_s = 0.0
        # temperature
        heat = THERMAL_GAIN_C_PER_A2 * self.current_a**2
        self.temp_c += (heat - (self.temp_c - AMBIENT_C)) * h / THERMAL_TAU_S
        if self.temp_c > self.get("temperature_limit"):
            self.hardware_fault(ct.HW_OVERHEATING)
        # input voltage
        v = self.voltage_v
        if not self.get("min_voltage_limit") * 0.1 <= v <= self.get("max_voltage_limit") * 0.1:
            self.hardware_fault(ct.HW_INPUT_VOLTAGE)

    @property
    def voltage_v(self) -> float:
        base = LOW_VOLTAGE_V if self.low_voltage else NOMINAL_VOLTAGE_V
        return base - VOLTAGE_DROOP_V_PER_A * abs(self.current_a)

    def _speed_cap_ticks_s(self) -> float:
        vlim = self.get("velocity_limit")
        pv = self.get("profile_velocity")
        units = min(pv, vlim) if pv > 0 else vlim
        rev_min = min(units * ct.VELOCITY_UNIT_REV_MIN, MAX_SPEED_REV_MIN)
        return rev_min * TICKS_PER_S_PER_REV_MIN

    def _move(self, h: float) -> None:
        mode = self.mode
        if mode == ct.MODE_VELOCITY:
            v_goal = self.get("goal_velocity") * ct.VELOCITY_UNIT_REV_MIN * TICKS_PER_S_PER_REV_MIN
            self.vel = max(-self._speed_cap_ticks_s(), min(self._speed_cap_ticks_s(), v_goal))
            self.pos += self.vel * h
            return
        if mode not in (ct.MODE_POSITION, ct.MODE_EXTENDED_POSITION, ct.MODE_CURRENT_BASED_POSITION):
            self.vel = 0.0  # current / PWM modes: not modelled, the shaft holds
            return
        target = float(self.get("goal_position") - self.get("homing_offset"))
        err = target - self.pos
        vmax = self._speed_cap_ticks_s()
        pa = self.get("profile_acceleration")
        if pa <= 0:  # unlimited acceleration: full speed at once
            step = min(vmax * h, abs(err))
            self.pos += math.copysign(step, err) if err else 0.0
            self.vel = math.copysign(step / h, err) if err else 0.0
            return
        a = pa * ct.ACCEL_UNIT_REV_MIN2 / 3600.0 * ct.TICKS_PER_REV
        # discrete braking curve: the speed from which steps of a·h stop exactly at the target
        ah2 = 0.5 * a * h
        v_brake = -ah2 + math.sqrt(ah2 * ah2 + 2.0 * a * abs(err))
        v_des = math.copysign(min(vmax, v_brake), err) if err else 0.0
        self.vel += max(-a * h, min(a * h, v_des - self.vel))
        new = self.pos + self.vel * h
        if err and (target - new) * err <= 0:
            # arrived (a goal moved in front of a fast shaft is reached without the overshoot a
            # real servo would make)
            new = target
            self.vel = 0.0
        self.pos = new

    def sync_output(self) -> None:
        """Write the physics state into the read-only registers."""
        self.dirty = False
        offset = self.get("homing_offset")
        self.set("present_position", round(self.pos) + offset)
        self.set("position_trajectory", round(self.pos) + offset)
        vel_units = round(self.vel / TICKS_PER_S_PER_REV_MIN / ct.VELOCITY_UNIT_REV_MIN)
        self.set("present_velocity", vel_units)
        self.set("velocity_trajectory", vel_units)
        self.set("present_current", round(self.current_a / ct.CURRENT_UNIT_A))
        cap = max(self._current_cap_a(), 1e-6)
        self.set("present_pwm", round(max(-1.0, min(1.0, self.current_a / cap)) * 885))
        self.set("present_input_voltage", round(self.voltage_v / ct.VOLTAGE_UNIT_V))
        self.set("present_temperature", max(0, min(255, round(self.temp_c))))
        threshold = self.get("moving_threshold")
        moving = abs(vel_units) > threshold
        self.set("moving", 1 if moving else 0)
        target = self.get("goal_position") - offset
        in_pos = abs(target - self.pos) <= 20
        self.set("moving_status", (1 if in_pos else 0) | (2 if moving else 0))
