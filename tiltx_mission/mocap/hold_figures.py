"""PX4's hold distance during the arm moves, from a flight log (the figure of issue #24).

While the vehicle is in the air and the arm is out of stow, each ``/vehicle/state`` position's
distance from the hold target (the latest ``/mission/progress`` ``hold_target_ned_m``): what PX4
holds while the arm moves, on whatever positioning the mission flew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class HoldFigures:
    n: int
    p50_m: float
    p95_m: float
    max_m: float

    def format(self) -> str:
        return f"hold distance during arm moves: p50 {self.p50_m:.3f} m, p95 {self.p95_m:.3f} m, max {self.max_m:.3f} m ({self.n} states)"


def hold_distances(path: str | Path) -> list[float]:
    """Each in-air vehicle state's distance (m) from the hold target while the arm is out of stow."""
    from tiltx_mission.flightlog.reader import read_log

    target: Any = None
    deployed = False
    out: list[float] = []
    for r in read_log(path, ["/vehicle/state", "/manipulator/state", "/mission/progress"]):
        d = r.data
        if r.topic == "/mission/progress":
            target = d.get("hold_target_ned_m")
        elif r.topic == "/manipulator/state":
            deployed = d.get("stowed") is False
        elif deployed and target is not None and d.get("in_air") and d.get("position_ned_m") is not None:
            out.append(math.dist(d["position_ned_m"], target))
    return out


def hold_figures(path: str | Path) -> HoldFigures | None:
    """p50/p95/max of :func:`hold_distances`, None when the arm never moved in the air."""
    d = hold_distances(path)
    if not d:
        return None
    a = np.asarray(d)
    return HoldFigures(len(d), float(np.percentile(a, 50)), float(np.percentile(a, 95)), float(a.max()))


__all__ = ["HoldFigures", "hold_distances", "hold_figures"]
