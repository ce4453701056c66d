"""Point-mass multirotor with a PX4-like cascaded position controller (pure, time passed in).

State: position and velocity in local NED (m, m/s), yaw (rad). The controller is PX4's
structure in miniature: position P → velocity setpoint (limited horizontally to ``v_xy_max``,
vertically to ``v_up_max`` / ``v_down_max``) → velocity PI → acceleration (limited to
``a_xy_max`` / ``a_z_max``). The ground is ``down = 0`` (flat, at home altitude).

Disturbances make holding imperfect, as on the real vehicle:

* ``force_ned_n`` — a constant external force (N), e.g. the reaction of the arm on a wall;
* ``wind_ned_m_s`` — wind; drag pulls the vehicle towards the wind velocity;
* ``gust_accel_m_s2`` — turbulence: a random (Ornstein–Uhlenbeck) acceleration with this
  standard deviation and a 2 s correlation time, from a seeded generator (reproducible).

The velocity integrator rejects a constant force over a few seconds, so a fresh push moves the
vehicle by decimetres before it recovers.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field


def _clamp_norm2(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0:
        s = limit / n
        return x * s, y * s
    return x, y


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Limits:
    v_xy_max: float = 5.0  # MPC_XY_CRUISE (reposition speed)
    v_up_max: float = 3.0  # MPC_Z_VEL_MAX_UP
    v_down_max: float = 1.5  # MPC_Z_VEL_MAX_DN
    a_xy_max: float = 3.0  # MPC_ACC_HOR
    a_z_max: float = 4.0
    yaw_rate_max: float = math.radians(60.0)  # MPC_YAWRAUTO_MAX


@dataclass
class Gains:
    pos_p: float = 0.95  # MPC_XY_P / MPC_Z_P
    vel_p: float = 1.8  # MPC_XY_VEL_P_ACC
    vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    i_max: float = 2.0  # m/s² of integrator authority
    yaw_p: float = 2.8  # MC_YAW_P


@dataclass
class Setpoint:
    """What the position controller tracks. ``position`` None components mean "no position
    control on that axis": use ``velocity`` (feed-forward or rate) instead."""

    position: tuple[float | None, float | None, float | None]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float | None = None
    v_xy_max: float | None = None
    v_up_max: float | None = None
    v_down_max: float | None = None


@dataclass
class PointMass:
    mass_kg: float = 2.0
    drag_per_s: float = 0.3  # linear drag (acceleration per m/s of air speed)
    limits: Limits = field(default_factory=Limits)
    gains: Gains = field(default_factory=Gains)
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float = 0.0
    force_ned_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_accel_m_s2: float = 0.0
    seed: int = 0
    accel_cmd: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _integ: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _gust: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    @property
    def on_ground(self) -> bool:
        return self.position[2] >= -1e-3

    def reset_controller(self) -> None:
        self._integ = [0.0, 0.0, 0.0]

    def step(self, dt: float, sp: Setpoint | None) -> None:
        """Advance ``dt`` seconds. ``sp`` None: motors off (disarmed)."""
        if dt <= 0:
            return
        lim, g = self.limits, self.gains
        if sp is None:
            self.accel_cmd = [0.0, 0.0, 0.0]
            self.reset_controller()
            if self.on_ground:
                self.velocity = [0.0, 0.0, 0.0]
                self.position[2] = 0.0
                return
            acc = [0.0, 0.0, 9.81]  # falling
        else:
            vsp = [0.0, 0.0, 0.0]
            for i in range(3):
                p = sp.position[i]
                vsp[i] = sp.velocity[i] + (g.pos_p * (p - self.position[i]) if p is not None else 0.0)
            vxy = sp.v_xy_max if sp.v_xy_max is not None else lim.v_xy_max
            vsp[0], vsp[1] = _clamp_norm2(vsp[0], vsp[1], vxy)
            up = sp.v_up_max if sp.v_up_max is not None else lim.v_up_max
            down = sp.v_down_max if sp.v_down_max is not None else lim.v_down_max
            vsp[2] = max(-up, min(down, vsp[2]))
            acc = [0.0, 0.0, 0.0]
            for i in range(3):
                err = vsp[i] - self.velocity[i]
                self._integ[i] = max(-g.i_max, min(g.i_max, self._integ[i] + g.vel_i * err * dt))
                acc[i] = g.vel_p * err + self._integ[i]
            acc[0], acc[1] = _clamp_norm2(acc[0], acc[1], lim.a_xy_max)
            acc[2] = max(-lim.a_z_max, min(lim.a_z_max, acc[2]))
            self.accel_cmd = list(acc)
            if sp.yaw is not None:
                err = _wrap_pi(sp.yaw - self.yaw)
                rate = max(-lim.yaw_rate_max, min(lim.yaw_rate_max, g.yaw_p * err))
                self.yaw = _wrap_pi(self.yaw + rate * dt)
        # Disturbances act on the airborne vehicle only (the ground holds it otherwise).
        airborne = sp is not None and not (self.on_ground and acc[2] >= 0)
        if airborne:
            tau = 2.0
            a = math.exp(-dt / tau)
            b = self.gust_accel_m_s2 * math.sqrt(max(0.0, 1 - a * a))
            for i in range(3):
                self._gust[i] = a * self._gust[i] + b * self._rng.gauss(0.0, 1.0)
                acc[i] += (
                    self.force_ned_n[i] / self.mass_kg
                    + self.drag_per_s * (self.wind_ned_m_s[i] - self.velocity[i])
                    + self._gust[i] * (0.3 if i == 2 else 1.0)
                )
        for i in range(3):
            self.velocity[i] += acc[i] * dt
            self.position[i] += self.velocity[i] * dt
        if self.position[2] > 0.0:  # on the ground
            self.position[2] = 0.0
            self.velocity = [0.0, 0.0, min(0.0, self.velocity[2])]
            self._integ[0] = self._integ[1] = 0.0
        if self.on_ground and (sp is None or (sp.position[2] is not None and sp.position[2] >= 0.0)):
            self.velocity[0] = self.velocity[1] = 0.0

    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad: the tilt a multirotor needs for the commanded acceleration."""
        ax, ay = self.accel_cmd[0], self.accel_cmd[1]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        fwd = c * ax + s * ay
        right = -s * ax + c * ay
        pitch = -math.atan2(fwd, 9.81)
        roll = math.atan2(right, 9.81)
        return roll, pitch, self.yaw


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX (3-2-1) Euler angles → quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
