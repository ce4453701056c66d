"""Supervisor benchmarks (issue 5). Prints three figures, each against its target:

1. Failsafe reaction time: from the safety monitor's decision (detection) to the first goal of
   the retract trajectory written on the servo bus, in servo ticks (target ≤ 1 tick). Measured on
   the built-in simulators for several rules.
2. Supervisor CPU per second of mission, excluding the simulators (target ≤ 5 % of a core):
   the simulated vehicle and the servo emulator run as separate processes (`tiltx-mission
   sim-vehicle`, `tiltx-mission servo emulate`) and the supervisor connects to them as to real
   hardware; the figure is this process's CPU time (MAVSDK's core threads and the servo bus
   thread included) over the mission time: for the whole run (setup, connection and shutdown
   included) and for the mission itself (from the first step to the end); then per thread (the
   event loop, the servo bus thread, the others: MAVSDK's core, the loop watchdog) for the steps
   that move the arm and for the rest (Linux: from /proc).
3. wall_inspection with --time-scale 10 against the same mission at scale 1: wall time of the
   mission (from the first step's start to the last step's end), and of the whole command with
   setup and shutdown (target ≥ 10). The median of three scale-10 runs (the hold steps wait for a
   random turbulence to settle, so a run's holds can be shorter or longer than at scale 1).
   A run that does not complete is reported as a failure (its outcome and reason), never as a
   figure: a speed-up comes only from completed runs.
4. The highest --time-scale that holds, per mission (``--scales``): a scale holds when the run
   completes with the same step sequence as at scale 1 (every step of the plan done, in order;
   for the missions short enough, a scale-1 run is made and compared too). Quiet, and with a CPU
   hog process (``python -c 'while 1: pass'``; ``--hogs N`` of them) beside it for the first
   ``--hog-max-s`` (60) wall seconds of the run. Scales are tried from the top down; the first
   that holds in every one of ``--repeats`` runs is the figure (``--all-scales`` tries every one).

    .venv/bin/python benchmarks/bench_supervisor.py [--quick] [--only scales] [--missions wall_inspection,...]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHORT = ROOT / "tests" / "supervisor" / "missions" / "short_flight.yaml"
WALL = ROOT / "missions" / "wall_inspection.yaml"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _reaction_once(fault: str, tmp: Path) -> tuple[float, float]:
    """One run; returns (reaction seconds, tick period seconds)."""
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    plan = load_mission(SHORT)
    opts = RunOptions(time_scale=4.0, faults=[fault], log_path=tmp / f"react-{time.monotonic_ns()}.mcap", link=False,
                      auto_confirm=True, progress=False)  # fmt: skip
    sup = Supervisor(plan, opts)
    detected: list[float] = []
    first_goal: list[float] = []
    orig = sup._handle_decision

    async def handle(d: Any, logged: bool = False, outcome: Any = None) -> None:
        if not detected:
            detected.append(time.monotonic())
        await orig(d, logged=logged, outcome=outcome)

    sup._handle_decision = handle  # type: ignore[method-assign]

    async def attach() -> None:
        while sup.controller is None:
            await asyncio.sleep(0.01)

        def on_tick(tick: Any) -> None:
            if detected and not first_goal and tick.move == "emergency_retract":
                # the write's own clock time, back on the wall clock
                first_goal.append(sup.clock._t0 + tick.t_s / sup.clock.scale)

        sup.controller.add_listener(on_tick)

    attach_task = asyncio.create_task(attach())
    await sup.run()
    attach_task.cancel()
    if not detected or not first_goal:
        raise RuntimeError(f"{fault}: no decision or no retract tick (events: {[e.kind for e in sup.events][-8:]})")
    return first_goal[0] - detected[0], sup.controller.period_s / sup.clock.scale


def bench_reaction(quick: bool) -> None:
    faults = ["operator-abort@step=dwell", "force:8,0,0@step=dwell", "pilot-mode:POSCTL@step=dwell"]
    if quick:
        faults = faults[:1]
    print("1. failsafe reaction: detection -> first retract goal on the bus (target <= 1 servo tick)")
    with tempfile.TemporaryDirectory() as d:
        for f in faults:
            reaction, tick = asyncio.run(_reaction_once(f, Path(d)))
            print(
                f"   {f.split('@')[0]:<22} {reaction * 1000:6.2f} ms = {reaction / tick:4.2f} ticks of {tick * 1000:.0f} ms"
            )


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)  # every thread of this process
    return r.ru_utime + r.ru_stime


MOVING_STEPS = frozenset(("tilt", "extend", "bend", "tip_target", "insert", "retract", "stow", "sample_grid"))


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds per thread of this process, by role: the event loop (the main thread), the
    servo bus thread, the rest (MAVSDK's core threads, the loop watchdog...). Linux (/proc)."""
    import threading

    names = {t.native_id: t.name for t in threading.enumerate()}
    tck = os.sysconf("SC_CLK_TCK")
    out = {"event loop": 0.0, "bus thread": 0.0, "other threads": 0.0}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        f = stat[stat.rfind(")") + 2 :].split()
        name = names.get(int(tid), "")
        role = "event loop" if name == "MainThread" else "bus thread" if name.startswith("dxl-bus") else "other threads"
        out[role] += (int(f[11]) + int(f[12])) / tck
    return out


def bench_cpu(quick: bool) -> None:
    """Simulators in their own processes; the supervisor in this one, as on hardware."""
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    print("2. supervisor CPU per second of mission, simulators in other processes (target <= 5 % of a core)")
    exe = shutil.which("tiltx-mission") or str(Path(sys.executable).with_name("tiltx-mission"))
    port = _free_udp_port()
    tmp = Path(tempfile.mkdtemp())
    link = tmp / "ttyDXL"
    procs = [
        subprocess.Popen([exe, "sim-vehicle", "--mavlink", f"udpout://127.0.0.1:{port}", "--system-id", "7"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([exe, "servo", "emulate", "--link", str(link), "--return-delay-us", "0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]  # fmt: skip
    try:
        for _ in range(100):
            if link.exists():
                break
            time.sleep(0.05)
        plan = load_mission(SHORT)
        opts = RunOptions(vehicle_url=f"udpin://127.0.0.1:{port}", servo_port=str(link), confirm_real_hardware=True,
                          log_path=tmp / "cpu.mcap", link=True, link_port=0, auto_confirm=True, progress=False)  # fmt: skip
        sup = Supervisor(plan, opts)
        marks: dict[str, tuple[float, float]] = {}  # CPU and clock at the first step and at the end
        w_end, cpu_end = 0.0, {}
        run_executor = sup._run_executor

        async def timed_executor() -> None:
            marks["first_step"] = (_cpu_s(), sup.clock.now())
            try:
                await run_executor()
            finally:
                marks["end"] = (_cpu_s(), sup.clock.now())
                nonlocal w_end, cpu_end
                w_end, cpu_end = time.monotonic(), _thread_cpu_s() if os.path.isdir("/proc/self/task") else {}

        sup._run_executor = timed_executor  # type: ignore[method-assign]
        # per thread, while the arm moves and while it does not (step boundaries)
        phases: list[tuple[str, float, dict[str, float]]] = []  # (step kind, wall time, CPU per role)
        step_started = sup.step_started

        def mark_step(step: Any) -> None:
            if os.path.isdir("/proc/self/task"):
                phases.append((step.kind, time.monotonic(), _thread_cpu_s()))
            step_started(step)

        sup.step_started = mark_step  # type: ignore[method-assign]
        c0 = _cpu_s()
        w0 = time.monotonic()
        code = asyncio.run(sup.run())
        cpu = _cpu_s() - c0
        wall = time.monotonic() - w0
        mission_s = sup.clock.now()
        print(f"   short_flight ({code.name.lower()}), whole run: {cpu:.2f} s CPU over {mission_s:.1f} s "
              f"({wall:.1f} s wall) = {100 * cpu / mission_s:.1f} % of a core (setup and shutdown included)")  # fmt: skip
        (ca, ta), (cb, tb) = marks["first_step"], marks["end"]
        print(f"   the mission, first step to the end: {cb - ca:.2f} s CPU over {tb - ta:.1f} s "
              f"= {100 * (cb - ca) / (tb - ta):.1f} % of a core")  # fmt: skip
        if phases:
            phases.append(("end", w_end, cpu_end))
            for label, moving in (("while the arm moves", True), ("while it does not", False)):
                dt, use = 0.0, dict.fromkeys(phases[0][2], 0.0)
                for (kind, t0, u0), (_, t1, u1) in itertools.pairwise(phases):
                    if (kind in MOVING_STEPS) == moving:
                        dt += t1 - t0
                        for k in use:
                            use[k] += u1[k] - u0[k]
                if dt > 0:
                    parts = ", ".join(f"{k} {100 * v / dt:.1f} %" for k, v in use.items())
                    print(f"   {label} ({dt:.1f} s wall): {100 * sum(use.values()) / dt:.1f} % = {parts}")
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
            p.kill()
        shutil.rmtree(tmp, ignore_errors=True)


def _wall_run(scale: float, tmp: Path) -> tuple[float, float, str, float, list[tuple[str, float]], str | None]:
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    plan = load_mission(WALL)
    opts = RunOptions(
        time_scale=scale, log_path=tmp / f"ts{scale:g}.mcap", link=False, auto_confirm=True, progress=False
    )
    sup = Supervisor(plan, opts)
    w0 = time.monotonic()
    code = asyncio.run(sup.run())
    wall = time.monotonic() - w0
    # the mission itself: from the start of the first step to the end of the last (mission clock);
    # setup and shutdown (MAVSDK's start and stop, the log) are in the whole command's figure
    exec_wall = ((sup.steps[-1].ended_s or 0.0) - (sup.steps[0].started_s or 0.0)) / scale
    steps = [(s.label, (s.ended_s or 0.0) - (s.started_s or 0.0)) for s in sup.steps]
    if code != 0:
        print(f"   FAILED: scale {scale:g} ended {code.name.lower()}: {sup.outcome_reason}")
    return wall, sup.clock.now(), code.name.lower(), exec_wall, steps, None if code == 0 else sup.outcome_reason


def bench_time_scale(quick: bool) -> None:
    print("3. wall_inspection: wall time at --time-scale 1 over wall time at --time-scale 10 (target >= 10)")
    runs10 = 1 if quick else 3  # the hold steps wait for a random turbulence to settle: take the median
    with tempfile.TemporaryDirectory() as d:
        r1 = _wall_run(1.0, Path(d))
        runs = [_wall_run(10.0, Path(d)) for _ in range(runs10)]
    w1, _m1, c1, e1, s1, why1 = r1
    failed = [r for r in runs if r[5] is not None or r[2] != "completed"]
    if why1 is not None or c1 != "completed":
        print(f"   FAILED: the scale-1 run ended {c1}: {why1} (no figure)")
        return
    print(f"   scale 1: {w1:.1f} s wall ({c1})")
    if failed:
        print(f"   FAILED: {len(failed)} of {runs10} scale-10 runs did not complete: "
              + "; ".join(f"{r[2]}: {r[5]}" for r in failed))  # fmt: skip
    tens = sorted((r for r in runs if r not in failed), key=lambda r: r[3])
    if not tens:
        print("   no speed-up: no scale-10 run completed")
        return
    w10, _m10, _c10, e10, s10, _ = tens[len(tens) // 2]
    print(f"   scale 10: {w10:.1f} s wall (median of the {len(tens)} completed of {runs10})")
    print(f"   whole command: speed-up {w1 / w10:.1f}x = {w1 / w10 / 10:.2f} of the target (setup included)")
    print(
        f"   the mission, first step's start to last step's end: {e1:.1f} s -> {e10:.2f} s wall = {e1 / e10:.2f}x "
        f"({e1 / e10 / 10:.3f} of it)"
    )
    if len(tens) > 1:
        print("   mission speed-ups of each completed scale-10 run: " + ", ".join(f"{e1 / r[3]:.2f}x" for r in tens))
    print(f"   mission time of the scale-10 run / of the scale-1 run: {e10 * 10 / e1:.3f} (the same mission: 1)")
    slow = sorted(((b - a, n, a, b) for (n, a), (_, b) in zip(s1, s10, strict=True)), reverse=True)[:4]
    print("   steps longer in mission time at scale 10: " + ", ".join(f"{n} {a:.1f}->{b:.1f} s" for _, n, a, b in slow))


SCALE_MISSIONS = {
    "wall_inspection": ROOT / "missions" / "wall_inspection.yaml",
    "slice_cycle_flight": ROOT / "missions" / "slice_cycle_flight.yaml",
    "bench_throttle": ROOT / "tests" / "supervisor" / "missions" / "bench_throttle.yaml",
    "bench_workspace": ROOT / "missions" / "bench_workspace.yaml",
    "bench_downwash": ROOT / "missions" / "bench_downwash.yaml",
}
SCALE_1_UP_TO_S = 120.0  # missions estimated at most this long are also run at scale 1 for the reference


def _scale_run(path: Path, scale: float, tmp: Path) -> tuple[str, str | None, list[tuple[str, str]], float]:
    """One run: (outcome, reason, [(step label, status)], wall seconds)."""
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    plan = load_mission(path)
    opts = RunOptions(time_scale=scale, log_path=tmp / f"s{scale:g}-{time.monotonic_ns()}.mcap", link=False,
                      auto_confirm=True, progress=False)  # fmt: skip
    sup = Supervisor(plan, opts)
    w0 = time.monotonic()
    code = asyncio.run(sup.run())
    wall = time.monotonic() - w0
    steps = [(st.label, str(st.status)) for st in sup.steps]
    return code.name.lower(), None if code == 0 else sup.outcome_reason, steps, wall


@contextlib.contextmanager
def _cpu_hog(max_s: float, n: int = 1) -> Any:
    """``n`` CPU-bound processes beside the run, for at most ``max_s`` wall seconds (always killed)."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(n)]
    timers = []
    try:
        import threading

        for hog in hogs:
            timer = threading.Timer(max_s, hog.kill)
            timer.daemon = True
            timer.start()
            timers.append(timer)
        yield hogs
    finally:
        for timer in timers:
            timer.cancel()
        for hog in hogs:
            hog.kill()
            hog.wait()


def bench_scales(
    missions: list[str], scales: list[float], all_scales: bool, hog_max_s: float, hogs: int = 1, repeats: int = 1
) -> None:
    """The highest scale that holds per mission, quiet and loaded (see the module docstring)."""
    from tiltx_mission.mission.plan import load_mission

    print("4. highest --time-scale that holds (completed, the same step sequence as at scale 1, in every one of "
          f"{repeats} run(s)), quiet and with {hogs} CPU hog process(es) for the first {hog_max_s:g} s of "
          f"each run ({os.cpu_count()} cores)")  # fmt: skip
    order = sorted(scales) if all_scales else sorted(scales, reverse=True)
    summary: list[str] = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name in missions:
            path = SCALE_MISSIONS[name]
            plan = load_mission(path)
            expected = [(st.label, "done") for st in plan.steps]
            estimate = sum(st.estimate_s for st in plan.steps)
            ref = "the plan (every step done)"
            if estimate <= SCALE_1_UP_TO_S:
                outcome, reason, steps1, wall1 = _scale_run(path, 1.0, tmp)
                if outcome != "completed" or steps1 != expected:
                    print(f"   {name}: FAILED at scale 1 ({outcome}: {reason}); no reference")
                    continue
                ref = f"the scale-1 run ({wall1:.0f} s wall)"
            print(f"   {name} (~{estimate / 60:.0f} min of mission; reference: {ref})")
            for loaded in (False, True):
                best: float | None = None
                for scale in order:
                    label = "loaded" if loaded else "quiet "
                    held = 0
                    for k in range(repeats):
                        hog = _cpu_hog(hog_max_s, hogs) if loaded else contextlib.nullcontext()
                        with hog:
                            outcome, reason, steps, wall = _scale_run(path, scale, tmp)
                        if outcome == "completed" and steps == expected:
                            held += 1
                            print(f"     {label} scale {scale:4g} run {k + 1}/{repeats}: holds ({wall:.1f} s wall, "
                                  f"{len(steps)} steps done)")  # fmt: skip
                        else:
                            done = sum(1 for s in steps if s[1] == "done")
                            print(f"     {label} scale {scale:4g} run {k + 1}/{repeats}: FAILED {outcome}: {reason} "
                                  f"({done}/{len(expected)} steps done, {wall:.1f} s wall)")  # fmt: skip
                    if held == repeats:
                        best = scale if best is None else max(best, scale)
                        if not all_scales:
                            break
                summary.append(f"{name} {'loaded' if loaded else 'quiet'}: "
                               + (f"{best:g}" if best is not None else f"none of {order}"))  # fmt: skip
    print("   highest scale that holds: " + "; ".join(summary))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one reaction run and one scale-10 run only")
    ap.add_argument(
        "--only", choices=("reaction", "cpu", "time-scale", "scales"), action="append", help="run only these parts"
    )
    ap.add_argument(
        "--missions",
        default="wall_inspection,slice_cycle_flight,bench_throttle",
        help=f"part 4: comma-separated, of {', '.join(SCALE_MISSIONS)} (the bench missions take minutes at scale 50)",
    )
    ap.add_argument("--scales", default="4,8,10,20,50", help="part 4: the scales to try")
    ap.add_argument(
        "--all-scales", action="store_true", help="part 4: try every scale, not only down to one that holds"
    )
    ap.add_argument("--hog-max-s", type=float, default=60.0, help="part 4: the CPU hog runs at most this long per run")
    ap.add_argument("--hogs", type=int, default=1, help="part 4: CPU hog processes beside a loaded run (default 1)")
    ap.add_argument("--repeats", type=int, default=1, help="part 4: runs per scale; a scale holds when all do")
    args = ap.parse_args()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    print(f"cores: {os.cpu_count()}  python {sys.version.split()[0]}")
    only = set(args.only or ("reaction", "cpu", "time-scale"))
    if "reaction" in only:
        bench_reaction(args.quick)
    if "cpu" in only:
        bench_cpu(args.quick)
    if "time-scale" in only:
        bench_time_scale(args.quick)
    if "scales" in only:
        names = [m.strip() for m in args.missions.split(",") if m.strip()]
        unknown = [m for m in names if m not in SCALE_MISSIONS]
        if unknown:
            ap.error(f"--missions: unknown {unknown}; choose from {list(SCALE_MISSIONS)}")
        bench_scales(
            names,
            [float(x) for x in args.scales.split(",")],
            args.all_scales,
            args.hog_max_s,
            hogs=args.hogs,
            repeats=args.repeats,
        )


if __name__ == "__main__":
    main()
