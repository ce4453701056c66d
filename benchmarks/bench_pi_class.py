"""Pi-class benchmark (issue #26): whole missions at time scale 1 under a Raspberry Pi 4 budget,
each figure beside the same run without the budget, in the same benchmark run.

The budget is ``../shared/tools/pi-class --quota Q`` (default 25 % of one core of this machine, a
Pi 4 core's work): a CPU quota on the whole process tree of the supervisor. The hardware stand-ins
run outside it, as PX4 and the servos do on the vehicle:

* ``missions`` — the default wall_inspection and the calibrated-profile wall_inspection (the
  shipped profile marked calibrated, ``min_wall_clearance_mm`` 50, as the calibrated e2e tests
  build it) against ``tiltx-mission sim-vehicle`` and ``tiltx-mission servo emulate`` in their own
  processes (``--vehicle udpin://...``, ``--servos PTY``), outside the budget;
* the bench mission ``tests/mocap/missions/bench_exp1_short.yaml`` with the emulated motion
  capture (``--sim-mocap``): that emulation reads the controller's measured configuration, so it
  runs on the built-in simulators in the supervisor's process; their threads (``sim-vehicle-*``,
  ``dxl-emulator``, ``emulated-motive``, and ``mocap-standin``: the motion-capture stand-in a
  ``mocap-vision`` mission gets on the built-in vehicle) are moved out of the budget's cgroup (cgroup v1 takes
  thread ids), so the budget holds the supervisor only — they still share its GIL, which makes
  the figure a pessimistic one;
* ``drills`` — link loss, servo overload and a pilot takeover, each 1 s into the insertion of
  wall_inspection on the calibrated profile, injected by the run's own ``--fault`` (built-in
  simulators, their threads out of the budget as above): the failsafe reaction from the safety
  monitor's decision to the first retract goal on the bus, in servo ticks;
* ``tui`` — ``run --tui`` (the dashboard: a ``monitor`` child process on the run's link) in a
  pseudo-terminal at time scale 1 with the simulators in their own processes, not under the
  budget: the dashboard's and the supervisor's CPU as a share of one core here; then the same run
  without ``--tui`` (no dashboard, nobody on the link), so that what the dashboard costs the
  supervisor (the link's encoding and sending of every state) is the difference (``--no-plain``
  skips it).

Each mission run gives: outcome and exit, the tick period p99 (goals on the bus, while the arm
moves) and the overruns (a tick's goals out more than a period late), the state publish gaps
(between two state records: the largest, and how many over 0.2 s), the supervisor's CPU (the
whole process tree, over the mission: first step to the end), the wall time (the whole command,
the plan's compile included, and the mission), the compile's wall and CPU, and the CPU of each
part (flight log, Foxglove scene, link, safety, controller: the loop's tick work and the servo
bus thread, MAVSDK's threads) as a share of the Pi budget. Every log goes through
``tiltx-mission log audit``.

    nice -n 5 .venv/bin/python benchmarks/bench_pi_class.py [--quota 25] [--repeats 1]
        [--parts missions,drills,tui] [--drill-profile calibrated|default|both] [--tui-rates 100,50] [--no-plain] [--json OUT]

Numbers under a CPU quota depend on the machine's load: the load average is printed with every
row (run it quiet, and repeat).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import os
import pty
import re
import resource
import select
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
WALL = ROOT / "missions" / "wall_inspection.yaml"
WALL_GPS = ROOT / "tests" / "sitl" / "missions" / "wall_inspection_gps.yaml"
"""wall_inspection for a GPS vehicle (only its positioning and hold tolerances differ): what runs
against ``sim-vehicle`` in its own process, a GPS vehicle (the shipped mission is ``mocap-vision``,
whose preflight wants PX4 on external vision, which that stand-in is not without a motion-capture
stand-in and ``--mocap-config``)"""
BENCH = ROOT / "tests" / "mocap" / "missions" / "bench_exp1_short.yaml"
PI_CLASS = Path(os.environ.get("TILTX_PI_CLASS", ROOT.parent / "shared" / "tools" / "pi-class"))
"""the budget's tool (``../shared/tools/pi-class`` beside the checkout; ``TILTX_PI_CLASS`` elsewhere)"""
GAP_LIMIT_S = 0.2
STAND_IN_THREADS = ("sim-vehicle-", "dxl-emulator", "emulated-motive", "mocap-standin")
MOVING = frozenset(("tilt", "extend", "bend", "tip_target", "insert", "retract", "stow", "sample_grid"))
DRILLS = {
    "link loss": "link-drop:5@step=insert+1",
    "servo overload": "overload:tendon1@step=insert+1",
    "pilot takeover": "pilot-mode:POSCTL@step=insert+1",
}


def _load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _exe() -> str:
    return shutil.which("tiltx-mission") or str(Path(sys.executable).with_name("tiltx-mission"))


def calibrated_profile(path: Path) -> Path:
    """The shipped profile marked calibrated with a wall clearance of 50 mm (the calibrated e2e
    tests' profile: tests/mission/test_approach_calibrated.py)."""
    from tiltx_mission.analysis.calibration import write_profile
    from tiltx_mission.profile import default_profile

    p = default_profile()
    af = p.airframe.model_copy(update={"min_wall_clearance_mm": 50.0})
    return write_profile(p.model_copy(update={"name": "shipped-arm-model", "calibrated": True, "airframe": af}), path)


@contextlib.contextmanager
def stand_ins(tmp: Path) -> Any:
    """``sim-vehicle`` and ``servo emulate`` in their own processes: (vehicle URL, servo port)."""
    port = _free_udp_port()
    link = tmp / f"ttyDXL-{time.monotonic_ns()}"
    procs = [
        subprocess.Popen([_exe(), "sim-vehicle", "--mavlink", f"udpout://127.0.0.1:{port}"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([_exe(), "servo", "emulate", "--link", str(link), "--return-delay-us", "0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL),
    ]  # fmt: skip
    try:
        for _ in range(600):
            if link.exists():
                break
            time.sleep(0.05)
        else:
            raise RuntimeError(f"the servo emulator made no {link} in 30 s")
        yield f"udpin://127.0.0.1:{port}", str(link)
    finally:
        for p in procs:
            p.terminate()  # (SIGINT may be ignored: a background job inherits that)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
            p.kill()


# ---------------------------------------------------------------------------- the child (measured)


def _thread_cpu() -> dict[str, float]:
    """CPU seconds per thread role of this process (Linux /proc)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    tck = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        f = stat[stat.rfind(")") + 2 :].split()
        name = names.get(int(tid), "")
        if name == "MainThread":
            role = "event loop"
        elif name.startswith("dxl-bus"):
            role = "servo bus thread"
        elif name.startswith(STAND_IN_THREADS):
            role = "stand-ins (out of the budget)"
        else:
            role = "other threads (MAVSDK, watchdog)"
        out[role] = out.get(role, 0.0) + (int(f[11]) + int(f[12])) / tck
    return out


def _budget_cgroup() -> Path | None:
    """The pi-class cgroup this process runs in (cgroup v1 cpu), None when unbudgeted."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/cgroup").read_text().splitlines():
            _, ctrl, path = line.split(":", 2)
            if "cpu" in ctrl.split(",") and "pi_class_" in path:
                return Path("/sys/fs/cgroup/cpu")
    return None


async def _move_stand_ins_out(stop: asyncio.Event) -> list[str]:
    """Move the built-in stand-ins' threads out of the budget (into the root cpu cgroup)."""
    base = _budget_cgroup()
    moved: list[str] = []
    if base is None:
        return moved
    done: set[int] = set()
    while not stop.is_set():
        for t in threading.enumerate():
            if t.native_id is not None and t.native_id not in done and t.name.startswith(STAND_IN_THREADS):
                try:
                    (base / "tasks").write_text(str(t.native_id))
                    moved.append(t.name)
                except OSError as exc:  # pragma: no cover - reported
                    moved.append(f"{t.name} NOT MOVED ({exc})")
                done.add(t.native_id)
        await asyncio.sleep(0.05)
    return moved


class _TimedCoro:
    """A coroutine whose every step (between two awaits) is timed on its thread's CPU clock."""

    def __init__(self, co: Any, cpu: dict[str, float], part: str) -> None:
        self.co, self.cpu, self.part = co, cpu, part

    def __await__(self) -> Any:
        co, cpu, part = self.co, self.cpu, self.part
        value: Any = None
        exc: BaseException | None = None
        while True:
            t = time.thread_time()
            try:
                y = co.throw(exc) if exc is not None else co.send(value)
            except StopIteration as stop:
                cpu[part] += time.thread_time() - t
                return stop.value
            except BaseException:
                cpu[part] += time.thread_time() - t
                raise
            cpu[part] += time.thread_time() - t
            exc = None
            try:
                value = yield y
            except BaseException as e:  # (a cancellation: pass it in)
                exc, value = e, None


class _Account:
    """CPU (thread time) of the parts, by wrapping their methods (call by call)."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.saved: list[tuple[Any, str, Any]] = []

    def wrap(self, owner: Any, name: str, part: str) -> None:
        orig = getattr(owner, name)
        cpu = self.cpu
        cpu.setdefault(part, 0.0)
        depth = [0]

        if asyncio.iscoroutinefunction(orig):

            async def awrapped(*a: Any, **kw: Any) -> Any:
                return await _TimedCoro(orig(*a, **kw), cpu, part)

            setattr(owner, name, awrapped)
        else:

            def wrapped(*a: Any, **kw: Any) -> Any:
                if depth[0]:  # (a nested call of a part already timed)
                    return orig(*a, **kw)
                depth[0] += 1
                t = time.thread_time()
                try:
                    return orig(*a, **kw)
                finally:
                    cpu[part] += time.thread_time() - t
                    depth[0] -= 1

            setattr(owner, name, wrapped)
        self.saved.append((owner, name, orig))


def _child(spec: dict[str, Any]) -> dict[str, Any]:
    """One run in this process (under the budget when the parent put it there)."""
    w_start = time.monotonic()
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    from tiltx_mission.flightlog.foxglove import SceneEncoder
    from tiltx_mission.flightlog.writer import FlightLogWriter
    from tiltx_mission.link.server import LinkServer
    from tiltx_mission.manipulator.controller import ManipulatorController
    from tiltx_mission.manipulator.streaming import Streamer
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.safety import SafetyMonitor
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    c0 = time.process_time()
    t0 = time.monotonic()
    plan = load_mission(spec["mission"], spec.get("profile"))
    compile_wall, compile_cpu = time.monotonic() - t0, time.process_time() - c0
    external = spec.get("vehicle_url") is not None
    opts = RunOptions(
        vehicle_url=spec.get("vehicle_url"),
        servo_port=spec.get("servo_port"),
        confirm_real_hardware=external,
        log_path=Path(spec["log"]),
        link=True,
        link_port=0,
        auto_confirm=True,
        progress=False,
        faults=list(spec.get("faults", [])),
        sim_mocap=True if spec.get("sim_mocap") else None,
    )
    acct = _Account()
    acct.wrap(FlightLogWriter, "write", "flight log")
    acct.wrap(FlightLogWriter, "write_foxglove_encoded", "flight log")
    acct.wrap(SceneEncoder, "encode", "Foxglove scene")
    acct.wrap(LinkServer, "publish", "link")
    acct.wrap(SafetyMonitor, "evaluate", "safety")
    acct.wrap(Streamer, "update", "controller (loop: ticks)")
    acct.wrap(ManipulatorController, "_build_state", "controller (loop: state)")
    sup = Supervisor(plan, opts)
    ticks: list[tuple[float, str | None]] = []  # (goals on the bus, wall; the move)
    publishes: list[float] = []
    marks: dict[str, Any] = {}
    phases: list[tuple[str, float]] = []
    decision: list[float] = []
    first_retract: list[float] = []
    actions: dict[str, float] = {}  # the failsafe's events: first wall time of each
    orig_event = sup.event

    def event(*a: Any, **kw: Any) -> Any:
        kind = a[1] if len(a) > 1 else kw.get("kind")
        if decision and isinstance(kind, str) and kind.startswith("failsafe_") and kind not in actions:
            actions[kind] = time.monotonic()
        return orig_event(*a, **kw)

    sup.event = event  # type: ignore[method-assign]
    orig_handle = sup._handle_decision
    orig_publish = sup._publish_state
    run_executor = sup._run_executor
    step_started = sup.step_started

    async def handle(d: Any, logged: bool = False, outcome: Any = None) -> None:
        if not decision:
            decision.append(time.monotonic())
            marks["decision_rule"] = str(getattr(d, "rule", ""))
        await orig_handle(d, logged=logged, outcome=outcome)

    def publish(*a: Any, **kw: Any) -> None:
        publishes.append(time.monotonic())
        orig_publish(*a, **kw)

    def mark_step(step: Any) -> None:
        phases.append((step.kind, time.monotonic()))
        step_started(step)

    async def timed_executor() -> None:
        def on_tick(tick: Any) -> None:
            w = sup.clock._t0 + tick.t_s / sup.clock.scale  # the write's clock time, on the wall clock
            ticks.append((w, tick.move))
            if decision and not first_retract and tick.move == "emergency_retract":
                first_retract.append(w)

        sup.controller.add_listener(on_tick)
        marks["first_step"] = (time.monotonic(), resource.getrusage(resource.RUSAGE_SELF), _thread_cpu(),
                               dict(acct.cpu))  # fmt: skip
        try:
            await run_executor()
        finally:

            def end_mark() -> None:
                marks["end"] = (time.monotonic(), resource.getrusage(resource.RUSAGE_SELF), _thread_cpu(),
                                dict(acct.cpu))  # fmt: skip

            if decision and not first_retract:
                # a drill: the executor ends at the decision, and this mark (every thread's CPU from
                # /proc: 1-4 ms here) would sit between the decision and the first retract goal
                # the drill measures; taken 50 ms later
                asyncio.get_running_loop().call_later(0.05, end_mark)
            else:
                end_mark()

    sup._handle_decision = handle  # type: ignore[method-assign]
    sup._publish_state = publish  # type: ignore[method-assign]
    sup._run_executor = timed_executor  # type: ignore[method-assign]
    sup.step_started = mark_step  # type: ignore[method-assign]
    if spec.get("sim_mocap") and external:
        raise SystemExit("the emulated motion capture needs the built-in simulators")

    async def main() -> Any:
        stop = asyncio.Event()
        mover = asyncio.create_task(_move_stand_ins_out(stop))
        try:
            return await sup.run()
        finally:
            stop.set()
            marks["moved_out"] = await mover

    code = asyncio.run(main())
    w_end = time.monotonic()
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    res: dict[str, Any] = {
        "outcome": code.name.lower(),
        "exit": int(code),
        "reason": sup.outcome_reason if hasattr(sup, "outcome_reason") else None,
        "compile_wall_s": compile_wall,
        "compile_cpu_s": compile_cpu,
        "process_wall_s": w_end - w_start,
        "process_cpu_s": (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime),
        "moved_out": marks.get("moved_out", []),
        "overruns": sup.controller.overruns if sup.controller is not None else None,
        "rate_hz": sup.controller.rate_hz if sup.controller is not None else None,
        "insertion_lines": [
            e.data.get("line_from") for e in sup.events if e.kind == "insertion_model" and e.data is not None
        ],
        "line_planned_at_run_time": sup.controller.lines.planned_at_run_time if sup.controller is not None else None,
    }
    if "first_step" in marks and "end" in marks:
        (wa, ra, ta, aa), (wb, rb, tb, ab) = marks["first_step"], marks["end"]
        dt = wb - wa
        stand_in = tb.get("stand-ins (out of the budget)", 0.0) - ta.get("stand-ins (out of the budget)", 0.0)
        cpu = (rb.ru_utime + rb.ru_stime) - (ra.ru_utime + ra.ru_stime) - stand_in
        res["mission_wall_s"] = dt
        res["cpu_pct"] = 100 * cpu / dt
        res["threads_pct"] = {k: 100 * (tb.get(k, 0.0) - ta.get(k, 0.0)) / dt for k in tb}
        res["parts_pct"] = {k: 100 * (ab.get(k, 0.0) - aa.get(k, 0.0)) / dt for k in ab}
        loop_parts = sum(res["parts_pct"].values())
        res["parts_pct"]["rest of the event loop (executor, vehicle telemetry, ...)"] = max(
            0.0, res["threads_pct"].get("event loop", 0.0) - loop_parts
        )
        res["parts_pct"]["servo bus thread"] = res["threads_pct"].get("servo bus thread", 0.0)
        res["parts_pct"]["other threads (MAVSDK, watchdog)"] = res["threads_pct"].get(
            "other threads (MAVSDK, watchdog)", 0.0
        )
        # ticks while the arm moves: their periods and the moving steps' spans
        spans = []
        for (kind, a), b in zip(phases, [p[1] for p in phases[1:]] + [wb], strict=True):
            if kind in MOVING:
                spans.append((a, b))
        moving = [w for w, mv in ticks if mv is not None and mv != "emergency_retract"]
        periods = [b - a for a, b in itertools.pairwise(moving) if b - a < 0.5]  # (within a move)
        if periods:
            periods.sort()
            res["tick_p50_ms"] = 1e3 * periods[len(periods) // 2]
            res["tick_p99_ms"] = 1e3 * periods[min(len(periods) - 1, int(0.99 * len(periods)))]
            res["tick_max_ms"] = 1e3 * periods[-1]
            res["moving_ticks"] = len(moving)
        gaps = [b - a for a, b in itertools.pairwise(publishes)]
        in_moves = [b - a for a, b in itertools.pairwise(publishes) if any(s <= a < e for s, e in spans)]
        res["gap_max_ms"] = 1e3 * max(gaps) if gaps else None
        res["gaps_over_limit"] = sum(g > GAP_LIMIT_S for g in gaps)
        res["gap_max_moving_ms"] = 1e3 * max(in_moves) if in_moves else None
        res["publishes"] = len(publishes)
    if decision:
        res["decision_rule"] = marks.get("decision_rule")
        res["actions_ms"] = {k: 1e3 * (v - decision[0]) for k, v in actions.items()}
        if "failsafe_retract_started" in actions and sup.controller is not None:
            res["first_action_ticks"] = (actions["failsafe_retract_started"] - decision[0]) * sup.controller.rate_hz
        if first_retract and sup.controller is not None:
            tick = 1.0 / sup.controller.rate_hz
            res["reaction_ms"] = 1e3 * (first_retract[0] - decision[0])
            res["reaction_ticks"] = (first_retract[0] - decision[0]) / tick
    return res


# ---------------------------------------------------------------------------- the parent


def _audit(log: Path) -> str:
    r = subprocess.run([_exe(), "log", "audit", str(log)], capture_output=True, text=True, timeout=300)
    last = (r.stdout.strip().splitlines() or ["(no output)"])[-1]
    return ("clean" if r.returncode == 0 else f"EXIT {r.returncode}: ") + ("" if r.returncode == 0 else last[:200])


def run_one(spec: dict[str, Any], quota: int | None, tmp: Path) -> dict[str, Any]:
    """The child under ``pi-class --quota`` (or without a budget), its result and audit."""
    out = tmp / f"res-{time.monotonic_ns()}.json"
    cmd = [sys.executable, __file__, "--child", json.dumps(spec), "--child-out", str(out)]
    if quota is not None:
        cmd = [str(PI_CLASS), "--quota", str(quota), "--", *cmd]
    load = _load()
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall = time.monotonic() - t0
    if not out.exists():
        return {"outcome": "no result", "exit": r.returncode, "stderr": r.stderr[-1500:], "load": load, "wall_s": wall}
    res: dict[str, Any] = json.loads(out.read_text())
    res["load"] = load
    res["wall_s"] = wall
    res["throttle"] = next((ln for ln in r.stderr.splitlines() if ln.startswith("pi-class")), None)
    res["audit"] = _audit(Path(spec["log"])) if Path(spec["log"]).exists() else "no log"
    return res


def _fmt(v: Any, f: str = ".1f") -> str:
    return "—" if v is None else format(v, f)


def _row(label: str, budget: str, r: dict[str, Any]) -> str:
    if "mission_wall_s" not in r:
        return f"   {label:<34} {budget:<10} {r.get('outcome')} (exit {r.get('exit')}) {r.get('stderr', '')[-600:]}"
    return (
        f"   {label:<34} {budget:<10} {r['outcome']} (exit {r['exit']}), audit {r['audit']}; tick p99 "
        f"{_fmt(r.get('tick_p99_ms'), '.2f')} ms (max {_fmt(r.get('tick_max_ms'), '.1f')}), overruns "
        f"{r['overruns']}; state gaps max {_fmt(r.get('gap_max_ms'), '.0f')} ms ({r['gaps_over_limit']} > "
        f"{GAP_LIMIT_S * 1e3:.0f} ms; in arm moves max {_fmt(r.get('gap_max_moving_ms'), '.0f')} ms); supervisor "
        f"{r['cpu_pct']:.2f} % of a core; wall {r['wall_s']:.0f} s (mission {r['mission_wall_s']:.0f} s, compile "
        f"{r['compile_wall_s']:.1f} s wall / {r['compile_cpu_s']:.1f} s CPU); lines {r.get('insertion_lines')}; "
        f"{r['load']}" + (f"; {r['throttle']}" if r.get("throttle") else "")
    )


def _parts(r: dict[str, Any], quota: int) -> str:
    parts = r.get("parts_pct", {})
    return ", ".join(f"{k} {v:.2f} % ({100 * v / quota:.0f} % of the budget)" for k, v in parts.items())


def bench_missions(
    quota: int, repeats: int, tmp: Path, cal: Path, results: list[dict[str, Any]], only: str | None = None
) -> None:
    print(f"1. whole missions at time scale 1, pi-class --quota {quota} against no budget (same run)")
    cases = [
        ("wall_inspection, default profile", {"mission": str(WALL_GPS)}, True),
        ("wall_inspection, calibrated profile", {"mission": str(WALL_GPS), "profile": str(cal)}, True),
        ("bench_exp1_short, emulated mocap", {"mission": str(BENCH), "sim_mocap": True}, False),
    ]
    for rep in range(repeats):
        for label, base, external in cases:
            if only and not any(o in label for o in only.split(",")):
                continue
            for quota_k in (None, quota):
                spec = dict(base, log=str(tmp / f"m-{len(results)}.mcap"))
                if external:
                    with stand_ins(tmp) as (url, port):
                        spec.update(vehicle_url=url, servo_port=port)
                        r = run_one(spec, quota_k, tmp)
                else:
                    r = run_one(spec, quota_k, tmp)
                budget = "none" if quota_k is None else f"{quota_k} %"
                r.update(case=label, budget=budget, repeat=rep + 1)
                results.append(r)
                print(_row(label, budget, r), flush=True)
                if "parts_pct" in r:
                    print(f"      parts: {_parts(r, quota)}", flush=True)


def bench_drills(
    quota: int,
    repeats: int,
    tmp: Path,
    cal: Path,
    results: list[dict[str, Any]],
    only: str | None = None,
    profiles: tuple[str, ...] = ("calibrated",),
) -> None:
    print(f"2. failsafe drills 1 s into the insertion (wall_inspection on the {' and the '.join(profiles)} profile), "
          f"pi-class --quota {quota} against no budget: decision -> first retract goal on the bus "
          "(target <= 1 servo tick)")  # fmt: skip
    for rep in range(repeats):
        for (label, fault), prof in itertools.product(DRILLS.items(), profiles):
            if only and not any(o in label for o in only.split(",")):
                continue
            for quota_k in (None, quota):
                spec = {"mission": str(WALL), "profile": str(cal) if prof == "calibrated" else None, "faults": [fault],
                        "log": str(tmp / f"d-{len(results)}.mcap")}  # fmt: skip
                r = run_one(spec, quota_k, tmp)
                budget = "none" if quota_k is None else f"{quota_k} %"
                case = f"drill: {label}" if prof == "calibrated" else f"drill: {label} (default profile)"
                r.update(case=case, budget=budget, repeat=rep + 1)
                results.append(r)
                print(
                    f"   {label:<16} {budget:<6} {r.get('outcome')} (exit {r.get('exit')}), rule "
                    f"{r.get('decision_rule')}: reaction {_fmt(r.get('reaction_ms'), '.2f')} ms = "
                    f"{_fmt(r.get('reaction_ticks'), '.2f')} ticks (the failsafe's first action, its retract "
                    f"started: {_fmt(r.get('first_action_ticks'), '.2f')} ticks"
                    + (
                        f"; servo rebooted first: {r['actions_ms']['failsafe_servo_rebooted']:.0f} ms"
                        if "failsafe_servo_rebooted" in r.get("actions_ms", {})
                        else ""
                    )
                    + f"); audit {r.get('audit')}; state gaps max "
                    f"{_fmt(r.get('gap_max_ms'), '.0f')} ms; {r['load']}"
                    + (f"; {r['throttle']}" if r.get("throttle") else ""),
                    flush=True,
                )


ANSI = re.compile(rb"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b[()][A-Z0-9]|\x1b[=>]")


def _proc_cpu(pid: int) -> float | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    f = stat[stat.rfind(")") + 2 :].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir() if Path(f"/proc/{pid}/task").exists() else []:
        with contextlib.suppress(OSError):
            out += [int(x) for x in (task / "children").read_text().split()]
    return out


def bench_tui(
    tmp: Path,
    results: list[dict[str, Any]],
    cols: int = 100,
    rows: int = 30,
    rate_hz: float = 100.0,
    tui: bool = True,
) -> None:
    """``run --tui`` (``tui``), or the same ``run`` without the dashboard, in the same pseudo-terminal:
    beside each other they give what the dashboard costs the supervisor."""
    if tui:
        print(f"3. run --tui at time scale 1 ({cols}x{rows} pseudo-terminal; simulators in their own processes; "
              f"no budget; servo streaming at {rate_hz:g} Hz): CPU of the dashboard process and of the supervisor, "
              "% of a core here (targets <= 5 % and <= 2.5 %)")  # fmt: skip
    else:
        print(f"3. the same run without --tui (no dashboard; servo streaming at {rate_hz:g} Hz): the supervisor's "
              "CPU, % of a core here")  # fmt: skip
    log = tmp / f"tui-{len(results)}.mcap"
    with stand_ins(tmp) as (url, port):
        master, slave = pty.openpty()
        os.set_inheritable(slave, True)
        env = dict(os.environ, TERM="xterm-256color", COLUMNS=str(cols), LINES=str(rows))
        with contextlib.suppress(Exception):
            import fcntl
            import struct
            import termios

            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        load = _load()
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [_exe(), "run", str(WALL_GPS), *(["--tui"] if tui else []), "--auto-confirm", "--log", str(log),
             "--link-port", "0", "--vehicle", url, "--servos", port, "--confirm-real-hardware",
             "--rate-hz", f"{rate_hz:g}"],
            stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True, start_new_session=True,
        )  # fmt: skip
        os.close(slave)
        seen = b""
        dash: int | None = None
        samples: list[tuple[float, float | None, float | None]] = []  # (wall, supervisor CPU, dashboard CPU)
        ended_at = None
        try:
            while time.monotonic() - t0 < 900:
                ready, _, _ = select.select([master], [], [], 0.5)
                if ready:
                    try:
                        chunk = os.read(master, 65536)
                    except OSError:
                        break
                    seen = (seen + chunk)[-20000:]
                if dash is None and tui:
                    kids = [k for k in _children(proc.pid) if "monitor" in _cmdline(k)]
                    dash = kids[0] if kids else None
                samples.append((time.monotonic(), _proc_cpu(proc.pid), _proc_cpu(dash) if dash else None))
                if ended_at is None and b"MISSION ENDED" in ANSI.sub(b"", seen):
                    ended_at = time.monotonic()
                if ended_at is not None and time.monotonic() - ended_at > 1.0:
                    os.write(master, b"q")
                    break
                if proc.poll() is not None:
                    break
            code = proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
            os.close(master)
    # the window: from 10 s after the dashboard came up (its imports and first screen) to the end;
    # without the dashboard from 12 s after the start (where the dashboard comes up + 10 s)
    case = "run --tui" if tui else "run (no dashboard)"
    res: dict[str, Any] = {"case": case, "rate_hz": rate_hz, "exit": code, "load": load, "audit": _audit(log)}
    if tui:
        ok = [s for s in samples if s[2] is not None]
        start = ok[0][0] + 10.0 if ok else math.inf
        end = ended_at if ended_at is not None else -math.inf
    else:
        ok = [s for s in samples if s[1] is not None]
        start, end = t0 + 12.0, ended_at if ended_at is not None else (ok[-1][0] if ok else -math.inf)
    win = [s for s in ok if start <= s[0] <= end]
    if len(win) >= 2:
        (wa, sa, da), (wb, sb, db) = win[0], win[-1]
        if tui:
            res["dashboard_pct"] = 100 * (db - da) / (wb - wa)  # type: ignore[operator]
        res["supervisor_pct"] = 100 * (sb - sa) / (wb - wa)  # type: ignore[operator]
        res["window_s"] = wb - wa
    results.append(res)
    if not tui:
        ref = [r for r in results[:-1] if r["case"] == "run --tui" and r.get("rate_hz") == rate_hz]
        extra = ""
        if ref and ref[-1].get("supervisor_pct") is not None and res.get("supervisor_pct") is not None:
            res["dashboard_cost_pct"] = ref[-1]["supervisor_pct"] - res["supervisor_pct"]
            extra = f"; the run --tui before it: {ref[-1]['supervisor_pct']:.2f} %, so the dashboard costs the supervisor {res['dashboard_cost_pct']:.2f} %"
        print(f"   exit {code}, audit {res['audit']}: supervisor {_fmt(res.get('supervisor_pct'), '.2f')} % of a core "
              f"over {_fmt(res.get('window_s'), '.0f')} s of the mission{extra}; {load}", flush=True)  # fmt: skip
        return
    # beside the same round's run at the default rate (the rates take turns in each repeat)
    ref = [r for r in results[:-1] if r["case"] == "run --tui" and r.get("rate_hz") == 100.0]
    ratio = ""
    if rate_hz != 100.0 and ref and ref[-1].get("supervisor_pct") and res.get("supervisor_pct") is not None:
        res["supervisor_vs_100hz"] = res["supervisor_pct"] / ref[-1]["supervisor_pct"]
        ratio = f" ({res['supervisor_vs_100hz']:.2f} of the 100 Hz run before it)"
    print(f"   exit {code}, audit {res['audit']}: dashboard {_fmt(res.get('dashboard_pct'), '.2f')} % of a core, "
          f"supervisor {_fmt(res.get('supervisor_pct'), '.2f')} %{ratio} over {_fmt(res.get('window_s'), '.0f')} s "
          f"of the mission; {load}", flush=True)  # fmt: skip


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def summary(results: list[dict[str, Any]], quota: int) -> None:
    print("summary (medians over the repeats)")
    keys = sorted({(r["case"], r.get("budget", "none")) for r in results if "budget" in r})
    for case, budget in keys:
        rs = [r for r in results if r["case"] == case and r.get("budget") == budget]
        ok = sum(r.get("exit") == 0 for r in rs)

        def med(k: str, rs: list[dict[str, Any]] = rs) -> float | None:
            v = [r[k] for r in rs if r.get(k) is not None]
            return statistics.median(v) if v else None

        print(f"   {case:<36} {budget:<6} exit 0 in {ok}/{len(rs)}; cpu {_fmt(med('cpu_pct'), '.2f')} %, tick p99 "
              f"{_fmt(med('tick_p99_ms'), '.2f')} ms, overruns {_fmt(med('overruns'), '.0f')}, gap max "
              f"{_fmt(med('gap_max_ms'), '.0f')} ms, reaction {_fmt(med('reaction_ticks'), '.2f')} ticks (first action "
              f"{_fmt(med('first_action_ticks'), '.2f')}), wall "
              f"{_fmt(med('wall_s'), '.0f')} s")  # fmt: skip


def markdown(results: list[dict[str, Any]], quota: int) -> None:
    """The figures as the tables of docs/pi_budget.md (from ``--json`` results)."""

    def rng(vals: list[Any], f: str) -> str:
        v = [x for x in vals if x is not None]
        if not v:
            return "—"
        lo, hi = min(v), max(v)
        return format(lo, f) if format(lo, f) == format(hi, f) else f"{format(lo, f)}–{format(hi, f)}"

    print(
        "| case | budget | exit | audit | tick p99 ms (max) | overruns in moves | state gap max ms (> 200 ms) "
        "| supervisor % of a core | wall s (mission; compile) | failsafe reaction, ticks (first action) | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    keys: list[tuple[str, str]] = []
    for r in results:
        k = (r["case"], r.get("budget", "none"))
        if "budget" in r and k not in keys:
            keys.append(k)
    for case, budget in keys:
        rs = [r for r in results if r["case"] == case and r.get("budget") == budget]
        audits = {r.get("audit") for r in rs}
        print(
            f"| {case} | {budget} | {', '.join(str(r.get('exit')) for r in rs)} | "
            f"{'clean' if audits == {'clean'} else '; '.join(map(str, audits))} | "
            f"{rng([r.get('tick_p99_ms') for r in rs], '.1f')} ({rng([r.get('tick_max_ms') for r in rs], '.0f')}) | "
            f"{rng([r.get('overruns') for r in rs], 'd')} | {rng([r.get('gap_max_ms') for r in rs], '.0f')} "
            f"({rng([r.get('gaps_over_limit') for r in rs], 'd')}) | {rng([r.get('cpu_pct') for r in rs], '.1f')} | "
            f"{rng([r.get('wall_s') for r in rs], '.0f')} ({rng([r.get('mission_wall_s') for r in rs], '.0f')}; "
            f"{rng([r.get('compile_wall_s') for r in rs], '.1f')}) | "
            f"{rng([r.get('reaction_ticks') for r in rs], '.2f')} ({rng([r.get('first_action_ticks') for r in rs], '.2f')}) | "
            f"{', '.join(r['load'].split()[-1] for r in rs)} |"
        )
    tui = [r for r in results if r["case"] in ("run --tui", "run (no dashboard)")]
    if tui:
        print()
        print("| run --tui, time scale 1 | servo rate Hz | dashboard % of a core | supervisor % of a core | exit | audit "
              "| load |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for r in tui:
            print(f"| wall_inspection{'' if r['case'] == 'run --tui' else ', no dashboard'} | {r.get('rate_hz', 100.0):g} | {_fmt(r.get('dashboard_pct'), '.2f')} | "
                  f"{_fmt(r.get('supervisor_pct'), '.2f')} | {r.get('exit')} | {r.get('audit')} | "
                  f"{r['load'].split()[-1]} |")  # fmt: skip
    parts = [r for r in results if "parts_pct" in r and r.get("budget") != "none"]
    if parts:
        print()
        print(f"| part | % of a core | share of the {quota} % budget |")
        print("|---|---|---|")
        cal = [r for r in parts if "calibrated" in r["case"] and not r["case"].startswith("drill")] or parts
        for k in cal[0]["parts_pct"]:
            v = statistics.median(r["parts_pct"][k] for r in cal)
            print(f"| {k} | {v:.2f} | {100 * v / quota:.0f} % |")
        tot = statistics.median(r["cpu_pct"] for r in cal)
        print(f"| the whole supervisor | {tot:.2f} | {100 * tot / quota:.0f} % |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quota", type=int, default=25, help="the Pi budget, %% of a core (pi-class --quota)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--parts", default="missions,drills,tui")
    ap.add_argument("--json", help="write every result here")
    ap.add_argument(
        "--drill-profile", default="calibrated", choices=("calibrated", "default", "both"),
        help="the drills' wall_inspection on the calibrated profile (its insertion on the plan's line), the "
        "shipped one (its insertion an IK line), or both",
    )  # fmt: skip
    ap.add_argument(
        "--tui-rates", default="100", metavar="HZ,...",
        help="servo streaming rates (run --rate-hz) of the tui part, taking turns in each repeat; a rate other "
        "than 100 is printed beside the 100 Hz run before it (e.g. 100,50: what a lower rate would save)",
    )  # fmt: skip
    ap.add_argument(
        "--no-plain", action="store_true",
        help="skip the run without --tui after each run --tui (what the dashboard costs the supervisor)",
    )  # fmt: skip
    ap.add_argument("--only", help="comma-separated words: only the cases (missions, drills) whose name has one")
    ap.add_argument("--budgets", default="both", choices=("both", "quota", "none"), help=argparse.SUPPRESS)
    ap.add_argument("--markdown", metavar="JSON", help="print the tables of docs/pi_budget.md from --json results")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--child-out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        res = _child(json.loads(args.child))
        Path(args.child_out).write_text(json.dumps(res))
        return
    if args.markdown:
        markdown(json.loads(Path(args.markdown).read_text()), args.quota)
        return
    if not PI_CLASS.exists():
        raise SystemExit(f"no {PI_CLASS}")
    print(f"{_load()} on {os.cpu_count()} cores; {time.strftime('%Y-%m-%d %H:%M:%S')}", flush=True)
    results: list[dict[str, Any]] = []
    parts = set(args.parts.split(","))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cal = calibrated_profile(tmp / "cal.yaml")
        try:
            if "missions" in parts:
                bench_missions(args.quota, args.repeats, tmp, cal, results, args.only)
            if "drills" in parts:
                profiles = ("calibrated", "default") if args.drill_profile == "both" else (args.drill_profile,)
                bench_drills(args.quota, args.repeats, tmp, cal, results, args.only, profiles)
            if "tui" in parts:
                rates = [float(x) for x in args.tui_rates.split(",") if x.strip()]
                if any(not r > 0 for r in rates):
                    raise SystemExit("--tui-rates: each rate must be positive, in Hz")
                for _ in range(args.repeats):
                    for rate in rates:
                        bench_tui(tmp, results, rate_hz=rate)
                        if not args.no_plain:
                            bench_tui(tmp, results, rate_hz=rate, tui=False)
        finally:
            summary(results, args.quota)
            if args.json:
                Path(args.json).write_text(json.dumps(results, indent=1, default=str))


if __name__ == "__main__":
    main()
