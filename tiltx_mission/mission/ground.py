"""The arm and the ground: how high the tip is above the ground for a hub height and arm poses.

Conventions: {U} is the vehicle frame of the kinematic model (x forward, y left, z up, origin at
the hub); PX4 local NED has D down, relative to home, and home is where the vehicle stood on its
landing gear, so the hub is ``airframe.gear_height_m`` above the ground at D = 0. With the vehicle
level (a hover), the tip is ``gear_height_m − D + z_U(tip)`` above the ground. The check judges
the tip, the arm's lowest point while its tangent points downwards (a constant-curvature section
bent by at most 90° from a downward tilt); a pose whose section curls back up is judged by its
tip too, which is then a little optimistic — it is the documented limit of this check.

On a calibrated profile the plan judges each pose by the lower of two tips: constant curvature's
and the calibrated model's (:meth:`~tiltx_mission.kinematics.tip.TipSolver.physical_tip`, the
tip the real arm sags to; at tilt 90° with a bend up it hangs ~200 mm below constant
curvature's on the shipped arm's model), so neither model's optimism passes a pose; the
automatic stow (:attr:`~tiltx_mission.kinematics.ArmModel.stowed`) clears on both too.

A path between two poses is judged on samples of the straight line in configuration space
(:func:`sweep`): the controller's moves and the failsafe retract to stow follow such lines (the
retract backs out of an insertion first, along the same straight line in extension).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.kinematics import ArmModel

F64 = NDArray[np.float64]

SWEEP_SAMPLES = 24


def tip_heights_above_ground_m(model: ArmModel, configs: F64, hub_height_m: float | F64) -> F64:
    """Tip heights above the ground (m) of configurations ``configs`` (N, 4: tilt, extension, κ,
    φ) with the hub ``hub_height_m`` above the ground (scalar or (N,)), vehicle level."""
    c = np.asarray(configs, dtype=float).reshape(-1, 4)
    tip = model.tip_position_u(c[:, 0], c[:, 1], c[:, 2], c[:, 3])
    return np.asarray(hub_height_m, dtype=float) + tip[..., 2]


def sweep(a: Sequence[float], b: Sequence[float], n: int = SWEEP_SAMPLES) -> F64:
    """``n`` configurations on the straight line from ``a`` to ``b`` (both ends included)."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(a, dtype=float)[None, :] * (1.0 - t) + np.asarray(b, dtype=float)[None, :] * t


def lowest(
    model: ArmModel, configs: F64, hub_height_m: float, physical_tip_u: Callable[[F64], F64] | None = None
) -> tuple[float, F64, str]:
    """The lowest tip height above the ground among ``configs``, the configuration there and
    the model that put it lowest (``constant_curvature`` or ``physical``). ``physical_tip_u``:
    the calibrated model's tips (N, 3) in {U} of configurations (N, 4), judged too."""
    c = np.asarray(configs, dtype=float).reshape(-1, 4)
    h = tip_heights_above_ground_m(model, c, hub_height_m)
    which = np.zeros(len(c), dtype=bool)
    if physical_tip_u is not None:
        hp = np.asarray(hub_height_m, dtype=float) + np.asarray(physical_tip_u(c), dtype=float).reshape(-1, 3)[:, 2]
        which = hp < h
        h = np.minimum(h, hp)
    i = int(np.argmin(h))
    return float(h[i]), c[i], "physical" if which[i] else "constant_curvature"
