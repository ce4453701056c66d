"""Randomized fault campaigns (issue 16): many missions with random fault schedules, every log audited.

For each run ``i`` a generator seeded with ``(SEED, i)`` draws a mission, one to three faults of
any kind — the simulated vehicle's (``tiltx_mission/vehicle/sim/faults.py``), the servo
emulator's with a servo role (``tiltx_mission/servo/emulator/faults.py``), the supervisor's
(loop stall, operator abort, pause, resume, confirm) — each at ``@step=KIND+OFFSET`` (or
``@step=N+OFFSET`` for a later step of a kind the mission repeats) with an offset inside the
step's estimated duration (``PlanStep.estimate_s``), and how the operator answers the mission's
confirms: ``auto`` (``--auto-confirm``), ``late`` (an ``operator-confirm`` fault some seconds into
each confirm) or ``missing`` (no confirm at all; the operator gives up and aborts some seconds
later). A pause is followed by its resume in the same step. The draw is a ``tiltx-mission run``
command: the campaign runs it (``python -m tiltx_mission run ... --no-link --log DIR/run-i.mcap``,
``J`` at a time, stdin closed, a per-run timeout), audits its flight log
(``tiltx_mission.flightlog.audit``), prints a line per run, then the summary: runs, audited runs
per minute of wall time, outcomes by exit code, failsafe decisions by rule, violations by
invariant, and for each run that violated an invariant, crashed (exit 6), hung (timeout) or left
no readable log, its index, the seed and the exact command to reproduce it.

    nice -n 5 .venv/bin/python benchmarks/fault_campaign.py --runs 500 --seed 16 --time-scale 4 --jobs 2

Exit status: 0 when every run is clean, 1 when any run violated an invariant, crashed, hung or
left no readable log. Logs of clean runs are deleted unless ``--keep``; the others stay in
``--out`` with the run's stdout and stderr beside them.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import os
import random
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from tiltx_mission.profile import SERVO_ROLES  # noqa: E402
from tiltx_mission.servo.emulator.faults import KINDS as SERVO_KINDS  # noqa: E402
from tiltx_mission.supervisor.faults import SUPERVISOR_KINDS  # noqa: E402
from tiltx_mission.vehicle.sim.faults import FAULT_KINDS as VEHICLE_KINDS  # noqa: E402

MISSIONS: tuple[str, ...] = (
    "tests/supervisor/missions/short_flight.yaml",
    "tests/supervisor/missions/short_goto.yaml",
    "missions/wall_inspection.yaml",
    "missions/slice_cycle_flight.yaml",
    "tests/supervisor/missions/bench_throttle.yaml",
)
"""The missions a campaign draws from, relative to the repository's root."""

ALL_KINDS: tuple[str, ...] = (*VEHICLE_KINDS, *SERVO_KINDS, *SUPERVISOR_KINDS)
"""Every fault kind ``run --fault`` knows; each draw picks among them uniformly."""

CONFIRM_MODES = ("auto", "late", "missing")
EXIT_NAMES = {0: "completed", 2: "setup error", 3: "aborted", 4: "failsafe", 5: "step failed", 6: "internal error"}
TIMEOUT = -1  # the outcome of a run that did not end within its timeout
NO_LOG = "no readable log"
PILOT_MODES = ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "HOLD", "LAND", "RTL")
ACK_COMMANDS = ("", "ARM", "TAKEOFF", "LAND", "SET_MODE", "REPOSITION")


# ============================================================================ the generator


@dataclass(frozen=True)
class StepRef:
    """What the generator needs of one plan step."""

    number: int  # 1-based, as ``@step=N`` counts
    kind: str
    estimate_s: float
    first_of_kind: bool
    needs_confirm: bool  # the step waits for an operator confirm


@functools.cache
def mission_steps(mission: str) -> tuple[StepRef, ...]:
    """The steps of ``mission`` (a path relative to the repository's root), from its plan."""
    from tiltx_mission.mission.plan import load_mission

    plan = load_mission(ROOT / mission)
    bench = plan.mission.bench
    rc_throttle = bench is not None and bench.throttle_method == "operator_rc"
    seen: set[str] = set()
    out = []
    for s in plan.steps:
        out.append(
            StepRef(
                s.index + 1,
                s.kind,
                float(s.estimate_s),
                s.kind not in seen,
                s.kind == "confirm" or (s.kind == "throttle" and rc_throttle),
            )
        )
        seen.add(s.kind)
    return tuple(out)


@dataclass(frozen=True)
class Draw:
    """One run of a campaign: the mission, its ``--fault`` specs, how the confirms are answered."""

    seed: int
    index: int
    mission: str
    faults: tuple[str, ...]
    confirm: str  # auto, late, missing (see CONFIRM_MODES)

    @property
    def auto_confirm(self) -> bool:
        return self.confirm == "auto"

    def run_args(self, time_scale: float, log: str | os.PathLike[str]) -> list[str]:
        """The arguments of ``tiltx-mission run`` for this draw."""
        args = [self.mission, "--time-scale", f"{time_scale:g}", "--no-link"]
        if self.auto_confirm:
            args.append("--auto-confirm")
        for f in self.faults:
            args += ["--fault", f]
        return [*args, "--log", str(log)]

    def argv(self, time_scale: float, log: str | os.PathLike[str]) -> list[str]:
        """The subprocess the campaign runs (this interpreter, ``-m tiltx_mission run``)."""
        return [sys.executable, "-m", "tiltx_mission", "run", *self.run_args(time_scale, log)]

    def command(self, time_scale: float, log: str | os.PathLike[str] = "run.mcap") -> str:
        """The command that reproduces this run, to paste in a shell at the repository's root."""
        return shlex.join(["tiltx-mission", "run", *self.run_args(time_scale, log)])


def _r(x: float) -> str:
    return f"{round(x, 1):g}"


def _offset(rng: random.Random, step: StepRef) -> float:
    """An offset inside the step's estimated duration (a confirm, estimated at 0 s, waits for
    its answer: a few seconds)."""
    return rng.uniform(0.0, step.estimate_s if step.estimate_s > 0 else 5.0)


def _when(step: StepRef, offset: float) -> str:
    ref = step.kind if step.first_of_kind else str(step.number)
    return f"@step={ref}+{_r(offset)}"


def fault_args(rng: random.Random, kind: str) -> str:
    """``KIND[:ARGS]`` with sensible random arguments for ``kind``."""
    role = rng.choice(SERVO_ROLES)
    u = rng.uniform
    table: dict[str, Callable[[], str]] = {
        # vehicle
        "deny-arm": lambda: "",
        "allow-arm": lambda: "",
        "gps-loss": lambda: rng.choice(["", _r(u(0.5, 8.0))]),
        "gps-restore": lambda: "",
        "battery": lambda: f"{u(0.05, 0.6):.2f}",
        "battery-drain": lambda: f"{u(0.002, 0.03):.3f}",
        "link-drop": lambda: _r(u(0.3, 6.0)),
        "pilot-mode": lambda: rng.choice(PILOT_MODES),
        "slow-acks": lambda: _r(u(0.1, 2.0)),
        "no-acks": lambda: rng.choice(ACK_COMMANDS),
        "acks": lambda: "",
        "force": lambda: ",".join(_r(u(-6.0, 6.0)) for _ in range(3)),
        "wind": lambda: ",".join(_r(u(-4.0, 4.0)) for _ in range(3)),
        "gusts": lambda: _r(u(0.1, 2.5)),
        # servos (a role, and a value where the kind needs one)
        "unplug": lambda: role,
        "replug": lambda: role,
        "noreply": lambda: role,
        "corrupt": lambda: rng.choice([f"{role}:{u(0.02, 0.5):.2f}", f"{u(0.02, 0.3):.2f}"]),
        "overload": lambda: role,
        "overheat": lambda: role,
        "low_voltage": lambda: rng.choice(["", role]),
        "stall": lambda: role,
        "load": lambda: f"{role}:{u(0.05, 1.5):.2f}",
        "clear": lambda: rng.choice(["", role]),
        # supervisor
        "loop-stall": lambda: _r(u(0.2, 2.5)),
        "operator-abort": lambda: "",
        "operator-pause": lambda: "",
        "operator-resume": lambda: "",
        "operator-confirm": lambda: "",
    }
    args = table[kind]()
    return kind + (":" + args if args else "")


def draw(seed: int, index: int, missions: Sequence[str] = MISSIONS) -> Draw:
    """Run ``index`` of the campaign ``seed``: the same arguments give the same draw, in any
    process (the generator is seeded with the string ``"SEED:INDEX"``)."""
    rng = random.Random(f"{seed}:{index}")
    mission = rng.choice(list(missions))
    steps = mission_steps(mission)
    faults: list[str] = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(ALL_KINDS)
        step = rng.choice(steps)
        off = _offset(rng, step)
        faults.append(fault_args(rng, kind) + _when(step, off))
        if kind == "operator-pause":  # the operator comes back (a pause with no resume waits forever)
            faults.append("operator-resume" + _when(step, off + rng.uniform(0.5, 8.0)))
    confirms = [s for s in steps if s.needs_confirm]
    confirm = rng.choice(CONFIRM_MODES) if confirms else rng.choice(("auto", "late"))
    if confirm == "late":
        for s in confirms:
            faults.append("operator-confirm" + _when(s, rng.uniform(1.0, 15.0)))
    elif confirm == "missing":
        # nobody confirms the first prompt; the operator gives up and aborts
        faults.append("operator-abort" + _when(confirms[0], rng.uniform(1.0, 15.0)))
    return Draw(seed, index, mission, tuple(faults), confirm)


# ============================================================================ running


@dataclass
class Result:
    draw: Draw
    code: int  # exit code, or TIMEOUT
    wall_s: float
    log: Path
    violations: list[str] = field(default_factory=list)  # "RULE: message"
    rules: list[str] = field(default_factory=list)  # the invariants violated (one per violation)
    decisions: list[str] = field(default_factory=list)  # the failsafe decisions' rules
    fired: int = 0  # faults injected (a fault due after the mission's end never fires)
    unreadable: str | None = None  # why the log could not be audited
    audit_text: str = ""

    @property
    def outcome(self) -> str:
        if self.code == TIMEOUT:
            return "timeout"
        return f"exit {self.code} ({EXIT_NAMES.get(self.code, '?')})"

    @property
    def finding(self) -> bool:
        """A violation, an internal error, a hang or no readable log."""
        return bool(self.violations) or self.code in (6, TIMEOUT) or self.unreadable is not None


def audit_log(path: Path) -> tuple[list[str], list[str], list[str], int, str]:
    """Audit one log (as ``audit_file`` does); returns (violations as text, violated rules, the
    rules of its safety decisions, how many faults were injected, the audit's report)."""
    from tiltx_mission.flightlog.audit import audit_file_records

    report, records = audit_file_records(path)
    decisions = [str(r.data.get("rule")) for r in records if r.topic == "/safety/decisions"]
    fired = sum(1 for r in records if r.topic == "/mission/events" and r.data.get("kind") == "fault_injected")
    return (
        [f"{v.rule}: {v.line()}" for v in report.violations],
        [v.rule for v in report.violations],
        decisions,
        fired,
        report.format(verbose=False),
    )


def run_one(d: Draw, out: Path, time_scale: float, timeout_s: float) -> Result:
    """Run the draw's mission in a subprocess, audit its log."""
    log = out / f"run-{d.index}.mcap"
    with contextlib.suppress(FileNotFoundError):
        log.unlink()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.monotonic()
    with open(out / f"run-{d.index}.out", "w") as fout:
        proc = subprocess.Popen(
            d.argv(time_scale, log),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=fout,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # its own process group: a hung run is stopped with its children
        )
        try:
            code = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            code = TIMEOUT
            _stop(proc)
    res = Result(d, code, time.monotonic() - t0, log)
    if not log.exists():
        res.unreadable = "no log file"
        return res
    try:
        res.violations, res.rules, res.decisions, res.fired, res.audit_text = audit_log(log)
    except Exception as exc:  # FlightLogError: not a readable MCAP file
        res.unreadable = f"{type(exc).__name__}: {exc}"
    return res


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGINT (an operator abort), then SIGKILL to the process group."""
    for sig, wait in ((signal.SIGINT, 15.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_campaign(
    draws: Sequence[Draw],
    out: Path,
    *,
    time_scale: float,
    jobs: int,
    timeout_s: float,
    keep: bool = False,
    progress: Callable[[Result, int], None] | None = None,
) -> list[Result]:
    """Run the draws ``jobs`` at a time; each finished run is passed to ``progress`` (with how
    many have finished) as it ends. Logs and outputs of runs that are not findings are deleted
    unless ``keep``."""
    out.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    lock = threading.Lock()

    def one(d: Draw) -> Result:
        r = run_one(d, out, time_scale, timeout_s)
        if not r.finding and not keep and r.code != 2:  # a setup error's output is kept, to look at
            for p in (r.log, out / f"run-{d.index}.out"):
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        with lock:
            results.append(r)
            if progress is not None:
                progress(r, len(results))
        return r

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(one, draws))
    return sorted(results, key=lambda r: r.draw.index)


# ============================================================================ report


def line(r: Result, done: int, total: int) -> str:
    w = len(str(total))
    verdict = (
        f"NO LOG ({r.unreadable})"
        if r.unreadable
        else (f"{len(r.violations)} violation(s): {', '.join(sorted(set(r.rules)))}" if r.violations else "clean")
    )
    dec = f"  decisions: {', '.join(dict.fromkeys(r.decisions))}" if r.decisions else ""
    return (
        f"[{done:>{w}}/{total}] run {r.draw.index:<{w}} {Path(r.draw.mission).stem:<19} {r.outcome:<22} "
        f"{r.wall_s:6.1f} s  {verdict}{dec}"
    )


def summary(results: Sequence[Result], *, seed: int, time_scale: float, wall_s: float, out: Path) -> str:
    n = len(results)
    rpm = n / (wall_s / 60.0) if wall_s > 0 else 0.0
    lines = [
        "",
        f"campaign: seed {seed}, {n} runs at --time-scale {time_scale:g}, {wall_s / 60:.1f} min wall: "
        f"{rpm:.2f} audited runs per minute",
    ]
    scheduled = sum(len(r.draw.faults) for r in results)
    lines.append(
        f"faults: {sum(r.fired for r in results)} injected of {scheduled} scheduled (the others were due after the run ended, or at a step it never reached)"
    )
    outcomes = collections.Counter(r.outcome for r in results)
    lines.append("outcomes: " + ", ".join(f"{k}: {v}" for k, v in sorted(outcomes.items())))
    decisions = collections.Counter(rule for r in results for rule in dict.fromkeys(r.decisions))
    lines.append(
        "failsafe decisions (runs with at least one): "
        + (", ".join(f"{k}: {v}" for k, v in decisions.most_common()) or "none")
    )
    by_rule = collections.Counter(rule for r in results for rule in r.rules)
    runs_by_rule = collections.Counter(rule for r in results for rule in set(r.rules))
    lines.append(
        "violations by invariant: "
        + (", ".join(f"{k}: {v} in {runs_by_rule[k]} run(s)" for k, v in by_rule.most_common()) or "none")
    )
    crashed = [r for r in results if r.code == 6]
    hung = [r for r in results if r.code == TIMEOUT]
    nolog = [r for r in results if r.unreadable]
    setup = [r for r in results if r.code == 2]
    lines.append(
        f"internal errors (exit 6): {len(crashed)}; timeouts (hangs): {len(hung)}; no readable log: {len(nolog)}"
    )
    if setup:  # not a safety finding (the simulators did not start, the tree was being edited ...)
        lines.append(
            f"setup errors (exit 2): {len(setup)}, outputs kept: "
            + ", ".join(str(out / f"run-{r.draw.index}.out") for r in setup)
        )
    bad = [r for r in results if r.finding]
    if bad:
        lines.append("")
        lines.append(f"findings ({len(bad)} runs; logs and outputs in {out}):")
        for r in bad:
            what = []
            if r.violations:
                what.append("violations: " + ", ".join(sorted(set(r.rules))))
            if r.code == 6:
                what.append("internal error (exit 6)")
            if r.code == TIMEOUT:
                what.append("timeout")
            if r.unreadable:
                what.append(f"no readable log ({r.unreadable})")
            lines.append(f"  run {r.draw.index} (seed {seed}, --only {r.draw.index}): {r.outcome}; {'; '.join(what)}")
            for v in r.violations:
                lines.append(f"      {v}")
            lines.append(f"      reproduce: {r.draw.command(time_scale, r.log)}")
    else:
        lines.append("no findings: every run's log audited clean")
    return "\n".join(lines)


def _revision() -> str:
    """The checkout's commit, with '+changes' when the working tree differs from it."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True)
    except OSError:
        return "unknown"
    return rev.stdout.strip() + ("+changes" if dirty.stdout.strip() else "") if rev.returncode == 0 else "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=30, help="how many runs (default 30)")
    ap.add_argument("--seed", type=int, default=16, help="the campaign's seed (default 16)")
    ap.add_argument("--time-scale", type=float, default=4.0, help="run --time-scale (default 4)")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    ap.add_argument("--missions", nargs="+", default=list(MISSIONS), help="mission files (relative to the repo root)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the logs (default: a new temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the logs of clean runs too")
    ap.add_argument("--start", type=int, default=0, help="index of the first run (default 0)")
    ap.add_argument("--only", type=int, nargs="+", default=None, help="run only these indices of the campaign")
    ap.add_argument("--timeout", type=float, default=None, help="per-run timeout, wall s (default 60 + 600 / scale)")
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    a = ap.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp(prefix="fault-campaign-"))
    indices = a.only if a.only is not None else list(range(a.start, a.start + a.runs))
    draws = [draw(a.seed, i, a.missions) for i in indices]
    if a.dry_run:
        for d in draws:
            print(f"run {d.index}: {d.command(a.time_scale, out / f'run-{d.index}.mcap')}")
        return 0
    timeout_s = a.timeout if a.timeout is not None else 60.0 + 600.0 / a.time_scale
    print(
        f"fault campaign: seed {a.seed}, {len(draws)} runs, --time-scale {a.time_scale:g}, {a.jobs} at a time, "
        f"code {_revision()}, "
        f"timeout {timeout_s:.0f} s per run, logs in {out}",
        flush=True,
    )
    t0 = time.monotonic()
    results = run_campaign(
        draws,
        out,
        time_scale=a.time_scale,
        jobs=a.jobs,
        timeout_s=timeout_s,
        keep=a.keep,
        progress=lambda r, n: print(line(r, n, len(draws)), flush=True),
    )
    wall = time.monotonic() - t0
    print(summary(results, seed=a.seed, time_scale=a.time_scale, wall_s=wall, out=out), flush=True)
    return 1 if any(r.finding for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
