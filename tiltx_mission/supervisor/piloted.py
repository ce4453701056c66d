"""Piloted flight (``vehicle.control: pilot``): a pilot flies the vehicle with the RC in position
mode, as the Tilt-X paper's flight tests were flown; the supervisor sends no vehicle command at
all, guides the pilot to the precomputed hover point, gates the arm on the pilot's stable hover
and the operator's confirm, and answers every failsafe with the retract alone and a loud message
to land (docs/piloted.md).

:class:`PilotedFlight` is the run's piloted part: it owns what the guidance shows (the target,
the cue, the failsafe message) and whether the pilot's vehicle has been ready, and answers the
supervisor's questions (:meth:`ready_problem`, :meth:`allowed_modes_now`, :meth:`guidance`). It
reads no clock: every call takes the time. The executor's piloted steps are the ``do_*``
functions below, bound as the executor's methods.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from tiltx_mission.messages import (
    EventLevel,
    FlightMode,
    GuidanceCue,
    PilotGuidance,
    SafetyAction,
    SafetyDecision,
    VehicleState,
)
from tiltx_mission.mission.guidance import guide

if TYPE_CHECKING:
    from tiltx_mission.mission.plan import PlanStep
    from tiltx_mission.mission.schema import Mission
    from tiltx_mission.supervisor.executor import Executor


class PilotedFlight:
    """The piloted part of a run (see the module docstring)."""

    def __init__(self, mission: Mission) -> None:
        v = mission.vehicle
        self.allowed_modes = frozenset(v.pilot_modes)
        self.min_altitude_m = v.min_altitude_m
        self.takeoff_altitude_m = v.takeoff_altitude_m
        self.yaw_tolerance_rad = math.radians(v.pilot_yaw_tolerance_deg)
        self.ready_seen = False
        """The pilot's vehicle has been ready once: from then on its mode is judged."""
        self.phase: GuidanceCue | None = None
        """None: nothing to show yet (before ``await_pilot``)."""
        self.target: str | None = None
        self.hover_ned_m: tuple[float, float, float] | None = None
        self.yaw_target_rad: float | None = None
        self.message: str | None = None
        self.ready_at_s: float | None = None
        self.failsafe_retracting = False

    # ------------------------------------------------------------------ judgement (pure)
    def ready_problem(self, vs: VehicleState) -> str | None:
        """Why the pilot's vehicle is not ready for the arm yet (None: it is): armed, in the air
        above ``vehicle.min_altitude_m``, in an allowed mode, with a position estimate."""
        modes = " or ".join(sorted(m.value for m in self.allowed_modes))
        if not vs.connected:
            return "no link to the vehicle"
        if not vs.armed:
            return "not armed"
        if not vs.in_air:
            return "not in the air"
        if vs.flight_mode not in self.allowed_modes:
            return f"flight mode {vs.flight_mode.value}, the mission allows {modes}"
        if vs.position_ned_m is None or vs.yaw_rad is None:
            return "no position estimate"
        if -vs.position_ned_m[2] < self.min_altitude_m:
            return f"{-vs.position_ned_m[2]:.2f} m above home, below vehicle.min_altitude_m ({self.min_altitude_m:g} m)"
        return None

    def allowed_modes_now(self) -> frozenset[FlightMode] | None:
        """The modes the safety monitor judges (``mode_not_allowed``): once the vehicle was ready."""
        return self.allowed_modes if self.ready_seen else None

    # ------------------------------------------------------------------ what the steps set
    def waiting(self) -> None:
        self.phase = GuidanceCue.take_off

    def ready(self, now_s: float) -> None:
        self.ready_seen = True
        self.ready_at_s = now_s
        self.phase = GuidanceCue.hold

    def guide_to(
        self, target: str | None, hover_ned_m: tuple[float, float, float] | None, yaw_rad: float | None
    ) -> None:
        self.target, self.hover_ned_m, self.yaw_target_rad = target, hover_ned_m, yaw_rad
        self.phase = GuidanceCue.fly_to if hover_ned_m is not None else GuidanceCue.hold

    def land(self, message: str | None = None) -> None:
        self.phase = GuidanceCue.land
        if message is not None:
            self.message = message

    def failsafe(self, decision: SafetyDecision, arm_stowed: bool) -> str:
        """The latch closed: the guidance says HOLD while the arm retracts, then LAND
        (:meth:`note`), with why — LAND at once when the arm is stowed already (nothing to
        retract); returns the loud message."""
        retracts = SafetyAction.retract_arm in decision.actions and not arm_stowed
        if retracts:
            msg = f"FAILSAFE ({decision.rule}): HOLD, the arm retracts to stow; then LAND. {decision.reason}"
            self.phase, self.message, self.failsafe_retracting = GuidanceCue.hold, msg, True
        else:
            msg = f"FAILSAFE ({decision.rule}): LAND NOW (the arm is stowed). {decision.reason}"
            self.land(msg)
        return msg

    def note(self, kind: str) -> str | None:
        """A mission event of the run: the failsafe's retract ended — now LAND. Returns the loud
        message when the guidance changed."""
        if not self.failsafe_retracting or kind not in ("failsafe_retract_done", "failsafe_retract_failed"):
            return None
        self.failsafe_retracting = False
        if kind == "failsafe_retract_done":
            msg = "FAILSAFE: the arm is stowed. LAND NOW."
        else:
            msg = "FAILSAFE: the arm could not retract (it holds its last goal). LAND WITH CARE."
        self.land(msg)
        return msg

    # ------------------------------------------------------------------ the guidance
    def guidance(
        self,
        now_s: float,
        vs: VehicleState,
        hold_target: tuple[float, float, float] | None,
        tolerance_m: float,
        held_s: float,
        stable_s: float,
    ) -> PilotGuidance | None:
        """What the pilot is told now (None before ``await_pilot``). The point the offsets lead
        to: the hover point while guiding, the hold target once one is set, the takeoff altitude
        above the vehicle while waiting for it."""
        if self.phase is None:
            return None
        point = self.hover_ned_m or hold_target
        yaw = self.yaw_target_rad if self.hover_ned_m is not None else None
        mode = vs.flight_mode
        p = vs.position_ned_m
        if self.phase == GuidanceCue.take_off:
            modes = "/".join(sorted(m.value for m in self.allowed_modes))
            text = f"ARM AND TAKE OFF IN {modes}, HOVER AT {self.takeoff_altitude_m:.1f} m"
            if p is None:
                return PilotGuidance(t_s=now_s, cue=self.phase, text=text, flight_mode=mode)
            g = guide(
                now_s, p, vs.yaw_rad, (p[0], p[1], -self.takeoff_altitude_m), None,
                tolerance_m=tolerance_m, yaw_tolerance_rad=self.yaw_tolerance_rad, flight_mode=mode,
            )  # fmt: skip
            return g.model_copy(update={"cue": GuidanceCue.take_off, "text": text, "within_tolerance": False})
        if point is None or (self.phase == GuidanceCue.hold and hold_target is None):
            text = "LAND" if self.phase == GuidanceCue.land else "HOLD THE HOVER"
            if self.failsafe_retracting:
                text = "HOLD: ARM RETRACTING"
            return PilotGuidance(t_s=now_s, cue=self.phase, text=text, message=self.message, flight_mode=mode)
        g = guide(
            now_s, p, vs.yaw_rad, point, yaw,
            tolerance_m=tolerance_m, yaw_tolerance_rad=self.yaw_tolerance_rad, target=self.target,
            held_s=held_s, stable_s=stable_s, flight_mode=mode, message=self.message,
        )  # fmt: skip
        if self.phase == GuidanceCue.land:
            return g.model_copy(update={"cue": GuidanceCue.land, "text": "LAND"})
        if self.failsafe_retracting:
            return g.model_copy(update={"cue": GuidanceCue.hold, "text": "HOLD: ARM RETRACTING"})
        return g


# ====================================================================== the executor's steps
# Bound as Executor methods (``do_await_pilot = piloted.do_await_pilot``): ``ex`` is the executor.


def _pilot(ex: Executor) -> PilotedFlight:
    p = ex.sup.pilot
    assert isinstance(p, PilotedFlight), "a piloted step in a mission that is not piloted"
    return p


async def do_await_pilot(ex: Executor, step: PlanStep) -> None:
    """Wait until the pilot's vehicle is ready (:meth:`PilotedFlight.ready_problem`)."""
    sup, pilot = ex.sup, _pilot(ex)
    pilot.waiting()
    sup.event("mission", "pilot_awaited", "waiting for the pilot: arm, take off and hover in position mode")
    why: list[str | None] = [None]

    def ready() -> bool:
        why[0] = pilot.ready_problem(sup.vehicle_state())
        return why[0] is None

    await ex.wait_until(ready, "the pilot's vehicle", step.timeout_s)
    pilot.ready(ex.clock.now())
    vs = sup.vehicle_state()
    sup.event(
        "mission",
        "pilot_ready",
        f"the pilot's vehicle is ready: armed, in the air, {vs.flight_mode.value}",
        data={"flight_mode": vs.flight_mode.value, "position_ned_m": vs.position_ned_m},
    )


async def do_pilot_hold(ex: Executor, step: PlanStep) -> None:
    """Guide the pilot to the hover point (with a target) or hold where the pilot is, until the
    hover is stable by the hold rule."""
    sup, pilot = ex.sup, _pilot(ex)
    m = ex.plan.mission
    v = m.vehicle
    s = step.step
    tol = s.tolerance_m or v.hold_tolerance_m
    speed = s.max_speed_m_s or v.hold_max_speed_m_s
    stable = s.stable_s if s.stable_s is not None else v.hold_stable_s
    rule = {"tolerance_m": tol, "max_speed_m_s": speed, "stable_s": stable}
    if step.target_ned_m is not None:
        hp = step.hover
        assert hp is not None and step.yaw_rad is not None
        tgt = m.targets[s.target]
        sup.wall = {
            "target_ned_m": list(tgt.point_ned_m),
            "direction_ned": list(tgt.direction_ned),
            "hover_ned_m": list(hp.position_ned_m),
            "yaw_rad": hp.yaw_rad,
            "clearance_m": hp.clearance_m,
        }
        yaw_target = step.yaw_rad
        pilot.guide_to(s.target, step.target_ned_m, yaw_target)
        sup.set_hold_target(step.target_ned_m, **rule)
        n, e, d = step.target_ned_m
        sup.event(
            "mission",
            "pilot_guided",
            f"guiding the pilot to the hover point N {n:.2f} E {e:.2f} D {d:.2f}, yaw "
            f"{math.degrees(step.yaw_rad):.0f} deg (target '{s.target}')",
            data={"target": s.target, "hover_ned_m": list(step.target_ned_m), "yaw_rad": step.yaw_rad},
        )

        def stable_here() -> bool:
            return sup.hold_stable() and _yaw_ok(sup.vehicle_state(), yaw_target, pilot.yaw_tolerance_rad)

        await ex.wait_until(
            stable_here, f"the pilot's stable hover at the hover point (within {tol} m)", step.timeout_s
        )
    else:
        pilot.guide_to(None, None, None)

        def stable_where() -> bool:
            vs = sup.vehicle_state()
            p, vel = vs.position_ned_m, vs.velocity_ned_m_s
            if p is None or vel is None:
                return False
            tgt = sup.hold_target
            if tgt is None or math.dist(p, tgt) > 0.5 * tol:  # not there yet: hold where the pilot is now
                if math.sqrt(sum(c * c for c in vel)) < speed:
                    sup.set_hold_target((float(p[0]), float(p[1]), float(p[2])), **rule)
                return False
            return sup.hold_stable()

        await ex.wait_until(stable_where, f"the pilot's stable hover (within {tol} m)", step.timeout_s)
    vs = sup.vehicle_state()
    sup.event(
        "mission",
        "pilot_hover_stable",
        f"the pilot's hover is stable (within {tol} m, below {speed} m/s for {stable} s)",
        data={"hold_target_ned_m": sup.hold_target, "hold_distance_m": ex.distance_to(sup.hold_target),
              "flight_mode": vs.flight_mode.value, **rule},
    )  # fmt: skip


def _yaw_ok(vs: VehicleState, yaw_target: float, tol: float) -> bool:
    if vs.yaw_rad is None:
        return False
    return abs((yaw_target - vs.yaw_rad + math.pi) % (2 * math.pi) - math.pi) <= tol


async def do_await_landing(ex: Executor, step: PlanStep) -> None:
    """The arm is stowed: tell the pilot to land; wait until the vehicle is on the ground and
    disarmed."""
    sup, pilot = ex.sup, _pilot(ex)
    if not sup.controller.is_stowed:
        raise _step_failed(ex, step, "the arm is not stowed: the pilot may not land with it out")
    pilot.land("the arm is stowed: land")
    sup.event("mission", "pilot_land", "the arm is stowed: the pilot may land", level=EventLevel.info)
    await ex.wait_until(lambda: not sup.vehicle_state().in_air, "the pilot's landing", step.timeout_s)
    await ex.wait_until(lambda: not sup.vehicle_state().armed, "the disarm after landing", 60.0)
    sup.set_hold_target(None)


def _step_failed(ex: Executor, step: PlanStep, reason: str) -> Exception:
    from tiltx_mission.supervisor.executor import StepFailed

    return StepFailed(step, reason)


def landed(vs: VehicleState) -> bool:
    """The pilot's vehicle is down: on the ground and disarmed."""
    return not vs.in_air and not vs.armed


def pilot_of(host: Any) -> PilotedFlight | None:
    p = getattr(host, "pilot", None)
    return p if isinstance(p, PilotedFlight) else None
