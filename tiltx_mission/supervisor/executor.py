"""The mission executor: runs the plan's steps as a state machine.

Each step has a timeout (mission time) and reports progress. The arm moves only while the vehicle
holds stable within tolerance (``HoldMonitor``) — or is on the ground where the mission allows it;
every manipulator move logs a ``manipulator_move_started`` event with the vehicle's distance to the
hold target and speed at that moment, so the log proves the gate. Pause stops the arm (it
decelerates and holds), freezes dwell timers and holds the vehicle; resume continues. Abort is a
safety rule (see :mod:`tiltx_mission.supervisor.safety`): the supervisor runs the failsafe.

After a failsafe decision the executor can do nothing: no step starts (``latch.check_step``), the
controller refuses every move but the failsafe's, the vehicle handle refuses every command
(:mod:`tiltx_mission.supervisor.failsafe`); the supervisor also cancels this task, but safety does
not rest on that cancellation arriving. The executor knows the run only through
:class:`ExecutorHost`.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Protocol

import numpy as np

from tiltx_mission.manipulator import MoveLockedOut
from tiltx_mission.messages import BenchSample, EventLevel, StepStatus, VehicleState
from tiltx_mission.mission.plan import Plan, PlanStep
from tiltx_mission.supervisor import piloted
from tiltx_mission.supervisor.failsafe import EventSink, FailsafeLatch, FailsafeLatched


class ExecutorHost(Protocol):
    """What the executor needs of the run (the supervisor provides it): the plan, mission time,
    the gated vehicle and controller handles, the latch, the operator (pause, confirm), the hold
    monitor and an event sink."""

    plan: Plan
    wall: dict[str, Any] | None
    throttle: float
    hold_target: tuple[float, float, float] | None
    hold_tolerance_m: float
    pilot: piloted.PilotedFlight | None  # piloted flight (vehicle.control: pilot)

    @property
    def clock(self) -> Any: ...
    @property
    def vehicle(self) -> Any: ...
    @property
    def controller(self) -> Any: ...
    @property
    def latch(self) -> FailsafeLatch: ...
    @property
    def paused(self) -> bool: ...
    def vehicle_state(self) -> VehicleState: ...
    @property
    def event(self) -> EventSink: ...
    def step_started(self, step: PlanStep) -> None: ...
    def step_ended(self, step: PlanStep, status: StepStatus) -> None: ...
    async def wait_not_paused(self) -> None: ...
    async def sleep_unless_paused(self, seconds: float) -> None: ...
    async def wait_confirm(self, step: PlanStep, prompt: str) -> None: ...
    def set_hold_target(
        self,
        target: tuple[float, float, float] | None,
        *,
        tolerance_m: float | None = None,
        max_speed_m_s: float | None = None,
        stable_s: float | None = None,
    ) -> None: ...
    def hold_stable(self) -> bool: ...
    def require_arming_allowed(self) -> None: ...
    def log_sample(self, sample: Any) -> None: ...


POSITIONING_WAIT_S = 8.0
"""Preflight waits this long (wall) for PX4's estimate to show the mission's positioning (a GPS
fix, the vision fused) before it refuses; a parameter that is wrong is refused at once."""


async def check_positioning(sup: Any, step: PlanStep) -> None:
    """Preflight: PX4 fuses what the mission's ``vehicle.positioning`` needs
    (:meth:`Vehicle.check_positioning <tiltx_mission.vehicle.link.Vehicle.check_positioning>`);
    a mismatch fails the step naming the parameter, its value and the value wanted."""
    from tiltx_mission.vehicle.link import PositioningMismatch

    positioning = sup.plan.mission.vehicle.positioning
    try:
        warnings = await sup.vehicle.check_positioning(
            positioning,
            timeout_s=min(POSITIONING_WAIT_S, sup.clock.to_wall(step.timeout_s)),
            global_origin=sup.px4_global_origin,
        )
    except PositioningMismatch as exc:
        raise StepFailed(step, f"the mission's positioning is {positioning} but {exc.reason}") from None
    for w in warnings:
        sup.event(
            "mission", "positioning_warning", w.message, level=EventLevel.warning, data={"parameter": w.parameter}
        )
    sup.event(
        "mission", "positioning_ok", f"PX4 fuses what a {positioning} mission needs", data={"positioning": positioning}
    )


class StepFailed(Exception):
    def __init__(self, step: PlanStep, reason: str) -> None:
        self.step = step
        self.reason = reason
        super().__init__(f"step {step.index + 1} '{step.label}' failed: {reason}")


class Executor:
    def __init__(self, sup: ExecutorHost) -> None:
        self.sup = sup
        self.plan = sup.plan
        self.current: PlanStep | None = None

    # ------------------------------------------------------------------ helpers
    @property
    def clock(self) -> Any:
        return self.sup.clock

    async def pausable_sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of mission time, not counting time spent paused."""
        remaining = seconds
        while remaining > 1e-6:  # (not 0: a clock's rounding must not leave a last tiny sleep)
            await self.sup.wait_not_paused()
            t0 = self.clock.now()
            await self.sup.sleep_unless_paused(remaining)  # returns early at a pause
            remaining -= self.clock.now() - t0

    async def wait_until(
        self, cond: Any, what: str, timeout_s: float, poll_s: float = 0.05, *, flight_state: bool = False
    ) -> None:
        """Check ``cond()`` at every vehicle state update (at least every ``poll_s`` wall
        seconds) until true; StepFailed after ``timeout_s`` of mission time.

        ``flight_state``: ``cond`` reads nothing but the vehicle's armed and in-air state (a
        touchdown, the disarm after it): it is checked when those change
        (:meth:`Vehicle.wait_flight_update <tiltx_mission.vehicle.link.Vehicle.wait_flight_update>`)
        and at the timeout, not at every position or on a timer — nothing else can make it true."""
        t_end = self.clock.now() + timeout_s
        while not cond():
            now = self.clock.now()
            if now > t_end:
                assert self.current is not None
                raise StepFailed(self.current, f"timed out after {timeout_s:.0f} s waiting for {what}")
            if flight_state:  # (1 ms past the deadline: the check after it sees it passed)
                await self.sup.vehicle.wait_flight_update(self.clock.to_wall(t_end - now) + 0.001)
            else:
                await self.sup.vehicle.wait_update(poll_s)

    def vehicle_speed(self) -> float | None:
        v = self.sup.vehicle_state().velocity_ned_m_s
        return None if v is None else float(np.linalg.norm(v))

    def distance_to(self, target: tuple[float, float, float] | None) -> float | None:
        p = self.sup.vehicle_state().position_ned_m
        if p is None or target is None:
            return None
        return float(np.linalg.norm(np.asarray(p) - np.asarray(target)))

    # ------------------------------------------------------------------ run
    async def run(self) -> None:
        for step in self.plan.steps:
            await self.sup.wait_not_paused()
            self.sup.latch.check_step(step.label)  # nothing starts after a failsafe decision
            self.current = step
            self.sup.step_started(step)
            try:
                # asyncio.timeout, not wait_for: the step runs in this task, so a cancellation of
                # the executor reaches it whatever the step is doing (Python 3.11's wait_for can
                # lose a cancellation that comes as the step ends)
                async with asyncio.timeout(self.clock.to_wall(step.timeout_s)):
                    await self.run_step(step)
            except TimeoutError:
                self.sup.step_ended(step, StepStatus.failed)
                raise StepFailed(step, f"timed out after {step.timeout_s:.0f} s") from None
            except StepFailed:
                self.sup.step_ended(step, StepStatus.failed)
                raise
            except (asyncio.CancelledError, FailsafeLatched, MoveLockedOut):
                self.sup.step_ended(step, StepStatus.aborted)  # by the failsafe
                raise
            self.sup.step_ended(step, StepStatus.done)
        self.current = None

    async def run_step(self, step: PlanStep) -> None:
        handler = getattr(self, f"do_{step.kind}")
        await handler(step)

    # ------------------------------------------------------------------ vehicle steps
    async def do_preflight(self, step: PlanStep) -> None:
        sup = self.sup
        m = self.plan.mission
        await sup.controller.wait_ticks(3)  # a fresh read of every servo (the arm's state known first)
        if m.flies:
            await check_positioning(sup, step)  # (what PX4 fuses: within seconds, naming the parameter)
            await sup.vehicle.wait_ready(
                min_battery=m.vehicle.min_battery_percent / 100.0,
                timeout_s=step.timeout_s,
                global_from_estimate=m.vehicle.positioning == "mocap-vision",
            )
        elif not sup.vehicle_state().connected:
            raise StepFailed(step, "no heartbeat from the vehicle (a bench mission still needs PX4 connected)")
        ms = sup.controller.state()
        bad = [s for s in ms.servos if not s.online or s.hardware_error]
        if bad:
            raise StepFailed(step, "servo(s) not ready: " + ", ".join(f"{s.role} (id {s.id})" for s in bad))
        fault = getattr(sup.controller, "fault", None)
        if fault:
            raise StepFailed(step, f"the arm is not ready: {fault}")
        if m.flies and not sup.controller.is_stowed:
            raise StepFailed(step, "the arm is not stowed: a flying mission starts with the arm stowed")
        sup.event("mission", "preflight_ok", "preflight checks passed")

    async def do_arm(self, step: PlanStep) -> None:
        self.sup.require_arming_allowed()
        await self.sup.vehicle.arm()

    async def do_takeoff(self, step: PlanStep) -> None:
        v = self.plan.mission.vehicle
        alt = step.step.altitude_m or v.takeoff_altitude_m
        sup = self.sup
        sup.set_hold_target(step.target_ned_m)
        await sup.vehicle.set_takeoff_altitude(alt)
        await sup.vehicle.takeoff(alt)

        def reached() -> bool:  # on the local position (relative to home, 10 Hz; the global one comes at 2 Hz)
            s = sup.vehicle_state()
            return bool(s.in_air and s.position_ned_m is not None and -s.position_ned_m[2] > alt - 0.3)

        await self.wait_until(reached, f"altitude {alt:.1f} m", step.timeout_s)

    async def _fly_to(self, step: PlanStep) -> None:
        sup = self.sup
        assert step.target_ned_m is not None and step.yaw_rad is not None
        n, e, d = step.target_ned_m
        tol = max(self.plan.mission.vehicle.hold_tolerance_m, 0.2)
        sup.set_hold_target(step.target_ned_m)
        while True:
            await sup.wait_not_paused()
            await sup.vehicle.goto_ned(n, e, d, step.yaw_rad)
            t_end = self.clock.now() + self.plan.mission.vehicle.goto_timeout_s
            while not sup.paused:
                dist = self.distance_to(step.target_ned_m)
                if dist is not None and dist < tol:
                    return
                if self.clock.now() > t_end:
                    raise StepFailed(
                        step,
                        f"did not reach the target within {self.plan.mission.vehicle.goto_timeout_s:.0f} s (distance {dist} m)",
                    )
                await sup.vehicle.wait_update(0.05)
            # paused in flight: hold where we are, then fly on when resumed
            await sup.vehicle.hold()

    async def do_goto(self, step: PlanStep) -> None:
        await self._fly_to(step)

    async def do_approach(self, step: PlanStep) -> None:
        hp = step.hover
        assert hp is not None
        self.sup.wall = {
            "target_ned_m": list(self.plan.mission.targets[step.step.target].point_ned_m),
            "direction_ned": list(self.plan.mission.targets[step.step.target].direction_ned),
            "hover_ned_m": list(hp.position_ned_m),
            "yaw_rad": hp.yaw_rad,
            "clearance_m": hp.clearance_m,
        }
        self.sup.event(
            "mission",
            "approach_planned",
            f"hover at N {hp.position_ned_m[0]:.2f} E {hp.position_ned_m[1]:.2f} D {hp.position_ned_m[2]:.2f}, "
            f"yaw {math.degrees(hp.yaw_rad):.0f} deg, propeller-to-wall {hp.clearance_m * 1000:.0f} mm"
            + (", planned on the calibrated model" if hp.model == "physical" else ""),
            data={"hover_ned_m": list(hp.position_ned_m), "yaw_rad": hp.yaw_rad, "clearance_m": hp.clearance_m,
                  "model": hp.model, "arm_config": list(hp.arm_config), "reason": hp.reason},
        )  # fmt: skip
        await self._fly_to(step)

    async def do_hold(self, step: PlanStep) -> None:
        v = self.plan.mission.vehicle
        tol = step.step.tolerance_m or v.hold_tolerance_m
        speed = step.step.max_speed_m_s or v.hold_max_speed_m_s
        stable = step.step.stable_s if step.step.stable_s is not None else v.hold_stable_s
        self.sup.set_hold_target(step.target_ned_m, tolerance_m=tol, max_speed_m_s=speed, stable_s=stable)
        await self.wait_until(
            lambda: self.sup.hold_stable(),
            f"a stable hold (within {tol} m, below {speed} m/s for {stable} s)",
            step.timeout_s,
        )

    async def do_land(self, step: PlanStep) -> None:
        await self.sup.vehicle.land()
        await self._touchdown_and_disarm(step, "touchdown")

    async def do_return_to_launch(self, step: PlanStep) -> None:
        await self.sup.vehicle.return_to_launch()
        await self._touchdown_and_disarm(step, "touchdown at home")

    async def _touchdown_and_disarm(self, step: PlanStep, touchdown: str) -> None:
        """After a land or a return: wait for the touchdown, then PX4's auto-disarm; no hold after."""
        sup = self.sup
        await self.wait_until(lambda: not sup.vehicle_state().in_air, touchdown, step.timeout_s, flight_state=True)
        await self.wait_until(
            lambda: not sup.vehicle_state().armed, "auto-disarm after landing", 30.0, flight_state=True
        )
        sup.set_hold_target(None)

    async def do_dwell(self, step: PlanStep) -> None:
        await self.pausable_sleep(step.step.duration_s)

    async def do_confirm(self, step: PlanStep) -> None:
        await self.sup.wait_confirm(step, step.step.prompt)

    async def do_throttle(self, step: PlanStep) -> None:
        sup = self.sup
        bench = self.plan.mission.bench
        assert bench is not None  # the plan refuses throttle without a bench section
        thr = step.step.throttle
        if bench.throttle_method == "operator_rc":
            prompt = (
                f"Set the propellers to {thr * 100:.0f} % throttle on your RC, then confirm"
                if thr > 0
                else "Bring the throttle to zero on your RC (propellers stopped), then confirm"
            )
            await sup.wait_confirm(step, prompt)
        else:
            await sup.vehicle.motor_test(thr, step.step.duration_s)
        sup.throttle = thr
        sup.event(
            "mission",
            "throttle",
            f"propeller throttle {thr * 100:.0f} % ({bench.throttle_method})",
            data={"throttle": thr},
        )

    # piloted flight: the pilot flies, these steps wait for and guide them (supervisor/piloted.py)
    do_await_pilot = piloted.do_await_pilot
    do_pilot_hold = piloted.do_pilot_hold
    do_await_landing = piloted.do_await_landing

    # ------------------------------------------------------------------ manipulator steps
    async def gate_arm_motion(self, step: PlanStep) -> None:
        """Wait until the arm may move; log the vehicle's hold state at the moment it starts."""
        sup = self.sup
        m = self.plan.mission
        st = sup.vehicle_state()
        if m.flies and st.in_air:
            await self.wait_until(
                lambda: sup.hold_stable(), "a stable hold before moving the arm", min(step.timeout_s, 60.0)
            )
        elif m.flies and not m.manipulate_on_ground and step.kind not in ("stow", "retract"):
            raise StepFailed(step, "the arm may not move on the ground in a flying mission")
        await sup.wait_not_paused()
        sup.latch.check(f"arm move '{step.kind}'")
        st = sup.vehicle_state()
        sup.event(
            "manipulator",
            "manipulator_move_started",
            f"{step.kind} started",
            data={
                "step": step.index,
                "kind": step.kind,
                "in_air": st.in_air,
                "hold_distance_m": self.distance_to(sup.hold_target),
                "speed_m_s": self.vehicle_speed(),
                "hold_tolerance_m": sup.hold_tolerance_m,
                "stable": sup.hold_stable(),
            },
        )

    async def _move_to_goal(self, step: PlanStep) -> None:
        assert step.goal is not None
        await self.gate_arm_motion(step)
        await self.sup.controller.move_to(step.goal.msg())

    do_tilt = _move_to_goal
    do_bend = _move_to_goal

    async def do_extend(self, step: PlanStep) -> None:
        """To the plan's goal; after an approach planned on the calibrated model, along that
        model's line into the target (the plan gives the distance and direction): an insertion."""
        if step.insert_distance_m is not None:
            await self.do_insert(step)
        else:
            await self._move_to_goal(step)

    async def do_tip_target(self, step: PlanStep) -> None:
        await self._move_to_goal(step)
        if step.step.closed_loop:  # live motion capture corrects the tip (bounded, logged)
            from tiltx_mission.mocap.tip_correction import correct_tip

            await correct_tip(self, step)

    do_stow = _move_to_goal

    async def do_insert(self, step: PlanStep) -> None:
        """Along the target's direction (the plan's, in {U}) or the tip's tangent; on a calibrated
        profile along the calibrated model's line, and the log says which model the line
        followed and, for a fallback to constant curvature, why."""
        assert step.insert_distance_m is not None
        await self.gate_arm_motion(step)
        c = self.sup.controller
        await c.insert(step.insert_distance_m, direction_u=step.insert_direction_u, planned=step.insert_line)
        model, reason = getattr(c, "last_insertion_model", (None, None))
        if model is not None:
            self.sup.event(
                "manipulator",
                "insertion_model",
                f"insertion along the {'calibrated' if model == 'physical' else 'constant-curvature'} model"
                + (f" (the calibrated model could not follow it: {reason})" if reason else ""),
                level=EventLevel.info if reason is None else EventLevel.warning,
                # where its line was planned: with the plan ("plan") or at run time ("process")
                data={
                    "step": step.index,
                    "model": model,
                    "reason": reason,
                    "line_from": getattr(getattr(c, "lines", None), "source", None),
                },
            )

    async def do_retract(self, step: PlanStep) -> None:
        await self.gate_arm_motion(step)
        c = self.sup.controller
        if c.insertions:
            await c.retract()
        else:
            assert step.goal is not None
            await c.move_to(step.goal.msg())

    async def do_sample_grid(self, step: PlanStep) -> None:
        sup = self.sup
        s = step.step
        await self.gate_arm_motion(step)
        repeat = step.repeat_index[-1] if step.repeat_index else s.repeat
        for pt in step.samples:
            await sup.wait_not_paused()
            if self.plan.mission.flies and sup.vehicle_state().in_air:
                await self.wait_until(lambda: sup.hold_stable(), "a stable hold before the next sample", 60.0)
            await sup.controller.move_to(pt.goal.msg())
            t0 = self.clock.now()
            await self.pausable_sleep(s.hold_point_s)
            t1 = self.clock.now()
            sup.log_sample(
                BenchSample(
                    t_start_s=t0,
                    t_end_s=t1,
                    experiment=s.experiment,
                    condition=s.condition,
                    slice=pt.slice,
                    point_id=pt.point_id,
                    repeat=repeat,
                    tilt_deg=s.tilt_deg,
                    extension_mm=s.extension_mm,
                    throttle=s.throttle if s.throttle else sup.throttle,
                    commanded=pt.goal.msg(),
                    model_tip_position_u_m=pt.tip_position_u_m,
                    model_tip_q_u=pt.tip_q_u,
                    tendon_deltas_m=pt.tendon_deltas_m,
                )
            )
        assert step.goal is not None
        await sup.controller.move_to(step.goal.msg())
        sup.event("mission", "sample_grid_done", f"{len(step.samples)} points held", level=EventLevel.info)
