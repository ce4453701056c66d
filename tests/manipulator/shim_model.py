"""TEMPORARY: an ArmModel stand-in built from the kinematics helpers that have landed, used only
until tiltx_mission.kinematics.ArmModel is in the tree."""

from __future__ import annotations

import numpy as np

from tiltx_mission.kinematics.actuators import ActuatorMap
from tiltx_mission.kinematics.forward import chain_product
from tiltx_mission.kinematics.limits import Limits


class Stowed:
    tilt_rad = 0.0
    extension_m = 0.0
    kappa_per_m = 0.0
    phi_rad = 0.0


class ShimModel:
    def __init__(self, profile) -> None:
        self.p = profile
        self.act = ActuatorMap(profile)
        self.lim = Limits(profile)
        self.stowed = Stowed()
        g = profile.geometry
        self._kw = dict(s=g.s_m, length=g.section_length_m, offset=g.hinge_offset.m)

    def config_to_motors(self, a, b, k, p):
        return self.act.config_to_motors(a, b, k, p)

    def motors_to_config(self, q):
        return self.act.motors_to_config(q)

    def fk(self, a, b, k, p):
        return chain_product(a, b, k, p, **self._kw)

    def limit_violations(self, a, b, k, p):
        t = self.act.tendon_deltas(a, b, k, p)
        return self.lim.violations(np.asarray(a), np.asarray(b), np.asarray(k), t)
