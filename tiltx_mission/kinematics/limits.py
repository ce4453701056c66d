"""Configuration limits from the hardware profile, with messages that say which limit and by how much.

Checked: tilt α in [tilt_min, tilt_max], extension β in [extension_min, extension_max],
|κ| ≤ limits.max_curvature_per_m, and tendon travel |Δl_i| ≤ limits.max_tendon_travel_mm for the
total Δl_i of eq Del_L_all (what the spool must take from its zero). A value within
``LIMIT_TOLERANCE`` of a bound (rounding from a round trip) passes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]

LIMIT_TOLERANCE = 1e-9
"""Slack on every bound, in the SI unit of the quantity."""

MAX_MESSAGES = 10


class Limits:
    def __init__(self, profile: HardwareProfile) -> None:
        g, lim = profile.geometry, profile.limits
        self.tilt = g.tilt_range_rad
        self.extension = g.extension_range_m
        self.kappa_max = lim.max_curvature_per_m
        self.travel_max = lim.max_tendon_travel_m

    def masks(self, alpha: F64, beta: F64, kappa: F64, tendon: F64) -> NDArray[np.bool_]:
        """True where a configuration is within every limit."""
        tol = LIMIT_TOLERANCE
        ok = (alpha >= self.tilt[0] - tol) & (alpha <= self.tilt[1] + tol)
        ok &= (beta >= self.extension[0] - tol) & (beta <= self.extension[1] + tol)
        ok &= np.abs(kappa) <= self.kappa_max + tol
        ok &= np.all(np.abs(tendon) <= self.travel_max + tol, axis=-1)
        return np.asarray(ok)

    def violations(self, alpha: F64, beta: F64, kappa: F64, tendon: F64) -> list[str]:
        a, b, k = np.broadcast_arrays(alpha, beta, kappa)
        batch = a.ndim > 0 and a.size > 1
        fa, fb, fk = a.ravel(), b.ravel(), k.ravel()
        ft = np.broadcast_to(tendon, (*a.shape, 3)).reshape(-1, 3)
        bad = np.flatnonzero(~self.masks(fa, fb, fk, ft))
        out: list[str] = []
        tol = LIMIT_TOLERANCE
        for i in bad:
            where = "[" + ", ".join(str(int(j)) for j in np.unravel_index(i, a.shape)) + "] " if batch else ""
            msgs: list[str] = []
            lo_t, hi_t = (math.degrees(x) for x in self.tilt)
            msgs += _range("tilt", math.degrees(fa[i]), lo_t, hi_t, "deg", math.degrees(tol))
            msgs += _range("extension", fb[i] * 1e3, self.extension[0] * 1e3, self.extension[1] * 1e3, "mm", tol * 1e3)
            if abs(fk[i]) > self.kappa_max + tol:
                msgs.append(
                    f"curvature |{fk[i]:.3f}| 1/m above max {self.kappa_max:.3f} 1/m by {_by(abs(fk[i]) - self.kappa_max, 3)} 1/m"
                )
            for c in range(3):
                t = abs(ft[i, c])
                if t > self.travel_max + tol:
                    msgs.append(
                        f"tendon {c + 1} travel |{ft[i, c] * 1e3:.2f}| mm above max {self.travel_max * 1e3:.2f} mm "
                        f"by {_by((t - self.travel_max) * 1e3, 2)} mm"
                    )
            out += [where + m for m in msgs]
            if len(out) >= MAX_MESSAGES:
                break
        n_bad = len(bad)
        if batch and n_bad and len(out) >= MAX_MESSAGES:
            out.append(f"({n_bad} of {a.size} configurations outside the limits)")
        return out


def _by(x: float, digits: int) -> str:
    """An overrun with the given decimals, or two significant digits when that would show 0."""
    text = f"{x:.{digits}f}"
    return text if float(text) != 0.0 else f"{x:.2g}"


def _range(name: str, v: float, lo: float, hi: float, unit: str, tol: float) -> list[str]:
    if v < lo - tol:
        return [f"{name} {v:.1f} {unit} below min {lo:.1f} {unit} by {_by(lo - v, 1)} {unit}"]
    if v > hi + tol:
        return [f"{name} {v:.1f} {unit} above max {hi:.1f} {unit} by {_by(v - hi, 1)} {unit}"]
    return []
