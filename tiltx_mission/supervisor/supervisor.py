"""The supervisor: one asyncio task group that runs a mission.

It owns the vehicle link (MAVSDK), the manipulator controller (servo bus), the mission executor,
the safety monitor, the flight log and the state publisher for the dashboard link. Every task's
failure is caught, logged and turned into an outcome; none is lost silently.

Failsafe (any rule of :class:`~tiltx_mission.supervisor.safety.SafetyMonitor`, operator abort
included, or a failed step): the latch closes at once — from then on only the failsafe acts, which
the executor, the controller and the vehicle handle enforce (:mod:`tiltx_mission.supervisor.failsafe`,
where "what happens after a failsafe" is written down) — the executor is cancelled, the arm
retracts to stow (fast, tendon compensation kept), then the vehicle action the mission's policy
names (hold, return to launch, land; never disarm in the air), then the run ends. Each stage is a
mission event in the log.

Time: ``clock`` is mission time (scaled by ``--time-scale`` on simulators); timeouts of steps and
rules are in mission time, except the vehicle link's heartbeat age, which MAVSDK measures on the
wall clock.

Wake-ups (each costs the Pi CPU): the safety loop runs every ``SAFETY_PERIOD_S`` (wall) and
publishes the state record every ``PUBLISH_PERIOD_S`` of mission time (at most 50 Hz of wall time; on a
grid of that period, so that late wake-ups on a loaded machine do not lower the rate)
from the same snapshot it judged, waking for whichever is due first; the publisher loop beats the
loop watchdog and publishes only while the safety loop is busy with a decision (or late); the
executor waits on events, not polls — a vehicle condition is re-checked at the vehicle's next
telemetry message (:meth:`Vehicle.wait_update`), a dwell is one timer that a pause
cuts short; vehicle events are awaited on their queue; the controller's tick is one job on the
servo bus thread.

Exit codes (:class:`ExitCode`): 0 completed, 2 setup error (bad input, hardware not found),
3 aborted by the operator, 4 ended by a failsafe, 5 a step failed (then the failsafe ran too),
6 internal error.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import enum
import math
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltx_mission.clock import ScaledClock, Wakeup
from tiltx_mission.errors import UserError
from tiltx_mission.messages import (
    CommandKind,
    CommandReply,
    Event,
    EventLevel,
    EventMsg,
    ManipulatorState,
    MissionProgress,
    OperatorCommand,
    PilotGuidance,
    RunState,
    SafetyAction,
    SafetyDecision,
    SafetyMsg,
    ServoStates,
    StateMsg,
    StepInfo,
    StepStatus,
    VehicleState,
)
from tiltx_mission.mission.plan import Plan, PlanStep
from tiltx_mission.supervisor.failsafe import FailsafeLatch, FailsafeLatched, FailsafeSequence
from tiltx_mission.supervisor.piloted import PilotedFlight


class ExitCode(enum.IntEnum):
    COMPLETED = 0
    SETUP_ERROR = 2
    ABORTED = 3
    FAILSAFE = 4
    STEP_FAILED = 5
    INTERNAL_ERROR = 6


@dataclass
class RunOptions:
    vehicle_url: str | None = None  # None: the built-in simulated vehicle
    system_id: int = 1  # our MAVLink system id on --vehicle: the vehicle's MAV_SYS_ID
    servo_port: str | None = None  # None: the built-in servo emulator
    confirm_real_hardware: bool = False
    time_scale: float = 1.0
    sitl: bool = False  # the vehicle is PX4 SITL running at time_scale (PX4_SIM_SPEED_FACTOR)
    faults: list[str] = field(default_factory=list)
    log_path: Path | None = None
    logs_dir: Path = Path("logs")
    link: bool = True
    link_host: str = "127.0.0.1"
    link_port: int | None = None  # None: the default port, or a free one if it is taken
    token_file: Path | None = None
    observer_token_file: Path | None = None
    foxglove: tuple[str, int] | None = None  # (host, port) of the live Foxglove server (run --foxglove)
    auto_confirm: bool = False
    progress: bool = True  # print step progress on stdout
    stdin_commands: bool = True  # read Enter/p/r/a from a terminal (off under --tui: Textual owns it)
    rate_hz: float = 100.0
    plan_origin: str = "compiled"  # or "plan cache FILE (compiled at ...)": the flight log's run metadata
    mocap_config: Path | None = None  # OptiTrack Motive over NatNet: poses into the flight log
    sim_mocap: bool | None = None  # the emulated bench's motion capture; None: on for a bench mission on the simulators
    sim_gust_accel_m_s2: float = 0.05  # turbulence of the simulated vehicle, so holds are not perfect
    sim_extra_outputs: list[str] = field(default_factory=list)  # e.g. udpout://127.0.0.1:14550 for QGC
    sim_system_id: int = 1
    sim_pilot: bool = False  # piloted mission on the simulators: a simulated pilot flies by the guidance
    sim_pilot_seed: int = 0

    @property
    def simulated_vehicle(self) -> bool:
        return self.vehicle_url is None

    @property
    def simulated_servos(self) -> bool:
        return self.servo_port is None


PUBLISH_PERIOD_S = 0.1  # mission seconds between state records (log + link): 10 Hz ...
PUBLISH_MIN_WALL_S = 0.02  # ... but not more often than 50 Hz of wall time under --time-scale
PUBLISH_FALLBACK_S = 0.15  # the publisher loop takes over when the safety loop's record is this late
LOOP_BLOCK_LOG_S = 0.3  # a loop block this long (wall) is logged even below the watchdog's failsafe limit
PROGRESS_EVERY = 5  # the mission progress (with its step list) every 5th record, and on each event
GIL_SWITCH_INTERVAL_S = 0.001
"""While a run is under way, a thread that holds the GIL (the servo bus thread, an emulated
bench's motion-capture solver, the MAVSDK callbacks) hands it over to the event loop within this
(``sys.setswitchinterval``). Python's default, 5 ms, is half a servo tick at 100 Hz: a loop that
gave the GIL up for a file write could wait that long to carry a failsafe decision on."""
SAFETY_LATE_S = 0.05
"""A safety-loop wake-up this late (wall seconds) follows a block of the event loop: what was
queued meanwhile runs before the rules are evaluated (``Supervisor._safety_loop``)."""
SAFETY_PERIOD_S = 0.1  # wall seconds between safety evaluations (10 Hz, the rate of the vehicle's
# position telemetry); a manipulator fault, an operator abort, a vehicle event (link lost, pilot
# takeover) or a loop stall wakes the monitor at once (Supervisor.poke_safety). The controller
# stops a move on a servo fault by itself, within its tick.


def safety_sleep_wall_s(to_publish_wall_s: float, due_s: float | None, now_s: float, scale: float) -> float:
    """How long the safety loop sleeps (wall seconds): until the next period, the next state
    record, or the end of a pending condition's debounce (``due_s``, clock time:
    :meth:`SafetyMonitor.next_due_s`), whichever comes first. Never less than half the shortest
    publish period for the record (a record that could not be written must not make the loop
    spin), nor less than 1 ms for a debounce (one whose end has passed fires at that evaluation
    and latches)."""
    sleep = max(0.5 * PUBLISH_MIN_WALL_S, min(SAFETY_PERIOD_S, to_publish_wall_s))
    if due_s is not None:
        sleep = min(sleep, max(0.001, (due_s - now_s) / scale))
    return sleep


class Supervisor:
    def __init__(self, plan: Plan, options: RunOptions) -> None:
        self.plan = plan
        self.opts = options
        sim_time_ok = options.simulated_servos and (options.simulated_vehicle or options.sitl)
        if options.time_scale != 1.0 and not sim_time_ok:
            raise UserError("--time-scale works only with the simulators (no --vehicle/--servos)")
        self.clock = ScaledClock(options.time_scale)
        self.mocap_cfg: Any = None
        if options.mocap_config is not None:
            from tiltx_mission.mocap.config import load_mocap_config

            self.mocap_cfg = load_mocap_config(options.mocap_config)  # a bad file stops the run here
        self.mocap: Any = None
        self.mocap_tip: Any = None  # the live tip track (TipTap) when motion capture runs
        self.px4_global_origin: tuple[float, float, float] | None = None  # sent by preflight to a GPS-less PX4
        self.mocap_standin: Any = None  # the simulators' mocap stand-in (a mocap mission on the simulated vehicle)
        self.outcome: ExitCode | None = None
        self.outcome_reason = ""
        self.paused = False
        self._resume = asyncio.Event()
        self._resume.set()
        self._pause_wake = Wakeup()  # sleeps a pause cuts short
        self._confirm = asyncio.Event()
        self._confirmed_by = ""
        self._finished = asyncio.Event()
        self.abort_requested = False
        self.abort_operator = ""
        self.failsafe_active = False
        self.state = RunState.starting
        self.prompt: str | None = None
        self.wall: dict[str, Any] | None = None
        self.throttle = 0.0
        self.hold_target: tuple[float, float, float] | None = None
        self.hold_tolerance_m = plan.mission.vehicle.hold_tolerance_m
        self.pilot: PilotedFlight | None = (
            PilotedFlight(plan.mission) if plan.mission.vehicle.control == "pilot" else None
        )  # piloted flight: the guidance, the pilot's readiness (supervisor/piloted.py)
        self.sim_pilot: Any = None  # run --sim-pilot: the simulated pilot (vehicle/sim/pilot.py)
        self.latest_guidance: PilotGuidance | None = None  # the last guidance published
        self.steps = [
            StepInfo(index=s.index, kind=s.kind, label=s.label, estimate_s=round(s.estimate_s, 1)) for s in plan.steps
        ]
        self.current_step: int | None = None
        self.t_start = 0.0
        self.decisions: list[SafetyDecision] = []
        self.events: list[Event] = []
        self._exec_task: asyncio.Task[None] | None = None
        self._hold_monitor: Any = None
        self._stable = False
        self.log: Any = None
        self.link: Any = None
        self.foxglove: Any = None  # the live Foxglove feed (foxglove_live.LiveFeed), with --foxglove
        self._scene: Any = None  # the 3-D scene's encoder, shared by the flight log and the live feed
        self._live_deferred: list[Any] = []  # live records held back while a decision is written
        self.vehicle: Any = None
        self.controller: Any = None
        self.solver_process: Any = None
        """the run's worker process for the calibrated model's statics (a
        :class:`~tiltx_mission.kinematics.solver_process.SolverProcess`, made at bring-up): the
        controller's lines the plan has not and the closed-loop tip correction share it"""
        self.sim_vehicle: Any = None
        self.emulated_bus: Any = None
        self.faults: Any = None
        self.watchdog: Any = None
        self.monitor: Any = None
        self.log_path: Path | None = None
        self._bg: set[asyncio.Future[Any]] = set()
        self._thread_decisions: collections.deque[SafetyDecision] = collections.deque()
        self._safety_wake = Wakeup(latch=True)  # the safety loop's sleep (poke_safety); a poke that
        # comes while the rules are being evaluated is kept: the next sleep returns at once
        self._loop: asyncio.AbstractEventLoop | None = None  # the run's loop, for pokes from threads
        self._failsafe_started = asyncio.Event()
        self._publish_count = 0
        self._progress_dirty = True
        self._published_wall = -math.inf  # time.monotonic() of the last state record
        self._publish_due = -math.inf  # when the next one is due: on a grid of the period (see _publish_state)
        self._publish_period_wall = max(PUBLISH_MIN_WALL_S, PUBLISH_PERIOD_S / self.clock.scale)
        self._safety_publishes = True  # False while the safety loop handles a decision
        self.failsafe_outcome: ExitCode | None = None
        self.latch = FailsafeLatch(self.event)
        self.latch.on_close(self._on_latch)
        self.failsafe: FailsafeSequence | None = None  # set up with the vehicle
        self._defer_flush = False  # True while a decision's records are written (see _handle_decision)
        self._deferred_prints: list[tuple[str, bool]] = []

    # ================================================================== public API
    async def run(self) -> ExitCode:
        """Run the mission to its end; returns how it ended."""
        self._loop = asyncio.get_running_loop()
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, GIL_SWITCH_INTERVAL_S))
        try:
            return await self._run()
        finally:
            sys.setswitchinterval(switch)

    async def _run(self) -> ExitCode:
        async with contextlib.AsyncExitStack() as stack:
            try:
                await self._setup(stack)
            except UserError:
                raise
            except Exception as exc:  # hardware not found, simulator failed to start, ...
                self._print(f"setup failed: {exc}", err=True)
                if self.log is not None:
                    self.event("supervisor", "setup_failed", f"setup failed: {exc}", level=EventLevel.critical)
                self.outcome, self.outcome_reason = ExitCode.SETUP_ERROR, f"setup failed: {exc}"
                return self.outcome
            self._install_signal_handlers(stack)
            self.state = RunState.running
            self.t_start = self.clock.now()
            self.event("supervisor", "mission_started", f"mission '{self.plan.mission.mission}' started")
            try:
                async with asyncio.TaskGroup() as tg:
                    self._exec_task = tg.create_task(self._run_executor(), name="executor")
                    tg.create_task(self._guard(self._safety_loop), name="safety")
                    tg.create_task(self._guard(self._publish_loop), name="publisher")
                    events = tg.create_task(self._guard(self._vehicle_event_loop), name="vehicle-events")
                    tg.create_task(self._cancel_when_finished(events), name="stopper")
                    if self.faults is not None:
                        tg.create_task(self._guard(self.faults.run), name="faults")
                    if self.sim_pilot is not None:
                        tg.create_task(self._guard(self.sim_pilot.run), name="sim-pilot")
                    if self.opts.stdin_commands and sys.stdin is not None and sys.stdin.isatty():
                        tg.create_task(self._guard(self._stdin_loop), name="stdin")
            except BaseExceptionGroup as eg:  # a task died of a bug: record it, end the run safely
                for err in eg.exceptions:
                    self.event("supervisor", "task_failed", f"internal error: {err!r}", level=EventLevel.critical)
                if self.outcome is None:
                    self.outcome, self.outcome_reason = ExitCode.INTERNAL_ERROR, f"internal error: {eg.exceptions[0]!r}"
            if self.outcome is None and self.failsafe_outcome is not None:
                self.outcome = self.failsafe_outcome
            if self.outcome is None:
                self.outcome, self.outcome_reason = ExitCode.INTERNAL_ERROR, "ended without an outcome"
            self.state = {
                ExitCode.COMPLETED: RunState.completed,
                ExitCode.ABORTED: RunState.aborted,
            }.get(self.outcome, RunState.failed)
            self.event(
                "supervisor",
                "mission_ended",
                f"mission ended: {self.outcome.name.lower()}"
                + (f" ({self.outcome_reason})" if self.outcome_reason else ""),
                data={
                    "exit_code": int(self.outcome),
                    "outcome": self.outcome.name.lower(),
                    "reason": self.outcome_reason,
                },
                level=EventLevel.info if self.outcome == ExitCode.COMPLETED else EventLevel.warning,
            )
            self._publish_state()
        return self.outcome

    async def handle_command(self, cmd: OperatorCommand, client: str | None = None) -> CommandReply:
        """Operator commands from the link (which has already refused observers), the TUI, stdin
        or a signal. ``client`` names the sender for the log."""
        update: dict[str, Any] = {"t_s": self.clock.now()}
        if client is not None:
            update["operator"] = client if cmd.operator in ("", "local") else f"{cmd.operator} ({client})"
        cmd = cmd.model_copy(update=update)
        if self.log is not None:
            self.log.write("/operator/commands", cmd, t_s=cmd.t_s)
        kind = cmd.command
        ok, reason = True, ""
        if kind == CommandKind.abort:
            if self.latch.latched:
                ok, reason = False, f"already ending: {self.latch.refusal()}; the failsafe goes on"
            elif self.outcome is not None:
                ok, reason = False, "already ending"
            else:
                self.abort_requested = True
                self.poke_safety()
                self.abort_operator = cmd.operator
        elif kind == CommandKind.pause:
            if self.latch.latched:
                ok, reason = False, f"{self.latch.refusal()}: the failsafe does not pause"
            elif self.outcome is not None:
                ok, reason = False, "not running"
            elif self.paused:
                ok, reason = False, "already paused"
            else:
                self._set_paused(True)
                self.state = RunState.paused
                with contextlib.suppress(Exception):
                    self.controller.pause()
        elif kind == CommandKind.resume:
            if self.latch.latched:
                ok, reason = False, self.latch.refusal() or ""
            elif not self.paused:
                ok, reason = False, "not paused"
            else:
                self._set_paused(False)
                self.state = RunState.waiting_confirm if self.prompt else RunState.running
                with contextlib.suppress(Exception):
                    self.controller.resume()
        elif kind == CommandKind.confirm:
            if self.latch.latched:
                ok, reason = False, self.latch.refusal() or ""
            elif self.prompt is None:
                ok, reason = False, "nothing waits for confirmation"
            elif cmd.step is not None and cmd.step != self.current_step:
                ok, reason = False, f"step {cmd.step} is not the step waiting (step {self.current_step})"
            elif self._confirm.is_set():  # a second operator answering the same prompt
                ok, reason = False, f"already confirmed by '{self._confirmed_by}'"
            else:
                self._confirmed_by = cmd.operator
                self._confirm.set()
        self.event(
            "operator",
            f"command_{kind.value}",
            f"operator '{cmd.operator}': {kind.value}" + ("" if ok else f" refused ({reason})"),
            level=EventLevel.warning if kind == CommandKind.abort else EventLevel.info,
        )
        return CommandReply(command=kind, accepted=ok, reason=reason)

    # ================================================================== used by the executor
    def vehicle_state(self) -> VehicleState:
        st: VehicleState = self.vehicle.state
        return st

    @property
    def flies(self) -> bool:
        return self.plan.mission.flies

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    def rule_active(self, rule: str) -> bool:
        return bool(self.monitor is not None and self.monitor.is_active(rule))

    def event(
        self,
        source: str,
        kind: str,
        message: str,
        *,
        level: EventLevel = EventLevel.info,
        data: dict[str, Any] | None = None,
    ) -> Event:
        ev = Event(t_s=self.clock.now(), level=level, source=source, kind=kind, message=message, data=data or {})
        self.events.append(ev)
        self._progress_dirty = True
        if self.log is not None:
            self.log.write("/mission/events", ev, t_s=ev.t_s, flush=not self._defer_flush)
        self._emit(EventMsg(event=ev))
        if self.opts.progress and (
            level in (EventLevel.warning, EventLevel.error, EventLevel.critical) or source == "safety"
        ):
            self._print(f"[{self._t():7.1f} s] {level.value.upper()}: {message}")
        if self.pilot is not None and source == "safety":
            land = self.pilot.note(kind)  # the failsafe's retract ended: the pilot lands now
            if land is not None:
                self.event("safety", "pilot_land_now", land, level=EventLevel.critical)
        return ev

    def step_started(self, step: PlanStep) -> None:
        self.current_step = step.index
        info = self.steps[step.index]
        self.steps[step.index] = info.model_copy(update={"status": StepStatus.running, "started_s": self.clock.now()})
        self.event(
            "mission",
            "step_started",
            f"step {step.index + 1}/{len(self.steps)}: {step.label}",
            data={"step": step.index, "kind": step.kind},
        )
        if self.opts.progress:
            self._print(f"[{self._t():7.1f} s] step {step.index + 1}/{len(self.steps)} {step.label} ...")

    def step_ended(self, step: PlanStep, status: StepStatus) -> None:
        info = self.steps[step.index]
        started = info.started_s or self.clock.now()
        self.steps[step.index] = info.model_copy(update={"status": status, "ended_s": self.clock.now()})
        dur = self.clock.now() - started
        self.event(
            "mission",
            f"step_{status.value}",
            f"step {step.index + 1}/{len(self.steps)}: {step.label}: {status.value} ({dur:.1f} s)",
            data={"step": step.index, "kind": step.kind, "duration_s": dur},
            level=EventLevel.info if status == StepStatus.done else EventLevel.error,
        )
        if self.opts.progress:
            self._print(
                f"[{self._t():7.1f} s] step {step.index + 1}/{len(self.steps)} {step.label}: {status.value} ({dur:.1f} s)"
            )

    def _set_paused(self, paused: bool) -> None:
        """The run's pause flag; a pause cuts short every :meth:`sleep_unless_paused`."""
        self.paused = paused
        if paused:
            self._resume.clear()
            self._pause_wake.wake()
        else:
            self._resume.set()

    async def wait_not_paused(self) -> None:
        await self._resume.wait()

    async def sleep_unless_paused(self, seconds: float) -> None:
        """Sleep ``seconds`` of mission time, or less when the run is paused meanwhile (one
        timer: a long dwell costs one wake-up, not one per slice)."""
        if self.paused or seconds <= 0:
            return
        await self._pause_wake.sleep(seconds / self.clock.scale)

    async def wait_confirm(self, step: PlanStep, prompt: str) -> None:
        self._confirm.clear()
        self.prompt = prompt
        self.state = RunState.waiting_confirm
        self.steps[step.index] = self.steps[step.index].model_copy(update={"status": StepStatus.waiting})
        self.event(
            "mission",
            "confirm_requested",
            f"waiting for the operator: {prompt}",
            data={"step": step.index, "prompt": prompt},
        )
        if self.opts.progress:
            how = "auto-confirm" if self.opts.auto_confirm else "press Enter here, or confirm on the dashboard"
            self._print(f"[{self._t():7.1f} s] CONFIRM: {prompt}  ({how})")
        try:
            if self.opts.auto_confirm:
                await self.clock.sleep(0.5)
                await self.handle_command(OperatorCommand(command=CommandKind.confirm, operator="auto-confirm"))
            if not self.latch.latched:  # (latched from a thread meanwhile: the event is not set yet)
                await _first(self._confirm.wait(), self.latch.wait_closed())
            if not self._confirm.is_set() or self.latch.latched:
                raise self.latch.refuse(
                    f"step '{step.label}' (confirmed: {self._confirm.is_set()})", self.latch.refusal() or ""
                )
        finally:
            self.prompt = None
            if self.state == RunState.waiting_confirm:
                self.state = RunState.running
        self.steps[step.index] = self.steps[step.index].model_copy(update={"status": StepStatus.running})

    def set_hold_target(
        self,
        target: tuple[float, float, float] | None,
        *,
        tolerance_m: float | None = None,
        max_speed_m_s: float | None = None,
        stable_s: float | None = None,
    ) -> None:
        from tiltx_mission.vehicle import HoldMonitor

        v = self.plan.mission.vehicle
        self.hold_target = target
        self.hold_tolerance_m = tolerance_m or v.hold_tolerance_m
        self._hold_monitor = HoldMonitor(
            tolerance_m=self.hold_tolerance_m,
            max_speed_m_s=max_speed_m_s or v.hold_max_speed_m_s,
            duration_s=stable_s if stable_s is not None else v.hold_stable_s,
        )
        self._stable = False

    def hold_stable(self) -> bool:
        """Is the vehicle holding stable at the hold target now? (Judged on the latest vehicle
        state, as the safety loop does; the executor asks when the state changed.)"""
        self._update_hold(self.clock.now(), self.vehicle_state())
        return self._stable

    def require_arming_allowed(self) -> None:
        if not self.opts.simulated_vehicle and not self.opts.confirm_real_hardware:
            raise UserError("refusing to arm a real vehicle without --confirm-real-hardware")

    def log_sample(self, sample: Any) -> None:
        if self.log is not None:
            self.log.write("/bench/samples", sample, t_s=sample.t_end_s)
        self.event(
            "mission",
            "sample_held",
            f"sample {sample.point_id} (slice {sample.slice}, repeat {sample.repeat}) held {sample.t_end_s - sample.t_start_s:.1f} s",
            level=EventLevel.debug,
        )

    @property
    def state_gap_limit_s(self) -> float:
        """The longest gap between state records (wall s) this run allows without a loop-stall
        decision: the watchdog's limit plus the publisher's fallback and one period (the run's
        metadata carries it for ``log audit``)."""
        return self.plan.mission.failsafe.loop_stall_timeout_s + PUBLISH_FALLBACK_S + self._publish_period_wall

    # ================================================================== setup
    async def _setup(self, stack: contextlib.AsyncExitStack) -> None:
        """Bring the run's parts up (:func:`tiltx_mission.supervisor.bringup.bring_up`)."""
        from tiltx_mission.supervisor.bringup import bring_up

        await bring_up(self, stack)

    def _on_link_event(self, ev: Event) -> None:
        self.events.append(ev)
        if self.log is not None:
            self.log.write("/mission/events", ev, t_s=ev.t_s)
        if self.opts.progress and ev.level in (EventLevel.warning, EventLevel.error, EventLevel.critical):
            self._print(f"[{self._t():7.1f} s] {ev.level.value.upper()}: {ev.message}")

    def _install_signal_handlers(self, stack: contextlib.ExitStack | contextlib.AsyncExitStack) -> None:
        loop = asyncio.get_running_loop()

        def on_signal(name: str) -> None:
            if self.latch.latched:  # Ctrl-C during the failsafe: it goes on (logged as a refused abort)
                self._print(f"{name}: the failsafe is under way and goes on to its end (retract, then the vehicle)")
            else:
                self._print(f"{name}: operator abort")
            task = asyncio.ensure_future(self.handle_command(OperatorCommand(command=CommandKind.abort, operator=name)))
            self._bg.add(task)
            task.add_done_callback(self._bg.discard)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, on_signal, sig.name)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
                continue
            stack.callback(loop.remove_signal_handler, sig)

    # ================================================================== tasks
    async def _guard(self, fn: Callable[[], Awaitable[None]]) -> None:
        """Run a supervisor task until the run is finished; its failure ends the run safely."""
        try:
            await fn()
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            self.event("supervisor", "task_failed", f"{fn.__name__} failed: {exc!r}", level=EventLevel.critical)
            if not self.failsafe_active and self.outcome is None:
                await self._own_failsafe("internal_error", f"{fn.__name__} failed: {exc!r}", ExitCode.INTERNAL_ERROR)
            self._finished.set()

    async def _run_executor(self) -> None:
        from tiltx_mission.manipulator import MoveLockedOut
        from tiltx_mission.supervisor.executor import Executor, StepFailed

        error: Exception | None = None
        try:
            await Executor(self).run()
        except (FailsafeLatched, MoveLockedOut) as exc:
            if self.latch.latched:
                if isinstance(exc, MoveLockedOut):
                    self.latch.refuse("arm move", str(exc))
                return  # the failsafe has the run (its refusal is in the log)
            error = exc
        except StepFailed as exc:
            self.event("mission", "step_failed", str(exc), level=EventLevel.error)
            if not self.failsafe_active:
                # a failed step in flight leaves the vehicle wherever it is: make it safe
                await self._own_failsafe("step_failed", str(exc), ExitCode.STEP_FAILED)
            return
        except asyncio.CancelledError:
            if self.failsafe_active:
                return
            raise
        except UserError as exc:
            self.event("mission", "step_refused", str(exc), level=EventLevel.error)
            self.outcome, self.outcome_reason = ExitCode.SETUP_ERROR, str(exc)
            self._finished.set()
            return
        except Exception as exc:
            if self.failsafe_active:
                return
            error = exc
        if error is not None:
            # A hardware fault (servo, tracking) is what the safety rules name and handle: give the
            # monitor a moment to decide before the supervisor falls back on its own failsafe.
            self.event("mission", "step_error", f"{type(error).__name__}: {error}", level=EventLevel.error)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._failsafe_started.wait(), 1.0)
            if not self.failsafe_active:
                await self._own_failsafe("step_error", f"{type(error).__name__}: {error}", ExitCode.STEP_FAILED)
            return
        if not self.failsafe_active and not self.latch.latched:
            self.outcome = ExitCode.COMPLETED
            self._finished.set()

    def _safety_inputs(self, now: float) -> Any:
        from tiltx_mission.supervisor.safety import SafetyInputs, vision_inputs

        vs = self.vehicle_state()
        ms: ManipulatorState = self.controller.state()
        self._update_hold(now, vs)
        m = self.plan.mission
        # Liveness (the vehicle link's heartbeat age, the age of the manipulator state) is judged on
        # the wall clock whatever the time scale: the wall-clock age is passed as if it were mission
        # seconds, so link_loss_timeout_s and servo_missing_timeout_s are wall seconds. A loaded
        # machine running a simulation 10x faster must not look like a dead link.
        age = vs.heartbeat_age_s
        ms_age_wall = max(0.0, now - ms.t_s) / self.clock.scale
        vision_lost, vision_reason = vision_inputs(self.vehicle.vision_status())
        piloted = self.pilot is not None
        return SafetyInputs(
            now_s=now,
            vehicle=vs,
            vehicle_rx_s=None if age is None else now - age,
            link_ok=bool(vs.connected),
            manipulator=ms,
            manipulator_rx_s=now - ms_age_wall,
            expected_modes=None,  # the vehicle layer reports modes it did not command itself
            # piloted flight: the pilot's mode changes are expected; the allowed modes are judged
            mode_changed_externally=self.vehicle.takeover_flag and not piloted,
            px4_failsafe=self.vehicle.px4_failsafe_flag,
            vision_tracking_lost=vision_lost,
            vision_reason=vision_reason,
            allowed_modes=self.pilot.allowed_modes_now() if self.pilot is not None else None,
            manipulating=bool(vs.in_air and not ms.stowed),
            hold_target_ned_m=self.hold_target,
            loop_stalled=self.watchdog.stalled if self.watchdog is not None else False,
            operator_abort=self.abort_requested,
            on_bench=not m.flies,
        )

    async def _safety_loop(self) -> None:
        """Evaluate the rules every ``SAFETY_PERIOD_S`` and when poked; handle each decision.
        When the state record is due, it is published from the same snapshot the rules judged
        (one vehicle and one manipulator state, one wake-up, for both): the loop wakes for
        whichever comes first. While a decision is being handled (a failsafe takes seconds) the
        publisher loop publishes instead."""
        while not self._finished.is_set():
            if self._thread_decisions:  # the loop watchdog's, decided while the loop was blocked
                await self._handle_decisions(self._thread_decisions, logged=True)
            inputs = self._safety_inputs(self.clock.now())
            decisions = collections.deque(self.monitor.evaluate(inputs))
            if time.monotonic() >= self._publish_due - 0.01 * self._publish_period_wall:
                self._publish_state(inputs.vehicle, inputs.manipulator)
            if decisions:
                await self._handle_decisions(decisions)
            if self.failsafe_active and self._failsafe_done():
                self._finished.set()
                return
            sleep_s = safety_sleep_wall_s(
                self._publish_due - time.monotonic(), self.monitor.next_due_s(), self.clock.now(), self.clock.scale
            )
            wake_at = time.monotonic() + sleep_s
            await self._safety_wake.sleep(sleep_s)
            if time.monotonic() - wake_at > SAFETY_LATE_S:
                # The loop was blocked (below the loop-stall limit, which the watchdog thread
                # judges): what came in meanwhile — the servo batch that ended, vehicle events — is
                # taken first, so the rules do not read the loop's own block as a silent
                # manipulator or vehicle (the order of the callbacks queued meanwhile decided it).
                await asyncio.sleep(0.005)

    async def _handle_decisions(self, queue: collections.deque[SafetyDecision], logged: bool = False) -> None:
        """Handle the decisions in ``queue`` in order; meanwhile the publisher loop publishes."""
        self._safety_publishes = False
        try:
            while queue:
                await self._handle_decision(queue.popleft(), logged=logged)
        finally:
            self._safety_publishes = True

    def poke_safety(self) -> None:
        """Evaluate the safety rules now rather than at the next period (from the loop's thread;
        other threads: :meth:`poke_safety_threadsafe`)."""
        self._safety_wake.wake()

    def poke_safety_threadsafe(self) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self.poke_safety)

    async def _own_failsafe(self, rule: str, reason: str, outcome: ExitCode) -> None:
        """A failsafe the supervisor decides itself (a failed step, a dead task): retract (unless
        the arm is stowed, as the safety monitor decides), hold; in piloted flight the retract
        alone (a stowed arm's retract ends at once, and the pilot is told to land)."""
        stowed = self.controller is not None and self.controller.is_stowed
        if self.pilot is not None:
            actions = [SafetyAction.retract_arm]
        else:
            actions = [SafetyAction.hold] if stowed else [SafetyAction.retract_arm, SafetyAction.hold]
        d = SafetyDecision(
            t_s=self.clock.now(),
            rule=rule,
            reason=reason,
            actions=actions,
            severity=EventLevel.error,
        )
        await self._handle_decision(d, outcome=outcome)

    async def _handle_decision(self, d: SafetyDecision, logged: bool = False, outcome: ExitCode | None = None) -> None:
        """Log ``d``, close the latch on it (the first decision) and carry it out.

        From the decision to the failsafe's first action (the retract's start) nothing gives the
        GIL away: the decision, its event and the latch's are written to the log's buffer
        unflushed and their console lines held back; the first action's own record flushes them
        all and prints the lines (a file write or a print lets the other threads run, and the
        retract must start within a servo tick: ``log audit``'s ``retract_latency``)."""
        self.decisions.append(d)
        if outcome is None:
            outcome = ExitCode.ABORTED if d.rule == "operator_abort" else ExitCode.FAILSAFE
        self._defer_flush = True
        try:
            if not logged and self.log is not None:
                self.log.write("/safety/decisions", d, t_s=d.t_s, flush=False)
            self._emit(SafetyMsg(decision=d))
            self.event(
                "safety",
                f"rule_{d.rule}",
                f"failsafe '{d.rule}': {d.reason} -> {', '.join(a.value for a in d.actions) or 'no action'}",
                level=d.severity,
                data={"rule": d.rule, "actions": [a.value for a in d.actions]},
            )
            if self.latch.close(d):
                self.failsafe_outcome = outcome
        finally:
            self._defer_flush = False
        try:
            assert self.failsafe is not None
            await self.failsafe.carry_out(d)
        finally:
            self._flush_deferred()

    def _update_hold(self, now: float, vs: VehicleState) -> None:
        if self._hold_monitor is None or self.hold_target is None:
            self._stable = False
            return
        self._stable = bool(self._hold_monitor.update(now, vs.position_ned_m, vs.velocity_ned_m_s, self.hold_target))

    async def _publish_loop(self) -> None:
        """Beats the loop watchdog (a task that never blocks on anything but its sleep) and
        publishes the state record when the safety loop has not: while that one handles a
        decision, or is late. While the safety loop publishes, this one wakes only when the record
        is ``PUBLISH_FALLBACK_S`` overdue (each safety-loop record pushes that back)."""
        period = self._publish_period_wall
        while not self._finished.is_set():
            if self.watchdog is not None:
                self.watchdog.beat()
            if time.monotonic() - self._published_wall >= period:
                self._publish_state()
            grace = PUBLISH_FALLBACK_S if self._safety_publishes else 0.0
            delay = max(PUBLISH_MIN_WALL_S, self._published_wall + period + grace - time.monotonic())
            wake_at = time.monotonic() + delay
            await asyncio.sleep(delay)
            # (checked before the loop condition: a block at the run's very end counts too)
            self._note_loop_block(time.monotonic() - wake_at)

    def _note_loop_block(self, late_s: float) -> None:
        """A block of the event loop shorter than the watchdog's limit: no failsafe, but the log
        says why the state records stopped (`log audit` excuses a gap with a loop_stall* event)."""
        if late_s <= LOOP_BLOCK_LOG_S or self.rule_active("loop_stall"):
            return
        self.event(
            "supervisor",
            "loop_stall_below_limit",
            f"supervisor event loop blocked for {late_s:.2f} s (below the "
            f"{self.plan.mission.failsafe.loop_stall_timeout_s:g} s failsafe limit)",
            level=EventLevel.warning,
            data={"blocked_s": round(late_s, 3)},
        )

    async def _vehicle_event_loop(self) -> None:
        """Vehicle events into the run's events, log and link; cancelled when the run is finished
        (what is queued by then is still taken)."""
        queue = self.vehicle.events
        try:
            while True:
                self._vehicle_event(await queue.get())
        finally:
            while not queue.empty():
                self._vehicle_event(queue.get_nowait())

    def _vehicle_event(self, ev: Any) -> None:
        self.poke_safety()  # link lost, a mode change nobody here commanded, ...
        ev = ev.model_copy(update={"t_s": self.clock.now()})
        self.events.append(ev)
        self.log.write("/mission/events", ev, t_s=ev.t_s)
        self._emit(EventMsg(event=ev))
        if self.opts.progress and ev.level in (EventLevel.warning, EventLevel.error, EventLevel.critical):
            self._print(f"[{self._t():7.1f} s] {ev.level.value.upper()}: {ev.message}")

    async def _cancel_when_finished(self, *tasks: asyncio.Task[None]) -> None:
        await self._finished.wait()
        for t in tasks:
            t.cancel()

    async def _stdin_loop(self) -> None:
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader()
        transport, _ = await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        try:
            while not self._finished.is_set():
                try:
                    line = await asyncio.wait_for(reader.readline(), 0.5)
                except TimeoutError:
                    continue
                if not line:
                    return
                text = line.decode(errors="replace").strip().lower()
                cmd = {"": "confirm", "c": "confirm", "p": "pause", "r": "resume", "a": "abort", "abort": "abort"}.get(
                    text
                )
                if cmd is None:
                    self._print("keys: Enter/c = confirm, p = pause, r = resume, a = abort")
                    continue
                if cmd == "confirm" and self.prompt is None:
                    continue
                reply = await self.handle_command(OperatorCommand(command=CommandKind(cmd), operator="terminal"))
                if not reply.accepted:
                    self._print(f"{cmd}: {reply.reason}")
        finally:
            transport.close()

    def _on_loop_stall(self, stalled_for_s: float) -> None:
        """Called by the watchdog thread while the event loop is blocked. The rule is latched and
        its decision logged from this thread at once (the log writer is thread-safe); the
        decision is carried out as soon as the loop runs again, and meanwhile the servos' own bus
        watchdog stops them when the streaming stops."""
        vs = self.vehicle.state if self.vehicle is not None else None
        flying = bool(vs is not None and vs.in_air and self.plan.mission.flies)
        d = self.monitor.note_loop_stall(self.clock.now(), stalled_for_s, flying)
        if d is None:
            return
        if self.log is not None:
            self.log.write("/safety/decisions", d, t_s=d.t_s)
        # nothing of the mission may act when the loop runs again, before the safety loop has
        # carried the decision out (the executor may be scheduled first)
        self.latch.close_from_thread(d)
        if self.controller is not None:
            self.controller.lockout(f"a failsafe is in progress ({d.rule})")
        self._thread_decisions.append(d)
        self.poke_safety_threadsafe()  # carried out as soon as the loop runs again

    # ================================================================== failsafe
    def _on_latch(self, decision: SafetyDecision) -> None:
        """The latch closed (synchronously, before anything awaits): no arm move but the
        failsafe's from now on, no prompt, no pause; the executor is cancelled (it would be
        refused anyway)."""
        self.failsafe_active = True
        self._failsafe_started.set()
        self.state = RunState.failsafe
        self.outcome_reason = f"{decision.rule}: {decision.reason}"
        if self.controller is not None:
            self.controller.lockout(f"a failsafe is in progress ({decision.rule})")
        self._set_paused(False)
        self.prompt = None
        if self.pilot is not None:  # the pilot has the vehicle: tell them, loud, to land
            stowed = bool(self.controller is not None and self.controller.is_stowed)
            msg = self.pilot.failsafe(decision, arm_stowed=stowed)
            self.event("safety", "pilot_land_now", msg, level=EventLevel.critical, data={"rule": decision.rule})
        ex = self._exec_task
        if ex is not None and not ex.done() and ex is not asyncio.current_task():
            ex.cancel()

    def _failsafe_done(self) -> bool:
        return self.failsafe is not None and self.failsafe.done()

    # ================================================================== publishing
    def progress(self) -> MissionProgress:
        now = self.clock.now()
        dist = None
        vs = self.vehicle.state if self.vehicle is not None else None
        if vs is not None and vs.position_ned_m is not None and self.hold_target is not None:
            dist = float(np.linalg.norm(np.asarray(vs.position_ned_m) - np.asarray(self.hold_target)))
        return MissionProgress(
            t_s=now,
            mission=self.plan.mission.mission,
            state=self.state,
            steps=list(self.steps),
            current=self.current_step,
            elapsed_s=now - self.t_start,
            estimate_total_s=round(self.plan.estimate_s, 1),
            prompt=self.prompt,
            hold_target_ned_m=self.hold_target,
            hold_distance_m=dist,
            wall=self.wall,
        )

    def _publish_state(self, vs: VehicleState | None = None, ms: ManipulatorState | None = None) -> None:
        """The state record (log and link): of ``vs`` and ``ms`` when given (the safety loop's
        snapshot), else of the states now."""
        if self.vehicle is None or self.controller is None:
            return
        self._published_wall = wall = time.monotonic()
        # the next record is due one period after this one was: on a grid, so that a late wake-up
        # (a loaded machine) does not lower the rate (10 Hz at --time-scale 1, the live Foxglove
        # view's rate too); a record later than a whole period skips the missed slots (no burst)
        self._publish_due = max(self._publish_due + self._publish_period_wall, wall - 0.5 * self._publish_period_wall)
        now = self.clock.now()
        vs = vs if vs is not None else self.vehicle.state
        ms = ms if ms is not None else self.controller.state()
        vision = self.vehicle.vision_status()
        if vision is not None:  # the mocap bridge's rate, latency, tracking (issue #24)
            from tiltx_mission.vehicle.vision import describe

            vs = vs.model_copy(update={"vision": describe(vision)})
        if ms.tip_position_u_m is not None and vs.position_ned_m is not None and vs.yaw_rad is not None:
            from tiltx_mission.mission.approach import u_to_ned

            tip = u_to_ned(np.asarray(ms.tip_position_u_m), np.asarray(vs.position_ned_m), vs.yaw_rad)
            ms = ms.model_copy(update={"tip_position_ned_m": (float(tip[0]), float(tip[1]), float(tip[2]))})
        self._publish_count += 1
        prog = None
        if self._progress_dirty or self._publish_count % PROGRESS_EVERY == 0 or self.outcome is not None:
            prog = self.progress()
            self._progress_dirty = False
        guidance = self._guidance(now, vs)
        live = self.foxglove if self.foxglove is not None and self.foxglove.due() else None
        scene, to_log = self._scene_record(vs, ms, live)
        records: dict[str, bytes] = {}  # the log's JSON of each record, for the live feed
        if self.log is not None:  # one flush for the group, after its last record
            if scene is not None and to_log:
                self.log.write_foxglove_encoded(scene.t_ns, scene.frames, scene.scene)  # docs/flightlog.md
            self.log.write("/vehicle/state", vs, t_s=now, flush=False)
            records["/vehicle/state"] = self.log.last_data
            self.log.write("/manipulator/state", ms, t_s=now, flush=False)
            records["/manipulator/state"] = self.log.last_data
            servos = ServoStates(t_s=now, servos=ms.servos)
            self.log.write("/servo/states", servos, t_s=now, flush=prog is None and guidance is None)
            records["/servo/states"] = self.log.last_data
            if guidance is not None:
                self.log.write("/pilot/guidance", guidance, t_s=now, flush=prog is None)
            if prog is not None:
                self.log.write("/mission/progress", prog, t_s=now)
                records["/mission/progress"] = self.log.last_data
        if live is not None:
            live.state(vs, ms, prog, scene if scene is not None and live.wants_scene() else None, encoded=records)
        self._emit(StateMsg(vehicle=vs, manipulator=ms, mission=prog, guidance=guidance))

    def _guidance(self, now: float, vs: VehicleState) -> PilotGuidance | None:
        """Piloted flight: the guidance to the pilot now (supervisor/piloted.py)."""
        if self.pilot is None:
            return None
        mon = self._hold_monitor
        self.latest_guidance = self.pilot.guidance(
            now,
            vs,
            self.hold_target,
            self.hold_tolerance_m,
            mon.held_for_s(now) if mon is not None else 0.0,
            mon.duration_s if mon is not None else 0.0,
        )
        return self.latest_guidance

    def _scene_record(self, vs: VehicleState, ms: ManipulatorState, live: Any) -> tuple[Any, bool]:
        """The 3-D scene of this state record, encoded once for the flight log (when its interval
        has passed: ``FlightLogWriter.foxglove_due``) and the live feed (when a client watches the
        scene); a scene made for the live feed goes to the log too when it carries the vehicle and
        the target (once a second), so that the log keeps those whatever the live rate. Returns
        (the scene or None, whether the log takes it)."""
        log_due = self.log is not None and self.log.foxglove_due()
        if not (log_due or (live is not None and live.wants_scene())):
            return None, False
        if self._scene is None:
            from tiltx_mission.flightlog.foxglove import SceneEncoder

            self._scene = SceneEncoder(self.plan.profile)
        keyframe = live is not None and live.new_scene_subscriber()
        scene = self._scene.encode(vs, ms, self.wall, keyframe=keyframe)
        return scene, scene is not None and self.log is not None and (log_due or scene.keyframe)

    def _emit(self, msg: Any) -> None:
        if self.link is not None:
            self.link.publish(msg)
        if self.foxglove is not None and isinstance(msg, EventMsg | SafetyMsg):
            if self._defer_flush:  # a decision is being written: the failsafe's first action comes first
                self._live_deferred.append(msg)
            else:
                self._live_record(msg)

    def _live_record(self, msg: EventMsg | SafetyMsg) -> None:
        if isinstance(msg, EventMsg):
            self.foxglove.record("/mission/events", msg.event)
        else:
            self.foxglove.record("/safety/decisions", msg.decision)

    # ================================================================== misc
    def _t(self) -> float:
        return self.clock.now() - self.t_start

    def _print(self, text: str, err: bool = False) -> None:
        if not (self.opts.progress or err):
            return
        if self._defer_flush:  # a decision is being written: its lines follow its first action
            self._deferred_prints.append((text, err))
            return
        if self._deferred_prints:
            self._flush_deferred()
        print(text, file=sys.stderr if err else sys.stdout, flush=True)

    def _flush_deferred(self) -> None:
        """Print the lines held back while a decision was written, and flush the log."""
        lines, self._deferred_prints = self._deferred_prints, []
        for text, err in lines:
            print(text, file=sys.stderr if err else sys.stdout, flush=True)
        if self.log is not None and not self.log.closed:
            self.log.flush()
        live, self._live_deferred = self._live_deferred, []
        for msg in live:
            self._live_record(msg)


async def _first(*aws: Awaitable[Any]) -> None:
    """Wait until the first of ``aws`` is done; cancel the others."""
    tasks = [asyncio.ensure_future(a) for a in aws]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
