"""The failsafe latch holds at every await point of every step kind, with or without the
executor's cancellation arriving.

The executor runs a real plan inside a real :class:`Supervisor` (its latch, its ``_on_latch``, its
``wait_confirm`` and operator commands, the real :class:`GatedVehicle`); only what lies below the
supervisor's handles is a stand-in that answers at once — a vehicle link and a controller — so the
schedule is deterministic: every await of the executor is a numbered *point*. For each point k
the test runs the plan again and decides the failsafe at point k, just before that await returns
(the worst case: the awaited thing completes in the same loop iteration as the decision). It then
checks, from what reached the stand-ins and from the run's events, that after the decision no step
started, no arm move started, no vehicle command went out, and the executor ended — once with the
supervisor's cancellation of the executor, once with that cancellation lost.

The controller stand-in refuses moves after ``lockout`` as the real controller does; that the
real controller does so is tested in tests/manipulator (test_controller.py, lockout).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from tiltx_mission.manipulator import MoveLockedOut
from tiltx_mission.messages import (
    ArmConfig,
    CommandKind,
    EventLevel,
    ManipulatorState,
    MoveStatus,
    OperatorCommand,
    SafetyAction,
    SafetyDecision,
    ServoState,
    VehicleState,
)
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.supervisor.failsafe import FailsafeLatched, GatedVehicle
from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

ROOT = Path(__file__).resolve().parents[2]

ALL_FLIGHT_KINDS = """
mission: every_flight_step
flies: true
vehicle:
  takeoff_altitude_m: 2.0
  hold_tolerance_m: 0.3
  hold_stable_s: 0.2
targets:
  conduit:
    point_ned_m: [4.0, 0.0, -2.0]
    direction_ned: [1, 0, 0]
    standoff_mm: 20
    depth_mm: 45
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: goto
    north_m: 1
    east_m: 0
    down_m: -2
  - do: approach
    target: conduit
  - do: hold
  - do: confirm
    prompt: deploy?
  - do: tilt
    tilt_deg: 90
  - do: extend
    extension_mm: 20
  - do: insert
    distance_mm: 45
  - do: dwell
    duration_s: 0.3
  - do: retract
  - do: bend
    kappa_per_m: 2
    phi_deg: 30
  - do: tip_target
    point_u_mm: [262.46, 19.73, -322.30]
  - do: stow
  - do: return_to_launch
"""

LAND = """
mission: land_at_the_end
flies: true
vehicle:
  takeoff_altitude_m: 2.0
  hold_stable_s: 0.2
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: land
"""


class FakeClock:
    """Mission time that advances only when something sleeps or waits for telemetry."""

    scale = 1.0

    def __init__(self, points: Points) -> None:
        self.t = 0.0
        self.points = points

    def now(self) -> float:
        return self.t

    def to_wall(self, s: float) -> float:
        return s  # asyncio.timeout of a step: real seconds (the stand-ins answer at once)

    async def sleep(self, s: float) -> None:
        self.t += s
        await self.points.hit("clock.sleep")


class Points:
    """Numbered await points; at point ``trigger`` the failsafe is decided."""

    def __init__(self, trigger: int | None) -> None:
        self.trigger = trigger
        self.n = 0
        self.names: list[str] = []
        self.decide: Any = None
        self.decided_at: int | None = None

    async def hit(self, name: str) -> None:
        self.n += 1
        self.names.append(name)
        if self.n == self.trigger and self.decide is not None:
            self.decided_at = self.n
            self.decide()
        await asyncio.sleep(0)


class FakeLink:
    """The vehicle link below the GatedVehicle: answers at once, records every command."""

    def __init__(self, points: Points, clock: FakeClock) -> None:
        self.points = points
        self.clock = clock
        self.events: asyncio.Queue[Any] = asyncio.Queue()
        self.commands: list[tuple[int, str]] = []  # (point count when it came, name)
        self.listeners = []
        self._st = {"armed": False, "in_air": False, "pos": (0.0, 0.0, 0.0), "yaw": 0.0}

    listeners: list[Any]

    def add_listener(self, cb: Any) -> Any:
        self.listeners.append(cb)
        return lambda: None

    @property
    def state(self) -> VehicleState:
        s = self._st
        return VehicleState(
            t_s=self.clock.now(),
            connected=True,
            heartbeat_age_s=0.1,
            armed=bool(s["armed"]),
            in_air=bool(s["in_air"]),
            position_ned_m=s["pos"],
            velocity_ned_m_s=(0.0, 0.0, 0.0),
            yaw_rad=float(s["yaw"]),  # type: ignore[arg-type]
            battery_remaining=0.9,
            home_set=True,
        )

    async def wait_update(self, timeout_s: float) -> bool:
        self.clock.t += timeout_s
        await self.points.hit("vehicle.wait_update")
        return True

    async def wait_ready(self, min_battery: float = 0.3, timeout_s: float = 30.0, **_kw: Any) -> VehicleState:
        await self.points.hit("vehicle.wait_ready")
        return self.state

    async def check_positioning(self, positioning: str, timeout_s: float = 8.0, **_kw: Any) -> list[Any]:
        return []

    def vision_status(self) -> None:
        return None

    async def _cmd(self, name: str) -> None:
        self.commands.append((self.points.n, name))
        await self.points.hit(f"vehicle.{name}")

    async def arm(self) -> None:
        await self._cmd("arm")
        self._st["armed"] = True

    async def set_takeoff_altitude(self, alt: float) -> None:
        await self._cmd("set_takeoff_altitude")

    async def takeoff(self, alt: float) -> None:
        await self._cmd("takeoff")
        self._st.update(in_air=True, pos=(0.0, 0.0, -alt))

    async def goto_ned(self, n: float, e: float, d: float, yaw: float) -> None:
        await self._cmd("goto_ned")
        self._st.update(pos=(n, e, d), yaw=yaw)

    async def hold(self) -> None:
        await self._cmd("hold")

    async def land(self) -> None:
        await self._cmd("land")
        self._st.update(in_air=False, armed=False, pos=(*self._st["pos"][:2], 0.0))  # type: ignore[index]

    async def return_to_launch(self) -> None:
        await self._cmd("return_to_launch")
        self._st.update(in_air=False, armed=False, pos=(0.0, 0.0, 0.0))

    async def motor_test(self, throttle: float, duration_s: float) -> None:
        await self._cmd("motor_test")

    async def close(self) -> None:
        pass


class FakeController:
    """The controller's interface as the executor uses it; refuses moves after ``lockout``."""

    def __init__(self, points: Points, clock: FakeClock) -> None:
        self.points = points
        self.clock = clock
        self.moves: list[tuple[int, str]] = []
        self.locked: str | None = None
        self.is_stowed = True
        self.insertions = 0
        self.insert_directions: list[Any] = []
        self.last_insertion_model: tuple[str | None, str | None] = (None, None)

    def lockout(self, reason: str) -> None:
        self.locked = reason

    def pause(self) -> bool:
        return False

    def resume(self) -> bool:
        return False

    async def wait_ticks(self, n: int = 1) -> None:
        await self.points.hit("controller.wait_ticks")

    def state(self) -> ManipulatorState:
        servos = [ServoState(role=r, id=i + 1) for i, r in enumerate(("tendon1", "tendon2", "tendon3", "tilt", "tele"))]
        return ManipulatorState(t_s=self.clock.now(), status=MoveStatus.idle, servos=servos, stowed=self.is_stowed)

    async def _move(self, name: str) -> ArmConfig:
        if self.locked is not None:
            raise MoveLockedOut(f"cannot start '{name}': {self.locked}")
        self.moves.append((self.points.n, name))
        await self.points.hit(f"controller.{name}")
        self.is_stowed = name == "stow"
        return ArmConfig(tilt_rad=0.0, extension_m=0.0, kappa_per_m=0.0, phi_rad=0.0)

    async def move_to(self, goal: Any, speed_factor: float = 1.0) -> ArmConfig:
        return await self._move("move_to")

    async def insert(self, distance_m: float, direction_u: Any = None, planned: Any = None) -> ArmConfig:
        self.insertions += 1
        self.insert_directions.append(direction_u)
        return await self._move("insert")

    async def retract(self) -> ArmConfig:
        self.insertions = 0
        return await self._move("retract")


def _plan(tmp_path: Path, text: str | None, path: Path | None = None) -> Any:
    if path is None:
        path = tmp_path / "m.yaml"
        assert text is not None
        path.write_text(text)
    return load_mission(path)


async def _run(plan: Any, trigger: int | None, *, cancel: bool | str) -> dict[str, Any]:
    """Run ``plan``'s executor, deciding the failsafe at await point ``trigger``."""
    points = Points(trigger)
    sup = Supervisor(plan, RunOptions(progress=False, link=False, auto_confirm=True))
    clock = FakeClock(points)
    sup.clock = clock  # type: ignore[assignment]
    link = FakeLink(points, clock)
    sup.controller = FakeController(points, clock)
    sup.vehicle = GatedVehicle(link, sup.latch, sup.event)

    async def sleep_unless_paused(seconds: float) -> None:
        clock.t += seconds
        await points.hit("sup.sleep_unless_paused")

    sup.sleep_unless_paused = sleep_unless_paused  # type: ignore[method-assign]
    decision = SafetyDecision(
        t_s=0.0,
        rule="operator_abort",
        reason="test decision",
        actions=[SafetyAction.retract_arm, SafetyAction.hold],
        severity=EventLevel.critical,
    )
    after: dict[str, Any] = {}

    def decide() -> None:
        after["events"] = len(sup.events)
        if cancel == "stall":
            # the loop watchdog's decision, taken in its thread while the loop is blocked: the
            # safety loop carries it out later (here: never); the latch must hold meanwhile
            from tiltx_mission.supervisor.safety import SafetyMonitor

            m = plan.mission
            sup.monitor = SafetyMonitor(
                m.failsafe,
                hold_tolerance_m=m.vehicle.hold_tolerance_m,
                min_battery_percent=m.vehicle.min_battery_percent,
            )
            sup._exec_task = None
            sup._on_loop_stall(10.0)
            assert sup._thread_decisions and not sup.latch.decision
        elif cancel:
            # decided by another task (the safety loop), before this await returns: the
            # supervisor's _on_latch cancels the executor
            asyncio.get_running_loop().call_soon(sup.latch.close, decision)
        else:
            sup._exec_task = None  # the cancellation is lost: the latch alone must hold
            sup.latch.close(decision)

    points.decide = decide
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await asyncio.wait_for(task, 10.0)
    return {"sup": sup, "points": points, "link": link, "after": after}


def _check_nothing_after(r: dict[str, Any], trigger: int) -> None:
    sup: Supervisor = r["sup"]
    points: Points = r["points"]
    assert points.decided_at == trigger
    late_cmds = [c for c in r["link"].commands if c[0] >= trigger]
    late_moves = [m for m in sup.controller.moves if m[0] >= trigger]
    assert not late_cmds, f"vehicle commands after the decision at point {trigger} ({points.names[trigger - 1]})"
    assert not late_moves, f"arm moves after the decision at point {trigger} ({points.names[trigger - 1]})"
    later = sup.events[r["after"]["events"] :]
    started = [e for e in later if e.kind in ("step_started", "manipulator_move_started", "vehicle_command")]
    assert not started, f"after the decision at point {trigger} ({points.names[trigger - 1]}): {started}"
    assert sup.outcome is None  # the executor did not call the run completed


MISSIONS = {
    "every_flight_step": (ALL_FLIGHT_KINDS, None),
    "land": (LAND, None),
    "bench_throttle": (None, ROOT / "tests/supervisor/missions/bench_throttle.yaml"),
}


@pytest.mark.parametrize(
    "cancel", [True, False, "stall"], ids=["cancelled", "cancellation_lost", "decided_in_the_watchdog_thread"]
)
@pytest.mark.parametrize("mission", list(MISSIONS))
async def test_failsafe_at_every_await_point(tmp_path: Path, mission: str, cancel: bool | str) -> None:
    text, path = MISSIONS[mission]
    plan = _plan(tmp_path, text, path)
    base = await _run(plan, None, cancel=cancel)
    n = base["points"].n
    assert base["sup"].outcome is not None and base["sup"].outcome.name == "COMPLETED"
    assert n > len(plan.steps)  # the run is not trivially short
    for k in range(1, n + 1):
        _check_nothing_after(await _run(plan, k, cancel=cancel), k)


def test_the_flight_mission_covers_every_flight_step_kind(tmp_path: Path) -> None:
    plan = _plan(tmp_path, ALL_FLIGHT_KINDS)
    bench = {"sample_grid", "throttle"}
    flight = {
        "preflight", "arm", "takeoff", "goto", "approach", "hold", "tilt", "extend", "bend",
        "tip_target", "insert", "retract", "stow", "dwell", "confirm", "return_to_launch",
    }  # fmt: skip
    assert {s.kind for s in plan.steps} == flight
    bench_plan = load_mission(ROOT / "tests/supervisor/missions/bench_throttle.yaml")
    assert bench <= {s.kind for s in bench_plan.steps}


async def test_operator_confirm_and_resume_refused_after_the_latch(tmp_path: Path) -> None:
    plan = _plan(tmp_path, LAND)
    sup = Supervisor(plan, RunOptions(progress=False, link=False))
    sup.latch.close(
        SafetyDecision(t_s=0.0, rule="battery_low", reason="battery 20 %", actions=[], severity=EventLevel.critical)
    )
    for kind in (CommandKind.confirm, CommandKind.resume, CommandKind.pause, CommandKind.abort):
        reply = await sup.handle_command(OperatorCommand(command=kind, operator="op"))
        assert not reply.accepted, kind
    reply = await sup.handle_command(OperatorCommand(command=CommandKind.confirm, operator="op"))
    assert "failsafe" in reply.reason and "battery_low" in reply.reason
    pause = await sup.handle_command(OperatorCommand(command=CommandKind.pause, operator="op"))
    assert "the failsafe does not pause" in pause.reason
    abort = await sup.handle_command(OperatorCommand(command=CommandKind.abort, operator="op"))
    assert "the failsafe goes on" in abort.reason


async def test_gated_vehicle_mission_refused_failsafe_passes_pilot_blocks_all() -> None:
    points = Points(None)
    clock = FakeClock(points)
    link = FakeLink(points, clock)
    events: list[Any] = []

    def event(source: str, kind: str, message: str, **kw: Any) -> Any:
        events.append((kind, kw.get("data")))

    from tiltx_mission.supervisor.failsafe import FailsafeLatch

    latch = FailsafeLatch(event)  # type: ignore[arg-type]
    mission = GatedVehicle(link, latch, event)  # type: ignore[arg-type]
    failsafe = mission.for_failsafe()
    await mission.hold()
    latch.close(SafetyDecision(t_s=0.0, rule="drift", reason="r", actions=[], severity=EventLevel.error))
    with pytest.raises(FailsafeLatched):
        await mission.goto_ned(1.0, 0.0, -2.0, 0.0)
    await failsafe.return_to_launch()
    latch.note_pilot_takeover()
    with pytest.raises(FailsafeLatched):
        await failsafe.land()
    assert [c[1] for c in link.commands] == ["hold", "return_to_launch"]
    refused = [d for k, d in events if k == "failsafe_refused"]
    assert [d["what"] for d in refused] == ["vehicle command goto_ned", "vehicle command land"]
    assert "pilot" in refused[1]["reason"]
    sent = [d for k, d in events if k == "vehicle_command"]
    assert [d["failsafe"] for d in sent] == [False, True]


async def test_gated_vehicle_gives_out_no_part_of_the_link() -> None:
    """The link's parts (Vehicle.commands, .connection ...) would command around the gate."""
    from tiltx_mission.supervisor.failsafe import VEHICLE_PARTS, FailsafeLatch
    from tiltx_mission.vehicle import Vehicle

    points = Points(None)
    link = FakeLink(points, FakeClock(points))
    for part in VEHICLE_PARTS:
        assert isinstance(getattr(Vehicle, part), property)  # a part the real link has
    gated = GatedVehicle(link, FailsafeLatch(lambda *a, **k: None), lambda *a, **k: None)  # type: ignore[arg-type,return-value]
    for part in VEHICLE_PARTS:
        with pytest.raises(AttributeError, match=f"part '{part}'"):
            getattr(gated, part)
    await gated.for_failsafe().hold()  # the gated methods still pass
    assert [c[1] for c in link.commands] == ["hold"]


# ---------------------------------------------------------------- operator races (defined outcomes)
CONFIRM_ONLY = """
mission: confirm_only
flies: false
manipulate_on_ground: true
steps:
  - do: preflight
  - do: confirm
    prompt: go?
    timeout_s: {timeout}
  - do: stow
"""


def _harness(plan: Any) -> tuple[Supervisor, FakeLink, Points]:
    from tiltx_mission.supervisor.failsafe import FailsafeSequence

    points = Points(None)
    sup = Supervisor(plan, RunOptions(progress=False, link=False))
    clock = FakeClock(points)
    sup.clock = clock  # type: ignore[assignment]
    link = FakeLink(points, clock)
    sup.controller = FakeController(points, clock)
    sup.vehicle = GatedVehicle(link, sup.latch, sup.event)
    sup.failsafe = FailsafeSequence(sup, sup.vehicle.for_failsafe())
    return sup, link, points


async def _until(cond: Any, what: str) -> None:
    for _ in range(10_000):
        if cond():
            return
        await asyncio.sleep(0)
    raise AssertionError(f"never: {what}")


async def test_two_operators_answer_one_prompt(tmp_path: Path) -> None:
    sup, _, _ = _harness(_plan(tmp_path, CONFIRM_ONLY.format(timeout=60)))
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await _until(lambda: sup.prompt is not None, "the prompt")
    first = await sup.handle_command(OperatorCommand(command=CommandKind.confirm, operator="alice"))
    second = await sup.handle_command(OperatorCommand(command=CommandKind.confirm, operator="bob"))
    assert first.accepted
    assert not second.accepted and "already confirmed by 'alice'" in second.reason
    await asyncio.wait_for(task, 10.0)
    assert sup.outcome is not None and sup.outcome.name == "COMPLETED"
    assert [s.status.value for s in sup.steps] == ["done", "done", "done"]


async def test_a_confirm_after_its_step_timed_out_is_refused(tmp_path: Path) -> None:
    sup, _, _ = _harness(_plan(tmp_path, CONFIRM_ONLY.format(timeout=0.2)))
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await asyncio.wait_for(task, 10.0)  # the confirm step timed out: a failed step, the failsafe ran
    assert sup.latch.latched and sup.latch.decision is not None
    assert sup.latch.decision.rule == "step_failed"
    assert sup.failsafe_outcome is not None and sup.failsafe_outcome.name == "STEP_FAILED"
    late = await sup.handle_command(OperatorCommand(command=CommandKind.confirm, operator="late"))
    assert not late.accepted and "failsafe" in late.reason
    assert [s.status.value for s in sup.steps] == ["done", "failed", "pending"]


async def test_abort_during_a_confirm_ends_the_wait(tmp_path: Path) -> None:
    sup, _, _ = _harness(_plan(tmp_path, CONFIRM_ONLY.format(timeout=60)))
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await _until(lambda: sup.prompt is not None, "the prompt")
    # the safety loop turns the abort into a decision; here the latch closes as it would
    sup.latch.close(
        SafetyDecision(t_s=0.0, rule="operator_abort", reason="abort", actions=[], severity=EventLevel.critical)
    )
    await asyncio.wait_for(task, 10.0)
    assert sup.prompt is None
    assert [s.status.value for s in sup.steps] == ["done", "aborted", "pending"]
    late = await sup.handle_command(OperatorCommand(command=CommandKind.confirm, operator="op"))
    assert not late.accepted


async def test_px4_failsafe_mode_change_is_px4s_not_a_takeover_its_own_completions_neither() -> None:
    from tiltx_mission.messages import Event
    from tiltx_mission.supervisor.failsafe import FailsafeLatch

    def ev(kind: str, reason: str) -> Event:
        return Event(t_s=0.0, source="vehicle", kind=kind, message="m", data={"reason": reason})

    points = Points(None)
    link = FakeLink(points, FakeClock(points))
    latch = FailsafeLatch(lambda *a, **k: None)  # type: ignore[arg-type,return-value]
    v = GatedVehicle(link, latch, lambda *a, **k: None)  # type: ignore[arg-type,return-value]
    for cb in link.listeners:
        cb(ev("mode_changed_by_vehicle", "takeoff_complete"))
        cb(ev("mode_changed_by_vehicle", "after_disarm"))
    assert not v.takeover_flag and not latch.pilot_has_vehicle
    await v.hold()
    for cb in link.listeners:
        cb(ev("mode_changed_by_vehicle", "failsafe"))
    # PX4 has the vehicle (no command of ours, the failsafe's neither), but no pilot took it (#24)
    assert v.px4_failsafe_flag and not v.takeover_flag and latch.pilot_has_vehicle
    with pytest.raises(FailsafeLatched):
        await v.for_failsafe().land()
    for cb in link.listeners:
        cb(ev("mode_changed_externally", ""))  # and then a pilot: a takeover
    assert v.takeover_flag


async def test_a_bench_failsafe_stops_the_propellers_first(tmp_path: Path) -> None:
    """PX4's actuator test is renewed in the background until its duration (#15): a failsafe on
    the bench stops it first, through the failsafe's own vehicle handle, once."""
    plan = _plan(tmp_path, None, ROOT / "tests/supervisor/missions/bench_throttle.yaml")
    sup, link, _ = _harness(plan)
    sup.throttle = 1.0
    d = SafetyDecision(
        t_s=0.0, rule="servo_fault", reason="r", actions=[SafetyAction.retract_arm], severity=EventLevel.error
    )
    sup.latch.close(d)
    assert sup.failsafe is not None
    sup.controller.is_stowed = False
    sup.controller.active = True

    async def emergency_retract() -> None:
        await asyncio.sleep(0)

    sup.controller.emergency_retract = emergency_retract  # type: ignore[attr-defined]
    await sup.failsafe.carry_out(d)
    await sup.failsafe.carry_out(d)  # a later decision: not again
    assert [c[1] for c in link.commands] == ["motor_test"]
    kinds = [e.kind for e in sup.events]
    assert "failsafe_motors_stop" in kinds
    # the retract did not wait for the propellers' command and its ack (one servo tick)
    assert kinds.index("failsafe_retract_started") < kinds.index("vehicle_command")
    cmd = next(e for e in sup.events if e.kind == "vehicle_command")
    assert cmd.data["failsafe"] is True and cmd.data["args"] == [0.0, 1.0]


class _Trace:
    """What reached the disk and the console, in order, as the flight log's record count then."""

    def __init__(self, log: Any) -> None:
        self.log = log
        self.ops: list[tuple[str, int, str]] = []

    def spy(self, what: str, fn: Any) -> Any:
        def call(*args: Any, **kwargs: Any) -> Any:
            text = str(args[0]) if args else ""
            if what != "print" or text.strip():
                self.ops.append((what, self.log.records_written, text.strip()))
            return fn(*args, **kwargs)

        return call


@pytest.mark.parametrize("stowed", [False, True], ids=["arm_out", "arm_stowed"])
async def test_nothing_gives_the_loop_away_between_the_decision_and_the_retract(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], stowed: bool
) -> None:
    """From the decision to the retract's start the loop writes no file and prints nothing (each
    would let another thread take the GIL: the retract must start within a servo tick,
    ``log audit``'s ``retract_latency``). The decision's records are flushed with the retract's
    own record, the console lines follow it in their order; with nothing to retract they are
    flushed and printed when the failsafe's actions are done."""
    import sys

    from tiltx_mission.flightlog import FlightLogWriter, read_log

    plan = _plan(tmp_path, CONFIRM_ONLY.format(timeout=60))
    sup, _, _ = _harness(plan)
    sup.opts.progress = True
    log = sup.log = FlightLogWriter(tmp_path / "run.mcap")
    trace = _Trace(log)
    monkeypatch.setattr(log._file, "flush", trace.spy("flush", log._file.flush))
    monkeypatch.setattr(sys.stdout, "write", trace.spy("print", sys.stdout.write))
    sup.controller.is_stowed = stowed
    sup.controller.active = True

    async def emergency_retract() -> None:
        await asyncio.sleep(0)

    sup.controller.emergency_retract = emergency_retract  # type: ignore[attr-defined]
    d = SafetyDecision(
        t_s=0.0, rule="battery_low", reason="r", actions=[SafetyAction.retract_arm], severity=EventLevel.error
    )
    before = log.records_written
    await sup._handle_decision(d)
    log.close()
    ops = trace.ops
    recs = list(read_log(tmp_path / "run.mcap"))[before:]
    kinds = [r.topic if r.topic == "/safety/decisions" else r.data["kind"] for r in recs]
    first = ["/safety/decisions", "rule_battery_low", "failsafe_latched"]
    assert kinds[:3] == first
    # nothing went to the file or the console while the decision's three records were written
    # (a flush inside the write of record k happens at ``records_written == k``)
    assert ops and min(op[1] for op in ops) >= before + 3, ops
    if not stowed:
        assert kinds[3] == "failsafe_retract_started"
        # the first thing to reach the disk is the retract's record, which flushes all four;
        # the console lines come after it
        assert ops[0] == ("flush", before + 3, ""), ops
        assert min(op[1] for op in ops if op[0] == "print") >= before + 4, ops
    else:
        assert "failsafe_retract_started" not in kinds
        assert [op for op in ops if op[0] == "flush"], ops
    lines = [op[2] for op in ops if op[0] == "print"]
    want = ["failsafe 'battery_low'", "failsafe latched"] + ([] if stowed else ["retracting the arm"])
    got = [next((i for i, line in enumerate(lines) if w in line), -1) for w in want]
    assert -1 not in got and got == sorted(got), lines


async def test_preflight_names_the_controllers_fault(tmp_path: Path) -> None:
    """A controller in fault at preflight (a servo read as far from its goal, say) fails the step
    with the fault, not with "the arm is not stowed"; nothing moves."""
    sup, link, _ = _harness(_plan(tmp_path, CONFIRM_ONLY.format(timeout=60)))
    sup.controller.fault = "tracking error of servo tilt (id 4) is 30.0° (limit 25.0°)"  # type: ignore[attr-defined]
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await asyncio.wait_for(task, 10.0)
    assert sup.latch.decision is not None and sup.latch.decision.rule == "step_failed"
    assert "the arm is not ready: tracking error of servo tilt" in sup.latch.decision.reason
    assert [s.status.value for s in sup.steps] == ["failed", "pending", "pending"]
    assert sup.controller.moves == [] and link.commands == []


async def test_insert_goes_along_the_targets_direction_and_the_log_names_its_model(tmp_path: Path) -> None:
    """An insert into a target goes along the target's direction in {U} (the plan's), and on a
    calibrated profile the log says which model the line followed and why it fell back."""
    text = ALL_FLIGHT_KINDS.replace("  - do: insert\n    distance_mm: 45\n", "  - do: insert\n    target: conduit\n")
    text = text.replace("extension_mm: 20", "extension_mm: 5")  # the target's 65 mm fit the telescope
    assert "target: conduit\n  - do: dwell" in text
    plan = _plan(tmp_path, text)
    step = next(s for s in plan.steps if s.kind == "insert")
    assert step.insert_direction_u is not None and step.insert_direction_u[0] == pytest.approx(1.0)  # ahead: +x of {U}
    points = Points(None)
    sup = Supervisor(plan, RunOptions(progress=False, link=False, auto_confirm=True))
    clock = FakeClock(points)
    sup.clock = clock  # type: ignore[assignment]
    ctl = sup.controller = FakeController(points, clock)
    ctl.last_insertion_model = ("constant_curvature", "outside its reach")
    sup.vehicle = GatedVehicle(FakeLink(points, clock), sup.latch, sup.event)

    async def sleep_unless_paused(seconds: float) -> None:
        clock.t += seconds
        await points.hit("sup.sleep_unless_paused")

    sup.sleep_unless_paused = sleep_unless_paused  # type: ignore[method-assign]
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await asyncio.wait_for(task, 10.0)
    assert ctl.insert_directions == [step.insert_direction_u]
    ev = next(e for e in sup.events if e.kind == "insertion_model")
    assert ev.level == EventLevel.warning and ev.data["model"] == "constant_curvature"
    assert "could not follow it: outside its reach" in ev.message
