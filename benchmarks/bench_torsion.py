"""Torsion (#18): the reduced physical model against the Cosserat rod over the workspace, with and
without the twist, and what the twist costs.

The shipped sim arm with its friction off (the rod has none), commanded through the shipped
profile at tilt 0, 30, 60, 90 deg, bends κ = 2.5, 5, 7.5 1/m (slices 2-4's), bending planes
φ = 0..330 deg every 30 deg (144 configurations); for each, the reduced model's equilibrium gives
the base tensions and the rod (RK4 shooting, GJ = EI/1.33) is solved with them
(:func:`tiltx_mission.kinematics.cosserat.departure`). Prints the tip distance between the two,
per tilt and per bending plane, and the reduced model's solve time with and without the twist.

    nice .venv/bin/python benchmarks/bench_torsion.py
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.cosserat import departure
from tiltx_mission.kinematics.physical import PhysicalArm

TILTS = (0.0, 30.0, 60.0, 90.0)
KAPPAS = (2.5, 5.0, 7.5)
PHIS = tuple(range(0, 360, 30))


def main() -> None:
    model = ArmModel()
    flat = PhysicalArm()  # the shipped model: no twist
    twist = PhysicalArm(mechanics=replace(flat.mech, poisson=0.33))
    a, p, k = np.meshgrid(np.radians(TILTS), np.radians(PHIS), KAPPAS, indexing="ij")
    q = model.config_to_motors(a.ravel(), 0.0, k.ravel(), p.ravel())
    for name, arm in (("without twist", flat), ("with twist", twist)):
        best = math.inf
        for _ in range(3):
            t = time.perf_counter()
            st = arm.solve(q)
            best = min(best, time.perf_counter() - t)
        assert st.converged.all()
        print(f"reduced model {name}: {best / len(q) * 1e3:.1f} ms per configuration (batch of {len(q)}, best of 3)")
    print()
    no = departure(flat, q)
    yes = departure(twist, q)
    dn = no.torsion_m.reshape(a.shape) * 1e3
    dy = yes.torsion_m.reshape(a.shape) * 1e3
    dd = no.discretisation_m.reshape(a.shape) * 1e3
    print("tip distance reduced model - Cosserat rod (GJ = EI/1.33), mm, max (mean) over bends and planes")
    print("| tilt | without twist | with twist | torsion-free rod vs reduced (discretisation) |")
    print("| ---: | ---: | ---: | ---: |")
    for i, tilt in enumerate(TILTS):
        print(
            f"| {tilt:.0f} deg | {dn[i].max():.2f} ({dn[i].mean():.2f}) | {dy[i].max():.2f} ({dy[i].mean():.2f}) "
            f"| {dd[i].max():.2f} |"
        )
    print(f"| all | {dn.max():.2f} ({dn.mean():.2f}) | {dy.max():.2f} ({dy.mean():.2f}) | {dd.max():.2f} |")
    print()
    print("without twist, by bending plane (max over the three bends), mm")
    print("| tilt | " + " | ".join(f"φ {v}" for v in PHIS) + " |")
    print("| ---: |" + " ---: |" * len(PHIS))
    for i, tilt in enumerate(TILTS):
        print(f"| {tilt:.0f} deg | " + " | ".join(f"{v:.1f}" for v in dn[i].max(axis=1)) + " |")
    print()
    s0 = flat.solve(q)
    s1 = twist.solve(q)
    e = np.linalg.norm(s0.tip_u - s1.tip_u, axis=-1) * 1e3
    print(f"the twist's effect on the shipped sim arm (friction on): max {e.max():.2f} mm, mean {e.mean():.2f} mm")


if __name__ == "__main__":
    main()
