"""The simulated vehicle's position estimate, as PX4's EKF2 builds it from GPS and external vision.

Pure (times passed in) and owned by :class:`~tiltx_mission.vehicle.sim.vehicle.SimVehicle`,
which feeds it the EV messages it receives and asks it each step what PX4 would report.

What it copies from PX4 (src/modules/ekf2, mavlink_receiver.cpp, commander; main 02e73e3b6f):

* **Which messages are EV.** ODOMETRY with ``estimator_type`` VISION, VIO, NAIVE or UNKNOWN and
  a position frame LOCAL_NED, LOCAL_FRD (LOCAL_ENU/FLU converted), and VISION_POSITION_ESTIMATE,
  are fused (PX4's ``vehicle_visual_odometry``). ODOMETRY with estimator MOCAP, ATT_POS_MOCAP, and
  an ODOMETRY in any other frame (e.g. MOCAP_NED, 14: PX4 leaves its position NaN) are not: they
  are counted in :attr:`Ekf2Positioning.ignored` by reason. A non-finite position is not fused.
* **Which sources are on.** ``EKF2_EV_CTRL`` bit 0 (horizontal position), bit 1 (vertical),
  bit 3 (yaw); ``EKF2_GPS_CTRL`` bit 0 (lon/lat); ``EKF2_HGT_REF`` 3 (vision) takes the height
  from EV. The reboot-only parameters (``EKF2_HGT_REF``, ``EKF2_EV_DELAY``, ``EKF2_MAG_TYPE``)
  take effect at boot: :meth:`Ekf2Positioning.boot` is called at start and on a reboot.
* **EV timeout.** EV fusion stops 2 × ``EV_MAX_INTERVAL`` (0.4 s) after the last sample; with no
  other horizontal source EKF2 dead-reckons and reports its horizontal position invalid after
  ``EKF2_NOAID_TOUT`` (5 s); meanwhile its estimate drifts from the truth.
* **The estimate.** Fused EV makes the estimate the EV position (filtered): the controller holds
  the estimate at the setpoint, so the vehicle's true hold error is the EV pose's error (the
  mocap stand-in's noise), not GPS's. GPS is taken as exact (the simulator has always held on its
  truth with GPS; SIH's GPS noise is not modelled). The EV frame is taken as the local frame
  (heading aligned: EV yaw fused).
* **A GPS-less origin.** Without GPS, PX4 has a local position but no global one until it is
  given an origin (SET_GPS_GLOBAL_ORIGIN): :attr:`Ekf2Positioning.origin_set`.

The owner adds the estimate error to the truth it reports and subtracts it from the setpoints it
tracks (so the estimate, not the truth, sits on the setpoint).
"""

from __future__ import annotations

import collections
import math
import random
from collections.abc import Callable
from dataclasses import dataclass

EV_TIMEOUT_S = 0.4
"""2 × EKF2's EV_MAX_INTERVAL: EV fusion stops this long after the last sample (wall seconds:
the samples come over the link)."""
EV_FILTER_S = 0.05
"""Time constant with which the estimate follows the EV position (EKF2's smoothing)."""
DEAD_RECKONING_DRIFT_M_S = 0.05
"""How fast a dead-reckoning estimate drifts from the truth (m/s, a random direction)."""

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_ENU = 4
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_LOCAL_FLU = 21
EST_UNKNOWN, EST_NAIVE, EST_VISION, EST_VIO, EST_MOCAP = 0, 1, 2, 3, 6

REBOOT_PARAMS = ("EKF2_HGT_REF", "EKF2_EV_DELAY", "EKF2_MAG_TYPE")
"""PX4's EKF2 parameters marked reboot_required (module.yaml): read at boot."""

# ESTIMATOR_STATUS flags (MAVLink ESTIMATOR_STATUS_FLAGS)
ESTIMATOR_ATTITUDE = 1
ESTIMATOR_VELOCITY_HORIZ = 2
ESTIMATOR_VELOCITY_VERT = 4
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_POS_HORIZ_ABS = 16
ESTIMATOR_POS_VERT_ABS = 32
ESTIMATOR_CONST_POS_MODE = 128
ESTIMATOR_PRED_POS_HORIZ_REL = 256
ESTIMATOR_GPS_GLITCH = 1024


@dataclass(frozen=True)
class EvSample:
    wall_s: float
    position_m: tuple[float, float, float]
    variance_m2: tuple[float, float, float]
    reset_counter: int
    quality: int


def _bit(value: float, bit: int) -> bool:
    return math.isfinite(value) and (int(value) >> bit) & 1 == 1


class Ekf2Positioning:
    """``params(name)`` gives a PX4 parameter's current value."""

    def __init__(self, params: Callable[[str], float], *, seed: int = 0) -> None:
        self._params = params
        self._boot: dict[str, float] = {}
        self.boot()
        self.ev: EvSample | None = None
        self.ev_received = 0
        self.ev_fused = 0
        self.ignored: collections.Counter[str] = collections.Counter()
        self.error_m = [0.0, 0.0, 0.0]
        """Estimate minus truth, local NED (m)."""
        self.position_valid = True
        self.ev_active = False
        self.gps_active = False
        self.dead_reckoning_since: float | None = None
        self.origin_set = True
        self._drift = (0.0, 0.0)
        self._rng = random.Random(seed)
        self._last_fused_wall = -math.inf
        self._last_source: str | None = None

    # -- parameters
    def param(self, name: str) -> float:
        if name in REBOOT_PARAMS:
            return self._boot[name]
        return self._params(name)

    def boot(self) -> None:
        """Read the reboot-only parameters (at start, and on PX4's reboot)."""
        self._boot = {n: self._params(n) for n in REBOOT_PARAMS}

    @property
    def ev_pos_enabled(self) -> bool:
        return _bit(self.param("EKF2_EV_CTRL"), 0)

    @property
    def gps_pos_enabled(self) -> bool:
        return _bit(self.param("EKF2_GPS_CTRL"), 0)

    @property
    def ev_height(self) -> bool:
        return int(self.param("EKF2_HGT_REF")) == 3 and _bit(self.param("EKF2_EV_CTRL"), 1)

    # -- EV messages (what mavlink_receiver and EKF2 accept)
    def odometry(
        self, wall_s: float, frame_id: int, estimator: int, xyz: tuple[float, float, float], cov: list[float],
        reset_counter: int, quality: int,
    ) -> None:  # fmt: skip
        self.ev_received += 1
        if estimator == EST_MOCAP:
            self.ignored["estimator_mocap"] += 1  # → vehicle_mocap_odometry: not EKF2's
            return
        if estimator not in (EST_UNKNOWN, EST_NAIVE, EST_VISION, EST_VIO):
            self.ignored["estimator_unsupported"] += 1
            return
        x, y, z = xyz
        if frame_id in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            p = (x, y, z)
        elif frame_id == MAV_FRAME_LOCAL_ENU:
            p = (y, x, -z)
        elif frame_id == MAV_FRAME_LOCAL_FLU:
            p = (x, -y, -z)
        else:
            self.ignored[f"frame_{frame_id}"] += 1  # PX4 leaves the position NaN
            return
        var = (cov[0], cov[6], cov[11]) if estimator != EST_NAIVE else (math.nan,) * 3
        self._sample(wall_s, p, var, reset_counter, quality)

    def vision_position_estimate(
        self, wall_s: float, xyz: tuple[float, float, float], cov: list[float], reset_counter: int
    ) -> None:
        self.ev_received += 1
        self._sample(wall_s, xyz, (cov[0], cov[6], cov[11]), reset_counter, 0)

    def mocap_message(self) -> None:
        """ATT_POS_MOCAP: PX4 publishes it to vehicle_mocap_odometry, which EKF2 does not read."""
        self.ev_received += 1
        self.ignored["att_pos_mocap"] += 1

    def _sample(
        self, wall_s: float, p: tuple[float, float, float], var: tuple[float, float, float], reset: int, quality: int
    ) -> None:
        if not all(math.isfinite(v) for v in p):
            self.ignored["not_finite"] += 1
            return
        qmin = self.param("EKF2_EV_QMIN")
        if qmin > 0 and quality < qmin:
            self.ignored["quality"] += 1
            return
        if not self.ev_pos_enabled:
            self.ignored["ev_ctrl_off"] += 1
            return
        self.ev = EvSample(wall_s, (float(p[0]), float(p[1]), float(p[2])), var, reset, quality)
        self._ev_new = True

    _ev_new = False

    def set_origin(self) -> None:
        self.origin_set = True

    # -- each simulation step
    def update(
        self, t_s: float, wall_s: float, dt_s: float, truth_m: list[float] | tuple[float, ...], gps_ok: bool
    ) -> None:
        """Advance the estimate by ``dt_s`` (simulated) with the truth now."""
        was_ev = self.ev_active
        self.gps_active = self.gps_pos_enabled and gps_ok
        ev = self.ev
        self.ev_active = ev is not None and self.ev_pos_enabled and wall_s - ev.wall_s < EV_TIMEOUT_S
        if self.ev_active and ev is not None and self._ev_new:
            self._ev_new = False
            self.ev_fused += 1
            gap = wall_s - self._last_fused_wall
            a = 1.0 if not was_ev else 1.0 - math.exp(-max(gap, 1e-4) / EV_FILTER_S)
            for i in range(3 if self.ev_height else 2):
                err = ev.position_m[i] - truth_m[i]
                self.error_m[i] += a * (err - self.error_m[i])
            self._last_fused_wall = wall_s
        if self.ev_active or self.gps_active:
            if not self.ev_active:
                self.error_m = [0.0, 0.0, 0.0]
            self.dead_reckoning_since = None
            self.position_valid = True
            self._last_source = "ev" if self.ev_active else "gps"
            return
        if self._last_source != "ev":
            # GPS gone (or never a source): no position at once, as this simulator has always had it
            self.position_valid = False
            return
        if self.dead_reckoning_since is None:
            self.dead_reckoning_since = t_s
            ang = self._rng.uniform(0.0, 2 * math.pi)
            self._drift = (DEAD_RECKONING_DRIFT_M_S * math.cos(ang), DEAD_RECKONING_DRIFT_M_S * math.sin(ang))
        self.error_m[0] += self._drift[0] * dt_s
        self.error_m[1] += self._drift[1] * dt_s
        if t_s - self.dead_reckoning_since > self.param("EKF2_NOAID_TOUT") * 1e-6:
            self.position_valid = False

    def estimator_flags(self) -> int:
        flags = ESTIMATOR_ATTITUDE | ESTIMATOR_VELOCITY_VERT | ESTIMATOR_POS_VERT_ABS
        if self.position_valid:
            flags |= ESTIMATOR_VELOCITY_HORIZ | ESTIMATOR_POS_HORIZ_REL | ESTIMATOR_PRED_POS_HORIZ_REL
            if self.origin_set:
                flags |= ESTIMATOR_POS_HORIZ_ABS
        else:
            flags |= ESTIMATOR_CONST_POS_MODE
        return flags
