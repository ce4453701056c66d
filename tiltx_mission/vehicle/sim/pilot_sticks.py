"""The simulated vehicle's manual modes from the pilot's sticks: PX4's position mode (POSCTL) in
miniature, as its FlightTaskManualPosition / ManualAltitude do (pure, time passed in).

Sticks (:class:`Sticks`) are MAVLink MANUAL_CONTROL normalised: ``x`` pitch (forward +),
``y`` roll (right +), ``r`` yaw (right +) in -1..1, ``z`` throttle 0..1 with 0.5 centred (PX4's
position and altitude modes climb above the centre and descend below it).

* **POSCTL**: a stick outside the deadzone (``MPC_HOLD_DZ``) asks for a velocity in the vehicle's
  own heading frame (forward, right), shaped by PX4's expo (``MPC_XY_MAN_EXPO``) and scaled by
  ``MPC_VEL_MANUAL``; centred, the vehicle brakes and holds where it stopped (the position lock).
  The throttle asks for a climb or descent rate (``MPC_Z_VEL_MAX_UP`` / ``_DN``), centred it holds
  the altitude. The yaw stick asks for a yaw rate (``MPC_MAN_Y_MAX``); centred it holds the heading.
* **ALTCTL**: the same without the horizontal lock (centred: no horizontal velocity asked, the
  vehicle drifts with the wind).
* **STABILIZED / MANUAL / ACRO**: no lock at all, on either axis (a crude stand-in: the point-mass
  model has no attitude loop).

The result is a :class:`~tiltx_mission.vehicle.sim.dynamics.Setpoint` for the position controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.sim.dynamics import Setpoint

STICK_MODES = frozenset(
    {FlightMode.posctl, FlightMode.altctl, FlightMode.stabilized, FlightMode.manual, FlightMode.acro}
)
"""The modes the sticks fly (the others are PX4's automatic modes)."""


@dataclass(frozen=True)
class Sticks:
    x: float = 0.0  # pitch: forward +
    y: float = 0.0  # roll: right +
    z: float = 0.5  # throttle 0..1, 0.5 centred
    r: float = 0.0  # yaw: right +

    @classmethod
    def from_manual_control(cls, x: int, y: int, z: int, r: int) -> Sticks:
        """MAVLink MANUAL_CONTROL (x, y, r in -1000..1000, z 0..1000)."""

        def c(v: float, lo: float, hi: float) -> float:
            return max(lo, min(hi, v))

        return cls(c(x / 1000.0, -1, 1), c(y / 1000.0, -1, 1), c(z / 1000.0, 0, 1), c(r / 1000.0, -1, 1))


CENTRED = Sticks()


@dataclass
class StickParams:
    """PX4's parameters of the manual modes (defaults as PX4's)."""

    vel_manual_m_s: float = 10.0  # MPC_VEL_MANUAL
    hold_dz: float = 0.1  # MPC_HOLD_DZ
    xy_expo: float = 0.6  # MPC_XY_MAN_EXPO
    z_expo: float = 0.6  # MPC_Z_MAN_EXPO
    z_vel_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_down_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    yaw_rate_max_rad_s: float = math.radians(150.0)  # MPC_MAN_Y_MAX
    brake_s: float = 0.6  # how far ahead the lock is placed while braking (v * brake_s)


def _dz_expo(v: float, dz: float, expo: float) -> float:
    """PX4's math::expo_deadzone: 0 inside the deadzone, rescaled outside, then the expo curve."""
    a = abs(v)
    if a <= dz:
        return 0.0
    u = (a - dz) / (1.0 - dz)
    return math.copysign((1.0 - expo) * u + expo * u * u * u, v)


class StickModel:
    """POSCTL / ALTCTL / the unlocked modes from the sticks (see the module docstring)."""

    def __init__(self, params: StickParams | None = None) -> None:
        self.p = params or StickParams()
        self._lock_xy: tuple[float, float] | None = None
        self._lock_z: float | None = None
        self._yaw_sp: float | None = None

    def reset(self) -> None:
        """A new mode or a new arming: the locks are taken afresh."""
        self._lock_xy = self._lock_z = self._yaw_sp = None

    def descending(self, sticks: Sticks) -> bool:
        """The throttle asks to go down (for the land detector)."""
        return sticks.z - 0.5 < -0.5 * self.p.hold_dz

    def setpoint(
        self,
        mode: FlightMode,
        sticks: Sticks,
        position: tuple[float, float, float] | list[float],
        velocity: tuple[float, float, float] | list[float],
        yaw: float,
        dt: float,
    ) -> Setpoint:
        p = self.p
        fwd = _dz_expo(sticks.x, p.hold_dz, p.xy_expo)
        right = _dz_expo(sticks.y, p.hold_dz, p.xy_expo)
        up = _dz_expo(2.0 * (sticks.z - 0.5), p.hold_dz, p.z_expo)
        yaw_in = _dz_expo(sticks.r, p.hold_dz, 0.0)
        c, s = math.cos(yaw), math.sin(yaw)
        vn = p.vel_manual_m_s * (c * fwd - s * right)
        ve = p.vel_manual_m_s * (s * fwd + c * right)
        vd = -up * (p.z_vel_up_m_s if up > 0 else p.z_vel_down_m_s)
        # yaw: a rate while deflected, the heading held when centred
        if self._yaw_sp is None or yaw_in != 0.0:
            self._yaw_sp = yaw if self._yaw_sp is None else self._yaw_sp
            self._yaw_sp = (self._yaw_sp + yaw_in * p.yaw_rate_max_rad_s * dt + math.pi) % (2 * math.pi) - math.pi
        lock_xy = mode == FlightMode.posctl
        lock_z = mode in (FlightMode.posctl, FlightMode.altctl)
        # horizontal
        n_sp: float | None = None
        e_sp: float | None = None
        if lock_xy and fwd == 0.0 and right == 0.0:
            if self._lock_xy is None:
                self._lock_xy = (position[0] + velocity[0] * p.brake_s, position[1] + velocity[1] * p.brake_s)
            n_sp, e_sp = self._lock_xy
        else:
            self._lock_xy = None
        # vertical
        d_sp: float | None = None
        if lock_z and up == 0.0:
            if self._lock_z is None:
                self._lock_z = min(0.0, position[2] + velocity[2] * 0.3)
            d_sp = self._lock_z
        else:
            self._lock_z = None
        return Setpoint(
            (n_sp, e_sp, d_sp),
            velocity=(vn if n_sp is None else 0.0, ve if e_sp is None else 0.0, vd if d_sp is None else 0.0),
            yaw=self._yaw_sp,
            v_xy_max=max(p.vel_manual_m_s, 0.1),
            v_up_max=p.z_vel_up_m_s,
            v_down_max=p.z_vel_down_m_s,
        )
