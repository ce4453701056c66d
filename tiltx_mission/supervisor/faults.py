"""`run --fault SPEC`: inject a simulator fault at a time or at a step, for drills and tests.

``SPEC = KIND[:ARGS][@WHEN]``

* ``KIND[:ARGS]`` is a fault of the simulated vehicle (``tiltx-mission sim-vehicle --help``
  lists them: deny-arm, gps-loss, battery, battery-drain, link-drop, pilot-mode, slow-acks,
  no-acks, wind, force, gusts, ...), of the servo emulator (unplug, noreply, corrupt, overload,
  overheat, low_voltage, stall, load, clear; a servo is named by its id or its role, e.g.
  ``overload:tendon1``), or of the supervisor itself: ``loop-stall:SECONDS`` (blocks the event
  loop, to drill the watchdog) and the operator's commands, sent through
  ``Supervisor.handle_command`` as the dashboard sends them: ``operator-abort``,
  ``operator-pause``, ``operator-resume`` and ``operator-confirm`` (a confirm that comes when it
  comes: late, early, after a failsafe — the supervisor accepts or refuses it as it would the
  dashboard's). A run without ``--auto-confirm`` and without an ``operator-confirm`` is a confirm
  that never comes.
* ``WHEN`` is ``SECONDS`` of mission time after the start (default 0), ``step=N`` (when step N
  starts, 1-based), or ``step=KIND[+SECONDS]`` (SECONDS after the first step of that kind starts,
  e.g. ``@step=insert+1``).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any, Protocol

from tiltx_mission.errors import UserError
from tiltx_mission.messages import CommandKind, CommandReply, EventLevel, OperatorCommand, StepInfo
from tiltx_mission.mission.plan import Plan
from tiltx_mission.profile import SERVO_ROLES
from tiltx_mission.supervisor.failsafe import EventSink


class FaultHost(Protocol):
    """What the fault injector needs of the run (the supervisor provides it)."""

    plan: Plan
    t_start: float
    steps: list[StepInfo]
    sim_vehicle: Any
    emulated_bus: Any

    @property
    def clock(self) -> Any: ...
    @property
    def finished(self) -> bool: ...
    @property
    def event(self) -> EventSink: ...
    async def handle_command(self, cmd: OperatorCommand, client: str | None = None) -> CommandReply: ...


SUPERVISOR_KINDS = {
    "loop-stall": "SECONDS: block the supervisor's event loop (drills the loop-stall watchdog)",
    "operator-abort": "an operator abort, as from the dashboard",
    "operator-pause": "an operator pause, as from the dashboard",
    "operator-resume": "an operator resume, as from the dashboard",
    "operator-confirm": "an operator confirm, as from the dashboard (late, early or refused: as it comes)",
}

MOCAP_KINDS = {
    "mocap-occlude": "[SECONDS]: the mocap stand-in streams the vehicle's rigid body untracked (markers hidden)",
    "mocap-stop": "[SECONDS]: the mocap stand-in sends no frames (the mocap PC gone)",
}
"""Faults of the simulators' mocap stand-in (a mocap-vision mission on the simulated vehicle)."""

OPERATOR_COMMANDS: dict[str, CommandKind] = {
    "operator-abort": CommandKind.abort,
    "operator-pause": CommandKind.pause,
    "operator-resume": CommandKind.resume,
    "operator-confirm": CommandKind.confirm,
}
"""The supervisor fault kinds that are operator commands, and the command each sends."""
FAULT_OPERATOR = "fault-injection"
"""The operator name of the commands the fault injector sends (in the flight log)."""


def fault_help() -> str:
    from tiltx_mission.servo.emulator.faults import KINDS as SERVO_KINDS
    from tiltx_mission.vehicle.sim.faults import FAULT_KINDS

    lines = [
        "--fault SPEC = KIND[:ARGS][@WHEN], WHEN = SECONDS | step=N | step=KIND[+SECONDS]",
        "  vehicle: " + ", ".join(FAULT_KINDS),
        "  servos:  " + ", ".join(SERVO_KINDS) + " (KIND:ID_OR_ROLE[:VALUE], e.g. overload:tendon1)",
        "  supervisor: " + ", ".join(f"{k} ({v})" for k, v in SUPERVISOR_KINDS.items()),
        "  mocap stand-in: " + ", ".join(f"{k} ({v})" for k, v in MOCAP_KINDS.items()),
        "  e.g. --fault link-drop:5@step=insert+1  --fault overload:tilt@40  --fault pilot-mode:POSCTL@step=tilt",
        "       --fault operator-confirm@step=confirm+20 (a late confirm; without --auto-confirm)",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class ScheduledFault:
    spec: str
    target: str  # vehicle, servo, supervisor
    fault: Any  # the target's parsed fault
    at_s: float | None = None
    at_step: int | None = None  # 0-based plan index
    at_kind: str | None = None
    after_s: float = 0.0


def _parse_when(spec: str, when: str, sup: FaultHost) -> tuple[float | None, int | None, str | None, float]:
    when = when.strip()
    if not when.startswith("step="):
        try:
            t = float(when)
        except ValueError:
            raise UserError(
                f"--fault {spec!r}: WHEN must be SECONDS, step=N or step=KIND[+SECONDS] (got {when!r})"
            ) from None
        if t < 0:
            raise UserError(f"--fault {spec!r}: time must not be negative")
        return t, None, None, 0.0
    what = when[5:]
    after = 0.0
    if "+" in what:
        what, _, plus = what.partition("+")
        try:
            after = float(plus)
        except ValueError:
            raise UserError(f"--fault {spec!r}: expected seconds after '+', got {plus!r}") from None
    if what.isdigit():
        n = int(what)
        if not 1 <= n <= len(sup.plan.steps):
            raise UserError(f"--fault {spec!r}: step {n} does not exist (the plan has {len(sup.plan.steps)} steps)")
        return None, n - 1, None, after
    kinds = [s.kind for s in sup.plan.steps]
    if what not in kinds:
        raise UserError(
            f"--fault {spec!r}: the mission has no '{what}' step (steps: {', '.join(dict.fromkeys(kinds))})"
        )
    return None, None, what, after


def parse_one(spec: str, sup: FaultHost) -> ScheduledFault:
    from tiltx_mission.servo.emulator.faults import KINDS as SERVO_KINDS
    from tiltx_mission.servo.emulator.faults import parse_fault
    from tiltx_mission.vehicle.sim.faults import FAULT_KINDS, VehicleFault

    body, _, when = spec.partition("@")
    at_s, at_step, at_kind, after = _parse_when(spec, when, sup) if when else (0.0, None, None, 0.0)
    kind, _, args = body.partition(":")
    kind = kind.strip().lower()
    fault: Any
    if kind in FAULT_KINDS:
        target, fault = "vehicle", VehicleFault.parse(body)
    elif kind.replace("-", "_") in SERVO_KINDS:
        target = "servo"
        servos = sup.plan.profile.servos
        roles = {r: servos.axis(r).id for r in SERVO_ROLES}  # this profile's ids, listed in errors
        sfault = parse_fault(kind + (":" + args if args else ""), roles=roles)
        ids = set(sup.plan.profile.servos.ids)
        fault = sfault
        if sfault.id is not None and sfault.id not in ids:
            raise UserError(
                f"--fault {spec!r}: no servo {fault.id} in the profile (ids {sorted(ids)}, or a role: {', '.join(SERVO_ROLES)})"
            )
    elif kind in MOCAP_KINDS:
        target = "mocap"
        try:
            duration = float(args) if args else None
        except ValueError:
            raise UserError(f"--fault {spec!r}: {kind} takes SECONDS or nothing ({kind}:2)") from None
        if duration is not None and not 0 < duration <= 600:
            raise UserError(f"--fault {spec!r}: {kind} seconds must be within 0..600")
        fault = (kind, duration)
    elif kind in SUPERVISOR_KINDS:
        target = "supervisor"
        value = None
        if kind == "loop-stall":
            try:
                value = float(args)
            except ValueError:
                raise UserError(f"--fault {spec!r}: loop-stall needs SECONDS (loop-stall:2)") from None
            if not 0 < value <= 60:
                raise UserError(f"--fault {spec!r}: loop-stall seconds must be within 0..60")
        elif args:
            raise UserError(f"--fault {spec!r}: {kind} takes no value")
        fault = (kind, value)
    else:
        raise UserError(f"--fault {spec!r}: unknown fault {kind!r}\n{fault_help()}")
    return ScheduledFault(spec, target, fault, at_s, at_step, at_kind, after)


class FaultInjector:
    def __init__(self, sup: FaultHost, faults: list[ScheduledFault]) -> None:
        self.sup = sup
        self.faults = faults
        self.fired: list[ScheduledFault] = []

    @classmethod
    def parse(cls, specs: list[str], sup: FaultHost) -> FaultInjector:
        return cls(sup, [parse_one(s, sup) for s in specs])

    def refusal(self, *, simulated_vehicle: bool, simulated_servos: bool) -> str | None:
        """Why these faults cannot run with this run's parts, or None. A vehicle fault needs the
        simulated vehicle and a servo fault the servo emulator; each is checked on its own, so
        servo faults on the emulator work on a run with a real vehicle (PX4 SITL), and the
        reverse."""
        for f in self.faults:
            if f.target == "vehicle" and not simulated_vehicle:
                return (
                    f"--fault {f.spec!r} injects into the simulated vehicle; it cannot be used with --vehicle "
                    "(on PX4 SITL use PX4's own `failure` command and parameters: docs/sitl.md)"
                )
            if f.target == "mocap" and not simulated_vehicle:
                return f"--fault {f.spec!r} injects into the simulated vehicle's mocap stand-in; it cannot be used with --vehicle"
            if f.target == "servo" and not simulated_servos:
                return f"--fault {f.spec!r} injects into the servo emulator; it cannot be used with --servos"
        return None

    def _due(self, f: ScheduledFault) -> bool:
        sup = self.sup
        now = sup.clock.now() - sup.t_start
        if f.at_s is not None:
            return now >= f.at_s
        started = None
        for s in sup.steps:
            if s.started_s is None:
                continue
            if (f.at_step is not None and s.index == f.at_step) or (f.at_kind is not None and s.kind == f.at_kind):
                started = s.started_s
                break
        return started is not None and sup.clock.now() >= started + f.after_s

    async def run(self) -> None:
        pending = list(self.faults)
        while pending and not self.sup.finished:
            for f in list(pending):
                if self._due(f):
                    pending.remove(f)
                    await self.fire(f)
            await asyncio.sleep(0.01)

    async def fire(self, f: ScheduledFault) -> None:
        sup = self.sup
        self.fired.append(f)
        sup.event(
            "supervisor",
            "fault_injected",
            f"injected fault {f.spec}",
            level=EventLevel.warning,
            data={"spec": f.spec, "target": f.target},
        )
        if f.target == "vehicle":
            sup.sim_vehicle.inject(f.fault)
        elif f.target == "servo":
            sup.emulated_bus.emulator.apply(f.fault)
        elif f.target == "mocap":
            await self._mocap_fault(*f.fault)
        else:
            kind, value = f.fault
            if kind == "loop-stall":
                time.sleep(value)  # the fault: block the event loop
            else:
                await sup.handle_command(OperatorCommand(command=OPERATOR_COMMANDS[kind], operator=FAULT_OPERATOR))

    async def _mocap_fault(self, kind: str, duration_s: float | None) -> None:
        standin = getattr(self.sup, "mocap_standin", None)
        if standin is None:
            self.sup.event(
                "supervisor", "fault_not_applied", f"{kind}: no mocap stand-in in this run (a mocap-vision mission on "
                "the simulated vehicle has one)", level=EventLevel.warning,
            )  # fmt: skip
            return
        toggle = standin.occlude if kind == "mocap-occlude" else standin.pause
        toggle(True)
        if duration_s is not None:
            asyncio.get_running_loop().call_later(self.sup.clock.to_wall(duration_s), toggle, False)
