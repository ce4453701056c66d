"""The maps between bus angles, motor angles and configurations: :class:`ArmMaps`, a value.

A motor angle in the axis frame ``q`` is ``direction·q + zero_offset_ticks·2π/4096`` on the bus
(profile ``servos.<role>``, bus order ``SERVO_ROLES``); the actuator map
(``model.config_to_motors`` / ``motors_to_config``) takes a configuration
``(tilt, extension, κ, φ)`` to the five motor angles and back, and the model's limits say which
configurations may be streamed. :class:`ArmMaps` is built once from the profile and the model
and never changes (its arrays are read-only); every part of the controller that maps or names a
servo holds the same one. It also carries what the profile writes into each servo about its
motion (Profile Velocity and Profile Acceleration, per motor), which the planner's motor caps
and the tracking judge's follower are derived from.

Also here: the configuration helpers (:func:`as_config`, :func:`arm_config`) and the
controller's one logger."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.manipulator.trajectory import EXT, KAPPA, PHI, TILT
from tiltx_mission.messages import ArmConfig
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile
from tiltx_mission.servo.bus import ServoReading

log = logging.getLogger("tiltx_mission.manipulator.controller")
"""The controller's one logger, for all its modules (named as before the split: log filters and
tests that capture it keep working)."""

TICKS_PER_REV = 4096
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV


def as_config(c: ArmConfig | Sequence[float] | np.ndarray) -> np.ndarray:
    """A configuration as the 4-vector ``(tilt_rad, extension_m, kappa_per_m, phi_rad)`` (a new array)."""
    if isinstance(c, ArmConfig):
        return np.array([c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad], dtype=float)
    if hasattr(c, "tilt_rad"):  # any object with the four fields (e.g. a kinematics config)
        return np.array([c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad], dtype=float)  # type: ignore[union-attr]
    a = np.asarray(c, dtype=float)
    if a.shape != (4,):
        raise ValueError("a configuration is (tilt_rad, extension_m, kappa_per_m, phi_rad)")
    return a.copy()


def arm_config(q: np.ndarray) -> ArmConfig:
    return ArmConfig(
        tilt_rad=float(q[TILT]), extension_m=float(q[EXT]), kappa_per_m=float(q[KAPPA]), phi_rad=float(q[PHI])
    )


def _frozen(values: Iterable[float]) -> np.ndarray:
    a = np.array(list(values), dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class ArmMaps:
    """Bus angle ↔ motor angle ↔ configuration, and the servos' names (see the module docstring).

    ``direction``, ``offset`` (rad), ``motor_vmax_rad_s`` (each servo's Profile Velocity; 0 means
    its no-load speed) and ``motor_amax_rad_s2`` (its Profile Acceleration; ``inf`` for 0,
    "unlimited") are per motor, in bus order ``SERVO_ROLES``; ``ids`` the servo ids in that order."""

    model: Any
    ids: tuple[int, ...]
    direction: np.ndarray
    offset: np.ndarray
    motor_vmax_rad_s: np.ndarray
    motor_amax_rad_s2: np.ndarray

    @classmethod
    def from_profile(cls, profile: HardwareProfile, model: Any) -> ArmMaps:
        servos = profile.servos
        axes = [servos.axis(r) for r in SERVO_ROLES]
        return cls(
            model=model,
            ids=servos.ids,
            direction=_frozen(a.direction for a in axes),
            offset=_frozen(a.zero_offset_ticks * RAD_PER_TICK for a in axes),
            motor_vmax_rad_s=_frozen(a.profile_velocity_rev_min * 2 * math.pi / 60.0 for a in axes),
            # profile acceleration 0 means "unlimited" on a Dynamixel
            motor_amax_rad_s2=_frozen(
                (a.profile_acceleration_rev_min2 / 3600.0 * 2 * math.pi)
                if a.profile_acceleration_rev_min2 > 0
                else math.inf
                for a in axes
            ),
        )

    # ------------------------------------------------------------------ bus ↔ motors

    def to_bus(self, motors: np.ndarray) -> np.ndarray:
        """Bus angles (rad) of motor angles in the axis frame (one row or many)."""
        return np.asarray(self.direction * motors + self.offset)

    def from_bus(self, bus_rad: np.ndarray) -> np.ndarray:
        """Motor angles in the axis frame of bus angles (rad)."""
        return np.asarray(self.direction * (bus_rad - self.offset))

    def motors_of(self, readings: dict[int, ServoReading]) -> np.ndarray:
        """The motor angles a reading of every servo shows."""
        return self.from_bus(np.array([readings[i].position_rad for i in self.ids], dtype=float))

    # ------------------------------------------------------------------ motors ↔ configurations

    def config_to_motors(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.config_to_motors(q[TILT], q[EXT], q[KAPPA], q[PHI]), dtype=float)

    def motors_to_config(self, motors: np.ndarray) -> np.ndarray:
        return as_config(self.model.motors_to_config(motors))

    def motors_within_limits(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(motor angles, within the limits) of rows of configurations, from one evaluation of
        the tendon map (``ArmModel.motors_within_limits``)."""
        motors, ok = self.model.motors_within_limits(qs[:, TILT], qs[:, EXT], qs[:, KAPPA], qs[:, PHI])
        return np.asarray(motors, dtype=float), np.asarray(ok, dtype=bool)

    def first_violation(self, qs: np.ndarray) -> str | None:
        """The first limit violated along rows of configurations (None when all pass)."""
        ok = np.asarray(self.model.within_limits(qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]), dtype=bool)
        if ok.all():
            return None
        q = qs[int(np.argmin(ok))]
        msgs = list(self.model.limit_violations(q[TILT], q[EXT], q[KAPPA], q[PHI]))
        return msgs[0] if msgs else "outside the limits"

    # ------------------------------------------------------------------ names

    def names(self, ids: Iterable[int]) -> str:
        """``tilt (id 4), tendon3 (id 3)``: servos by role and id, for messages."""
        out = []
        for i in ids:
            out.append(f"{SERVO_ROLES[self.ids.index(i)]} (id {i})" if i in self.ids else f"id {i}")
        return ", ".join(out)
