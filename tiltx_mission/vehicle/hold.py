"""Is the vehicle holding still at a target? A pure check with time passed in.

``HoldMonitor(tolerance_m, max_speed_m_s, duration_s).update(now_s, position, velocity, target)``
is True once the vehicle has been within ``tolerance_m`` (3-D distance) of the target **and**
below ``max_speed_m_s`` (3-D speed) without interruption for at least ``duration_s``. Any sample
outside the limits, a missing position/velocity, a new target, or time going backwards restarts
the count. Positions in PX4 local NED (m) relative to home; the monitor reads no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

Vec = Sequence[float]

PositioningSource = Literal["gps", "rtk", "mocap-vision"]

HOLD_ACCURACY_M: dict[str, float] = {"gps": 0.5, "rtk": 0.1, "mocap-vision": 0.05}
"""How close (3-D, m) PX4 typically holds its position setpoint, by the vehicle's positioning
source: what a hold tolerance can promise.

* ``gps``: a single-frequency GNSS receiver. PX4's estimate wanders with the GPS noise and the
  position controller follows it: on PX4 SITL's SIH quadrotor (simulated GPS noise 0.2 m
  horizontal, 0.5 m vertical, SensorGpsSim.cpp) the hold settles within 0.3–0.5 m of the
  setpoint and moves at up to about 0.3 m/s, but wanders slowly, up to 1.1 m over a minute and a
  half; outdoors with a real receiver it is of the same order or worse. A drift rule for a GPS
  vehicle over a long manipulation needs about 1.5 m.
* ``rtk``: RTK GNSS with a fixed solution (centimetre positions): about 0.1 m, the controller's
  own error in calm air.
* ``mocap-vision``: motion capture or visual odometry fused by PX4 (EKF2 external vision) indoors:
  a few centimetres.
"""


class HoldMonitor:
    def __init__(self, tolerance_m: float, max_speed_m_s: float, duration_s: float) -> None:
        if not tolerance_m > 0:
            raise ValueError("tolerance_m must be positive")
        if not max_speed_m_s > 0:
            raise ValueError("max_speed_m_s must be positive")
        if not duration_s >= 0:
            raise ValueError("duration_s must not be negative")
        self.tolerance_m = float(tolerance_m)
        self.max_speed_m_s = float(max_speed_m_s)
        self.duration_s = float(duration_s)
        self.stable_since: float | None = None
        """Time (the caller's clock) since which every sample was within limits, else None."""
        self.distance_m: float | None = None
        """Distance to the target at the last sample (None without a position)."""
        self.speed_m_s: float | None = None
        self._target: tuple[float, float, float] | None = None
        self._last_t: float | None = None

    def reset(self) -> None:
        self.stable_since = None
        self._target = None
        self._last_t = None

    @property
    def target(self) -> tuple[float, float, float] | None:
        return self._target

    def held_for_s(self, now_s: float) -> float:
        """How long the vehicle has been within limits (0 if it is not)."""
        return 0.0 if self.stable_since is None else max(0.0, now_s - self.stable_since)

    def update(self, now_s: float, position_ned_m: Vec | None, velocity_ned_m_s: Vec | None, target_ned_m: Vec) -> bool:
        target = (float(target_ned_m[0]), float(target_ned_m[1]), float(target_ned_m[2]))
        if self._target != target or (self._last_t is not None and now_s < self._last_t):
            self.stable_since = None
        self._target = target
        self._last_t = now_s
        if position_ned_m is None or velocity_ned_m_s is None:
            self.distance_m = None
            self.speed_m_s = None
            self.stable_since = None
            return False
        self.distance_m = math.dist(position_ned_m, target)
        self.speed_m_s = math.hypot(*velocity_ned_m_s)
        within = self.distance_m <= self.tolerance_m and self.speed_m_s <= self.max_speed_m_s
        if not (math.isfinite(self.distance_m) and math.isfinite(self.speed_m_s)):
            within = False
        if not within:
            self.stable_since = None
            return False
        if self.stable_since is None:
            self.stable_since = now_s
        return now_s - self.stable_since >= self.duration_s
