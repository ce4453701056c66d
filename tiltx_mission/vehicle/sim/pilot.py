"""A simulated pilot for piloted flight (``run --sim-pilot``, and the PX4 SITL tests' scripted
pilot): flies in position mode by the supervisor's guidance, as a pilot reading the ground
station would — with a human's reaction time and an unsteady hand.

:class:`PilotController` is pure (time passed in): it takes the guidance the pilot sees
(:class:`~tiltx_mission.messages.PilotGuidance`) and whether the vehicle is armed and flying, and
returns the pilot's :class:`PilotAction` — the sticks (MANUAL_CONTROL, normalised) and, when
needed, the mode switch and the arm switch. Its law, per axis of the vehicle's own frame:

* what the pilot acts on is the guidance ``latency_s`` old (a human's reaction time);
* the pilot judges the offset where the vehicle is going: the offset ``anticipation_s`` ahead,
  from how it moved over the readings taken in (a pilot sees the vehicle drift and brakes early);
* a velocity asked of position mode proportional to that offset (``gain_per_s``), at least
  ``min_speed_m_s`` (a deliberate push) and at most ``max_speed_m_s``, turned into the stick
  deflection PX4's position mode maps to that velocity (its deadzone and expo inverted,
  :mod:`.pilot_sticks`);
* within ``hold_band`` of the tolerance the pilot lets go of that stick (position mode then holds
  where the vehicle is) and takes it again beyond ``release_band`` — of the axis, or of the whole
  distance while the axis is beyond ``hold_band`` (a pilot does not chase centimetres);
* the hand is unsteady, as human motor noise is signal-dependent: a push past the deadzone is off
  by a smoothed random fraction of itself (``noise``, seeded); a stick let go is centred by its
  spring and adds none.

The cues: ``take_off`` — switch to the first allowed mode, arm, climb by the offset to the hover
altitude; ``fly_to`` / ``hold_here`` / ``hold`` — fly by the offsets (or hold); ``land`` — let
go of the horizontal sticks, throttle down until the vehicle is on the ground and disarmed.

:class:`SimPilot` flies the built-in simulated vehicle with it: an asyncio task on the run's
mission clock that reads the guidance and the vehicle, and sets the vehicle's sticks.
"""

from __future__ import annotations

import asyncio
import collections
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tiltx_mission.messages import FlightMode, GuidanceCue, PilotGuidance
from tiltx_mission.vehicle.sim.pilot_sticks import CENTRED, StickParams, Sticks


@dataclass(frozen=True)
class PilotAction:
    sticks: Sticks
    mode: FlightMode | None = None  # switch to this mode now
    arm: bool = False  # flip the arm switch now


@dataclass
class PilotSkill:
    latency_s: float = 0.35  # reaction time: the guidance the pilot acts on is this old
    gain_per_s: float = 0.6  # velocity asked per metre of offset
    max_speed_m_s: float = 0.8  # the pilot flies no faster than this near the wall
    min_speed_m_s: float = 0.1  # a correction is a deliberate push past the deadzone: at least this
    yaw_gain_per_s: float = 1.0
    max_yaw_rate_rad_s: float = math.radians(30.0)
    hold_band: float = 0.35  # lets go of an axis within this fraction of the tolerance ...
    release_band: float = 0.6  # ... and takes it again beyond this fraction
    anticipation_s: float = 0.6  # judges the offset where the vehicle will be this much later
    noise: float = 0.3  # the hand's unsteadiness: std of a push's relative error
    noise_tau_s: float = 0.5
    land_throttle: float = 0.2  # throttle while landing (0.5 centred)
    climb_speed_m_s: float = 0.8  # the climb after arming, to the hover altitude the guidance asks


def _inverse_dz_expo(u: float, dz: float, expo: float) -> float:
    """The stick deflection (signed, 0..1) that PX4's expo_deadzone maps to ``u`` (-1..1)."""
    a = min(1.0, abs(u))
    if a == 0.0:
        return 0.0
    lo, hi = 0.0, 1.0  # (1 - e) x + e x^3 = a is monotonic in x: bisection
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if (1.0 - expo) * mid + expo * mid**3 < a:
            lo = mid
        else:
            hi = mid
    return math.copysign(dz + 0.5 * (lo + hi) * (1.0 - dz), u)


class PilotController:
    """The pilot's hands (see the module docstring). ``allowed_mode``: the mode the pilot flies."""

    def __init__(
        self,
        *,
        allowed_mode: FlightMode = FlightMode.posctl,
        skill: PilotSkill | None = None,
        sticks: StickParams | None = None,
        seed: int = 0,
    ) -> None:
        self.mode = allowed_mode
        self.skill = skill or PilotSkill()
        self.sp = sticks or StickParams()
        self._rng = random.Random(seed)
        self._seen: collections.deque[tuple[float, PilotGuidance]] = collections.deque(maxlen=200)
        self._noise = [0.0, 0.0, 0.0, 0.0]
        self._last_t: float | None = None
        self._holding = [True, True, True, True]  # per axis (forward, right, down, yaw): let go
        self.mode_asked_at: float | None = None
        self.arm_asked_at: float | None = None
        self.landed = False

    def see(self, now_s: float, guidance: PilotGuidance | None) -> None:
        """What the display shows now (the pilot acts on it ``latency_s`` later)."""
        if guidance is not None and (not self._seen or self._seen[-1][1] is not guidance):
            self._seen.append((now_s, guidance))

    def acting_on(self, now_s: float) -> PilotGuidance | None:
        """The guidance the pilot has taken in by now."""
        g = None
        for t, seen in self._seen:
            if t <= now_s - self.skill.latency_s:
                g = seen
            else:
                break
        return g

    def update(self, now_s: float, *, armed: bool, in_air: bool, mode: FlightMode | None) -> PilotAction:
        dt = 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)
        self._last_t = now_s
        self._step_noise(dt)
        g = self.acting_on(now_s)
        if g is None:
            return PilotAction(CENTRED)
        if g.cue == GuidanceCue.land:
            if not armed and not in_air:
                self.landed = True
                return PilotAction(CENTRED)
            return PilotAction(self._noisy(0.0, 0.0, self.skill.land_throttle, 0.0))
        switch = None
        arm = False
        if g.cue == GuidanceCue.take_off and not armed:
            if mode != self.mode:
                if self.mode_asked_at is None or now_s - self.mode_asked_at > 2.0:  # again if it did not take
                    self.mode_asked_at = now_s
                    switch = self.mode
            elif mode == self.mode and (self.arm_asked_at is None or now_s - self.arm_asked_at > 2.0):
                self.arm_asked_at = now_s
                arm = True
            return PilotAction(self._noisy(0.0, 0.0, 0.5, 0.0), mode=switch, arm=arm)
        if g.cue == GuidanceCue.take_off:  # armed: climb to the hover altitude, decisively
            s = self.skill
            vd = max(-s.climb_speed_m_s, min(s.climb_speed_m_s, s.gain_per_s * (g.down_m or 0.0)))
            return PilotAction(self._noisy(*self._sticks_for(0.0, 0.0, vd if abs(g.down_m or 0.0) > 0.1 else 0.0, 0.0)))
        x, y, z, r = self._fly(g)
        return PilotAction(self._noisy(x, y, z, r))

    # ------------------------------------------------------------------ the law
    def _axis(self, i: int, offset: float | None, tol: float, distance: float) -> float:
        """The velocity asked along one axis (m/s), with the pilot's let-go band: the pilot takes
        the stick when the axis is beyond the release band, or when the whole distance is and the
        axis is beyond the hold band (three axes each inside the band can add up to more)."""
        if offset is None:
            return 0.0
        s = self.skill
        a = abs(offset)
        far = a > s.release_band * tol or (distance > s.release_band * tol and a > s.hold_band * tol)
        if self._holding[i] and far:
            self._holding[i] = False
        elif not self._holding[i] and a < s.hold_band * tol:
            self._holding[i] = True
        if self._holding[i]:
            return 0.0
        v = max(s.min_speed_m_s, min(s.max_speed_m_s, s.gain_per_s * a))
        return math.copysign(v, offset)

    def _yaw_rate(self, g: PilotGuidance) -> float:
        s = self.skill
        if g.yaw_error_rad is None:
            return 0.0
        ytol = max(g.yaw_tolerance_rad, math.radians(2.0))
        a = abs(g.yaw_error_rad)
        if self._holding[3] and a > s.release_band * ytol:
            self._holding[3] = False
        elif not self._holding[3] and a < s.hold_band * ytol:
            self._holding[3] = True
        if self._holding[3]:
            return 0.0
        return max(-s.max_yaw_rate_rad_s, min(s.max_yaw_rate_rad_s, s.yaw_gain_per_s * g.yaw_error_rad))

    def _sticks_for(self, vf: float, vr: float, vd: float, yaw_rate: float) -> tuple[float, float, float, float]:
        """The sticks that ask position mode for these velocities (m/s, FRD) and yaw rate."""
        p = self.sp
        x = _inverse_dz_expo(vf / p.vel_manual_m_s, p.hold_dz, p.xy_expo) if vf else 0.0
        y = _inverse_dz_expo(vr / p.vel_manual_m_s, p.hold_dz, p.xy_expo) if vr else 0.0
        vmax_z = p.z_vel_down_m_s if vd > 0 else p.z_vel_up_m_s
        up = _inverse_dz_expo(-vd / vmax_z, p.hold_dz, p.z_expo) if vd else 0.0
        r = _inverse_dz_expo(yaw_rate / p.yaw_rate_max_rad_s, p.hold_dz, 0.0) if yaw_rate else 0.0
        return x, y, 0.5 + 0.5 * up, r

    def _fly(self, g: PilotGuidance) -> tuple[float, float, float, float]:
        tol = max(g.tolerance_m, 0.05)
        ahead = self._ahead(g)
        dist = math.sqrt(sum(o * o for o in ahead if o is not None))
        vf = self._axis(0, ahead[0], tol, dist)
        vr = self._axis(1, ahead[1], tol, dist)
        vd = self._axis(2, ahead[2], tol, dist)
        return self._sticks_for(vf, vr, vd, self._yaw_rate(g))

    def _ahead(self, g: PilotGuidance) -> tuple[float | None, float | None, float | None]:
        """The offsets ``anticipation_s`` ahead, from how they moved over the last readings the
        pilot has taken in (at least 0.3 s apart): where the vehicle will stop, not where it is."""
        now = (g.forward_m, g.right_m, g.down_m)
        prev = None
        for _t, seen in self._seen:
            if seen.t_s <= g.t_s - 0.3:
                prev = seen
            else:
                break
        if prev is None or self.skill.anticipation_s <= 0:
            return now
        dt = g.t_s - prev.t_s
        then = (prev.forward_m, prev.right_m, prev.down_m)
        return tuple(  # type: ignore[return-value]
            o if o is None or p is None else o + (o - p) / dt * self.skill.anticipation_s
            for o, p in zip(now, then, strict=True)
        )

    def _step_noise(self, dt: float) -> None:
        s = self.skill
        if dt <= 0 or s.noise <= 0:
            return
        a = math.exp(-dt / s.noise_tau_s)
        b = s.noise * math.sqrt(max(0.0, 1.0 - a * a))
        self._noise = [a * n + b * self._rng.gauss(0.0, 1.0) for n in self._noise]

    def _noisy(self, x: float, y: float, z: float, r: float) -> Sticks:
        """The sticks as the hand holds them. The hand's error is signal-dependent, as human motor
        noise is: the push past PX4's deadzone is off by a smoothed random fraction of itself
        (``noise``), so a small correction stays small and never falls back into the deadzone,
        and a stick let go is centred by its spring (the throttle held at its centre is let go
        too) and stays in the position lock."""
        n = self._noise
        dz = self.sp.hold_dz

        def held(v: float, noise: float) -> float:
            # v: the deflection from the centre (-1..1, PX4's stick range)
            if abs(v) <= dz:
                return v
            push = (abs(v) - dz) * max(0.1, 1.0 + noise)
            return math.copysign(min(1.0, dz + push), v)

        return Sticks(held(x, n[0]), held(y, n[1]), 0.5 + 0.5 * held(2.0 * (z - 0.5), n[2]), held(r, n[3]))


class SimPilot:
    """The simulated pilot on the built-in simulated vehicle: every ``period_s`` of mission time
    it looks at the guidance (``guidance()``, what the ground station shows) and the vehicle
    (armed, flying, its mode: what the pilot sees) and sets the vehicle's sticks; it flips the
    mode switch and the arm switch on the RC (:meth:`SimVehicle.pilot_set_mode`,
    :meth:`SimVehicle.pilot_arm`), never through our MAVLink link."""

    def __init__(
        self,
        sim: Any,
        *,
        guidance: Callable[[], PilotGuidance | None],
        clock: Any,
        finished: Callable[[], bool],
        mode: FlightMode = FlightMode.posctl,
        seed: int = 0,
        period_s: float = 0.05,
    ) -> None:
        self.sim = sim
        self.guidance = guidance
        self.clock = clock
        self.finished = finished
        self.period_s = period_s
        self.controller = PilotController(allowed_mode=mode, seed=seed)

    def tick(self) -> PilotAction:
        now = self.clock.now()
        c = self.controller
        c.see(now, self.guidance())
        sim = self.sim
        act = c.update(now, armed=sim.armed, in_air=sim.in_air, mode=sim.mode)
        if act.mode is not None:
            sim.pilot_set_mode(act.mode)
        if act.arm:
            sim.pilot_arm(True)
        sim.pilot_sticks(act.sticks)
        return act

    async def run(self) -> None:
        wall = max(0.01, self.period_s / self.clock.scale)
        while not self.finished():
            self.tick()
            await asyncio.sleep(wall)
