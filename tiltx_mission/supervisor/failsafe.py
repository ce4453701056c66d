"""What happens after a failsafe: the latch everything obeys, and the failsafe's own sequence.

**The latch** (:class:`FailsafeLatch`). The moment a failsafe is decided (any safety rule, an
operator abort, a failed step, a dead task) the latch closes, synchronously, before anything
awaits. From then on:

* no mission step starts (:meth:`FailsafeLatch.check_step`, asked by the executor);
* no arm move starts except the failsafe's emergency retract (the controller's
  :meth:`~tiltx_mission.manipulator.ManipulatorController.lockout`, set by the latch);
* no vehicle command goes out except the failsafe's own (:class:`GatedVehicle`: the mission's
  handle refuses everything, the failsafe's handle :meth:`GatedVehicle.for_failsafe` passes);
* after a pilot takeover no vehicle command goes out at all, the failsafe's included;
* an operator's confirm or resume is refused with the reason (the supervisor asks
  :meth:`FailsafeLatch.refusal`).

Each refusal raises :class:`FailsafeLatched` in the code that tried to act, and is a
``failsafe_refused`` event in the flight log (what was refused, why). The latch is enforced where
the commands go out, so it holds whatever the executor does: cancelling the executor task is how
the run ends quickly, not what keeps it safe (an ``asyncio`` cancellation can be lost, e.g. by
Python 3.11's ``asyncio.wait_for`` when the awaited step finishes in the same loop iteration).

**The sequence** (:class:`FailsafeSequence`): the decision's actions in order — retract the arm
to stow (a faulted servo is rebooted once and the retract tried again), or stop it where it is,
then the vehicle action (hold, return to launch, land; never disarm in the air) — and
:meth:`FailsafeSequence.done`, which tells the supervisor when it has done what it can.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any, Protocol

from tiltx_mission.errors import TiltxError
from tiltx_mission.messages import Event, EventLevel, SafetyAction, SafetyDecision, VehicleState
from tiltx_mission.mission.plan import Plan

PILOT_LAND_TIMEOUT_S = 600.0
"""After a failsafe in piloted flight the run waits this long (mission s) for the pilot to land."""

VEHICLE_COMMANDS = (
    "arm",
    "disarm",
    "set_takeoff_altitude",
    "takeoff",
    "goto_ned",
    "hold",
    "land",
    "return_to_launch",
    "motor_test",
)
"""The vehicle link's methods that command the vehicle (everything else only reads)."""

VEHICLE_PARTS = ("connection", "telemetry", "mode_judge", "commands", "estimator", "vision")
"""The vehicle link's parts (``Vehicle.connection`` ...): each can change the vehicle or the
link's judgement around the gate (``commands.land()``, ``connection.action``), so the gate does
not hand them out; the supervisor reads through the Vehicle's own properties."""


class FailsafeLatched(TiltxError):
    """An action was refused because a failsafe has been decided (or a pilot has the vehicle)."""


class EventSink(Protocol):
    def __call__(
        self,
        source: str,
        kind: str,
        message: str,
        *,
        level: EventLevel = ...,
        data: dict[str, Any] | None = ...,
    ) -> Event: ...


class FailsafeLatch:
    """Closed once, at the first failsafe decision; never opened again in a run."""

    def __init__(self, event: EventSink) -> None:
        self._event = event
        self.decision: SafetyDecision | None = None
        self.pending: SafetyDecision | None = None  # decided in another thread, not yet carried out
        self.pilot_has_vehicle = False
        self._pilot_why = ""
        self._closed = asyncio.Event()
        self._on_close: list[Callable[[SafetyDecision], None]] = []

    @property
    def latched(self) -> bool:
        return self.decision is not None or self.pending is not None

    def close_from_thread(self, decision: SafetyDecision) -> None:
        """A decision taken in another thread (the loop watchdog's, while the event loop is
        blocked): every check refuses from now on; :meth:`close` follows when the loop carries
        the decision out. (One attribute store: safe from any thread.)"""
        if self.pending is None:
            self.pending = decision

    def on_close(self, callback: Callable[[SafetyDecision], None]) -> None:
        """Call ``callback(decision)`` when the latch closes (synchronously, in :meth:`close`)."""
        self._on_close.append(callback)

    def close(self, decision: SafetyDecision) -> bool:
        """Close the latch on ``decision``; True the first time. Synchronous: once this returns,
        every check refuses."""
        if self.decision is not None:
            return False
        self.decision = decision
        self._closed.set()
        self._event(
            "safety",
            "failsafe_latched",
            f"failsafe latched ({decision.rule}): only the failsafe acts from now on",
            level=EventLevel.warning,
            data={"rule": decision.rule, "decision_t_s": decision.t_s},
        )
        for cb in self._on_close:
            cb(decision)
        return True

    def note_pilot_takeover(self, why: str = "a pilot has taken over the vehicle") -> None:
        """A pilot (or another ground station) took the vehicle: no vehicle command of ours from
        now on, not even the failsafe's. (Piloted flight: from the start, ``why`` says so.)"""
        if not self.pilot_has_vehicle:
            self._pilot_why = why
        self.pilot_has_vehicle = True

    async def wait_closed(self) -> None:
        await self._closed.wait()

    def refusal(self) -> str | None:
        """Why an operator's confirm or resume, or a mission action, is refused now (None: it is
        not)."""
        d = self.decision or self.pending
        if d is None:
            return None
        return f"a failsafe is in progress ({d.rule}: {d.reason})"

    def refuse(self, what: str, why: str) -> FailsafeLatched:
        """Log the refusal of ``what`` and return the exception to raise."""
        self._event(
            "safety",
            "failsafe_refused",
            f"refused after the failsafe: {what} ({why})",
            level=EventLevel.warning,
            data={"what": what, "reason": why},
        )
        return FailsafeLatched(f"{what} refused: {why}")

    def check(self, what: str) -> None:
        """Raise :class:`FailsafeLatched` (and log the refusal of ``what``) once latched."""
        why = self.refusal()
        if why is not None:
            raise self.refuse(what, why)

    def check_step(self, label: str) -> None:
        """Raise :class:`FailsafeLatched` if a mission step may not start."""
        self.check(f"step '{label}'")

    def vehicle_refusal(self, command: str, by_failsafe: bool) -> str | None:
        if self.pilot_has_vehicle:
            return self._pilot_why
        if by_failsafe:
            return None
        return self.refusal()


class GatedVehicle:
    """The vehicle link as the supervisor's code sees it: every command logged as a
    ``vehicle_command`` mission event (so the log shows exactly what was commanded, and when) and
    checked against the latch first; a mode change nobody here commanded is latched in
    ``takeover_flag`` for the rules. Reading (state, events, ``wait_update`` ...) passes through.

    The mission's handle refuses every command once the latch is closed; the failsafe's handle
    (:meth:`for_failsafe`) passes until a pilot takes over."""

    def __init__(self, vehicle: Any, latch: FailsafeLatch, event: EventSink, *, by_failsafe: bool = False) -> None:
        self._v = vehicle
        self._latch = latch
        self._event = event
        self._by_failsafe = by_failsafe
        self._pilot_seen = False
        self._px4_failsafe = False
        if not by_failsafe:
            self._v.add_listener(self._on_event)

    def for_failsafe(self) -> GatedVehicle:
        return GatedVehicle(self._v, self._latch, self._event, by_failsafe=True)

    def _on_event(self, ev: Event) -> None:
        # latched at once (the safety loop reads it); the events themselves come from the
        # Vehicle's own queue (``events``)
        # PX4's own failsafe (its state machine chose the mode) has the vehicle too, and we
        # command it no more, but it is PX4's and not a pilot's: px4_failsafe_flag, not
        # takeover_flag (its takeoff-done and after-disarm changes are neither)
        if ev.kind == "mode_changed_externally":
            self._pilot_seen = True
            self._latch.note_pilot_takeover()
        elif ev.kind == "mode_changed_by_vehicle" and (ev.data or {}).get("reason") == "failsafe":
            self._px4_failsafe = True
            self._latch.note_pilot_takeover()  # (no vehicle command of ours from now on)

    @property
    def takeover_flag(self) -> bool:
        """A pilot (or a ground station) took the vehicle: the latch's record of it, unless it
        was PX4's own failsafe that took it (:attr:`px4_failsafe_flag`)."""
        return self._latch.pilot_has_vehicle and (self._pilot_seen or not self._px4_failsafe)

    @property
    def px4_failsafe_flag(self) -> bool:
        """PX4's own failsafe changed the flight mode (PX4 has the vehicle; not a pilot)."""
        return self._px4_failsafe

    @property
    def events(self) -> asyncio.Queue[Event]:
        q: asyncio.Queue[Event] = self._v.events
        return q

    @property
    def state(self) -> VehicleState:
        st: VehicleState = self._v.state
        return st

    async def close(self) -> None:
        await self._v.close()

    def __getattr__(self, name: str) -> Any:
        if name in VEHICLE_PARTS:
            raise AttributeError(
                f"the gated vehicle does not give out the link's part {name!r}: command through its methods "
                f"({', '.join(VEHICLE_COMMANDS)}), read through state, events, wait_update ..."
            )
        attr = getattr(self._v, name)
        if name not in VEHICLE_COMMANDS:
            return attr

        async def call(*args: Any, **kwargs: Any) -> Any:
            why = self._latch.vehicle_refusal(name, self._by_failsafe)
            if why is not None:
                raise self._latch.refuse(f"vehicle command {name}", why)
            t0 = time.monotonic()
            self._event(
                "vehicle",
                "vehicle_command",
                f"vehicle command: {name}({', '.join(_fmt(a) for a in args)})",
                data={
                    "command": name,
                    "args": [float(a) if isinstance(a, int | float) else str(a) for a in args],
                    "by": "failsafe" if self._by_failsafe else "mission",
                    "failsafe": self._by_failsafe,
                },
            )
            try:
                return await attr(*args, **kwargs)
            except Exception as exc:
                self._event(
                    "vehicle",
                    "vehicle_command_failed",
                    f"vehicle command {name} failed after {time.monotonic() - t0:.1f} s: {exc}",
                    level=EventLevel.error,
                )
                raise

        return call


def _fmt(a: Any) -> str:
    return f"{a:.2f}" if isinstance(a, float) and math.isfinite(a) else str(a)


class FailsafeHost(Protocol):
    """What the failsafe sequence needs of the run."""

    @property
    def clock(self) -> Any: ...
    @property
    def controller(self) -> Any: ...
    @property
    def flies(self) -> bool: ...
    @property
    def throttle(self) -> float: ...
    @property
    def plan(self) -> Plan: ...
    @property
    def event(self) -> EventSink: ...
    def vehicle_state(self) -> VehicleState: ...
    def rule_active(self, rule: str) -> bool: ...


class FailsafeSequence:
    """The failsafe's actions, carried out through the failsafe's own vehicle handle."""

    def __init__(self, host: FailsafeHost, vehicle: GatedVehicle) -> None:
        self.host = host
        self.vehicle = vehicle
        self.started_s: float | None = None
        self.vehicle_action: SafetyAction | None = None
        self.vehicle_action_s = 0.0
        self.motors_stopped = False

    async def carry_out(self, decision: SafetyDecision) -> None:
        """The decision's actions in order; the retract is awaited before the vehicle action."""
        if self.started_s is None:
            self.started_s = self.host.clock.now()
        # the propellers are stopped alongside (a MAVLink command with its ack), not before: the
        # retract starts within a servo tick of the decision
        motors = asyncio.ensure_future(self.stop_bench_motors())
        for action in decision.actions:
            if action == SafetyAction.retract_arm:
                await self.retract()
            elif action == SafetyAction.stop_arm:
                self.host.event(
                    "safety", "failsafe_stop_arm", "failsafe: arm stopped where it is", level=EventLevel.warning
                )
                with contextlib.suppress(Exception):
                    self.host.controller.cancel()
            elif action in (SafetyAction.hold, SafetyAction.return_to_launch, SafetyAction.land):
                await self.vehicle_command(action)
        await motors

    async def stop_bench_motors(self) -> None:
        """On the bench, propellers spun by PX4's actuator test are stopped first (the test is
        renewed in the background until its duration; a failsafe must not leave them spinning).
        Once; with the RC throttle method the operator has them."""
        h = self.host
        if self.motors_stopped or h.flies or h.throttle <= 0.0:
            return
        self.motors_stopped = True
        bench = h.plan.mission.bench
        if bench is not None and bench.throttle_method != "px4_motor_test":
            h.event(
                "safety", "failsafe_motors_rc", "failsafe: the propellers are on the operator's RC: stop them there"
            )
            return
        h.event("safety", "failsafe_motors_stop", "failsafe: stopping the propellers (actuator test off)")
        try:
            await self.vehicle.motor_test(0.0, 1.0)
        except Exception as exc:
            h.event(
                "safety",
                "failsafe_motors_stop_failed",
                f"failsafe: could not stop the propellers: {exc!r}",
                level=EventLevel.critical,
            )

    async def retract(self) -> None:
        """Retract the arm to stow. If the controller refuses because a servo reports a hardware
        error (overload, overheating), reboot that servo — the bus restores its multi-turn
        position — and retract once more; a missing servo cannot be recovered here, and the arm
        then holds its last safe goal (the servos keep torque)."""
        h = self.host
        c = h.controller
        if c.is_stowed:
            return
        h.event("safety", "failsafe_retract_started", "failsafe: retracting the arm to stow", level=EventLevel.warning)
        from tiltx_mission.manipulator import ManipulatorFault

        for attempt in (1, 2):
            try:
                # asyncio.timeout, not wait_for: the retract runs in this task, at once (Python
                # 3.11's wait_for runs it in a new task, a loop turn later: after whatever else
                # is ready, such as the executor's cancellation, while its first goal waits)
                async with asyncio.timeout(h.clock.to_wall(120.0)):
                    await c.emergency_retract()
            except ManipulatorFault as exc:
                if attempt == 1 and "hardware error" in str(exc):
                    h.event(
                        "safety",
                        "failsafe_servo_reboot",
                        f"failsafe: rebooting the faulted servo(s) before the retract ({exc})",
                        level=EventLevel.warning,
                    )
                    try:
                        ids = await asyncio.wait_for(c.reset_faults(reboot=True), 10.0)
                    except Exception as exc2:
                        h.event(
                            "safety",
                            "failsafe_retract_failed",
                            f"failsafe: servo recovery failed, the arm holds its last safe goal: {exc2!r}",
                            level=EventLevel.critical,
                        )
                        return
                    h.event("safety", "failsafe_servo_rebooted", f"failsafe: servo(s) {ids} rebooted, turns restored")
                    continue
                h.event(
                    "safety",
                    "failsafe_retract_failed",
                    f"failsafe: retract impossible, the arm holds its last safe goal: {exc}",
                    level=EventLevel.critical,
                )
                return
            except Exception as exc:
                h.event(
                    "safety", "failsafe_retract_failed", f"failsafe: retract failed: {exc!r}", level=EventLevel.critical
                )
                return
            h.event("safety", "failsafe_retract_done", "failsafe: arm stowed", level=EventLevel.warning)
            return

    async def vehicle_command(self, action: SafetyAction) -> None:
        h = self.host
        if not h.vehicle_state().in_air or not h.flies:
            h.event("safety", "failsafe_on_ground", f"failsafe: no {action.value}, the vehicle is not flying")
            return
        h.event(
            "safety",
            "failsafe_vehicle_action",
            f"failsafe: vehicle {action.value}",
            level=EventLevel.warning,
            data={"action": action.value},
        )
        self.vehicle_action = action
        self.vehicle_action_s = h.clock.now()
        try:
            if action == SafetyAction.hold:
                await self.vehicle.hold()
            elif action == SafetyAction.return_to_launch:
                await self.vehicle.return_to_launch()
            else:
                await self.vehicle.land()
        except FailsafeLatched:
            pass  # a pilot has the vehicle (logged as failsafe_refused)
        except Exception as exc:
            h.event(
                "safety",
                "failsafe_vehicle_action_failed",
                f"failsafe: vehicle {action.value} failed: {exc!r}",
                level=EventLevel.critical,
            )

    def done(self) -> bool:
        """The failsafe has done what it can: the vehicle is down, or holding, or not ours."""
        h = self.host
        now = h.clock.now()
        if self.started_s is None:
            self.started_s = now
        vs = h.vehicle_state()
        since = now - self.started_s
        if not vs.in_air and not vs.armed:
            return True  # landed (or never flew)
        if h.plan.mission.vehicle.control == "pilot":  # piloted: the pilot lands; we wait for it
            if since > PILOT_LAND_TIMEOUT_S:
                h.event(
                    "safety",
                    "failsafe_pilot_land_timeout",
                    f"failsafe: the pilot has not landed within {PILOT_LAND_TIMEOUT_S:g} s; the arm stays stowed",
                    level=EventLevel.critical,
                )
                return True
            return False
        if h.rule_active("pilot_takeover"):
            return since > 1.0  # the pilot has the vehicle
        act = self.vehicle_action
        if act == SafetyAction.hold:
            return now - self.vehicle_action_s > 3.0
        if act in (SafetyAction.return_to_launch, SafetyAction.land):
            if now - self.vehicle_action_s > 300.0:
                h.event(
                    "safety",
                    "failsafe_land_timeout",
                    "failsafe: vehicle did not land in time",
                    level=EventLevel.critical,
                )
                return True
            return False
        if h.rule_active("link_loss"):
            return since > 60.0  # PX4's own data-link-loss failsafe acts; wait for it or the link
        return since > 3.0
