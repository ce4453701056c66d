"""Simulation glue: tendon load in the servo emulator from the commanded bending.

A bent section pulls on the cables on the inside of the bend. :class:`TendonLoad` is a
controller listener that sets each tendon servo's holding current in the emulator
(``emulator.set_load(id, amps)``) to ``base_a + amps_per_rad · max(0, κL·cos(φ − θ_i))`` — the
bend angle seen by cable i. The numbers are placeholders (no measured backbone stiffness yet); the
point is that currents, temperatures and the overload rule in the emulator respond to the arm's
shape as on hardware.
"""

from __future__ import annotations

import math
from typing import Any

from tiltx_mission.manipulator.controller import ManipulatorController
from tiltx_mission.manipulator.streaming import TickRecord
from tiltx_mission.profile import HardwareProfile


class TendonLoad:
    def __init__(
        self,
        emulator: Any,
        profile: HardwareProfile,
        amps_per_rad: float = 0.3,
        base_a: float = 0.02,
        min_change_a: float = 0.01,
    ) -> None:
        self.emulator = emulator
        g = profile.geometry
        self.length = g.section_length_m
        self.angles = g.cable_angles_rad
        self.ids = profile.servos.ids[:3]
        self.amps_per_rad = amps_per_rad
        self.base_a = base_a
        self.min_change_a = min_change_a
        self.loads: dict[int, float] = {}

    def load_a(self, kappa_per_m: float, phi_rad: float) -> tuple[float, float, float]:
        bend = kappa_per_m * self.length
        out = [self.base_a + self.amps_per_rad * max(0.0, bend * math.cos(phi_rad - th)) for th in self.angles]
        return (out[0], out[1], out[2])

    def __call__(self, tick: TickRecord) -> None:
        for sid, amps in zip(self.ids, self.load_a(tick.commanded[2], tick.commanded[3]), strict=True):
            if abs(self.loads.get(sid, -1.0) - amps) >= self.min_change_a:
                self.emulator.set_load(sid, amps)
                self.loads[sid] = amps

    def attach(self, controller: ManipulatorController) -> Any:
        """Add as a listener; returns the remover."""
        return controller.add_listener(self)
