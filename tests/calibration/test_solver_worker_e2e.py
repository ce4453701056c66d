"""End to end: a run has one worker process for the calibrated model's statics
(``Supervisor.solver_process``). A run on a calibrated profile that both corrects a tip in closed
loop and plans an insertion line at run time uses one worker (started at bring-up, before the
closed-loop step, since the plan has one), and leaves no process behind; a run on the default
profile (constant curvature) starts none.

The worker processes are watched from outside, in ``/proc`` (the run is ``tiltx-mission run`` in a
subprocess): every child that multiprocessing's ``spawn`` started, and when it was first seen
relative to the run's progress lines."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.flightlog import read_typed
from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.profile import default_profile

# serial: the emulated bench's frames at --time-scale 4 (see test_tip_closed_loop_e2e.py)
pytestmark = [pytest.mark.serial, pytest.mark.slow]

MISSIONS = Path(__file__).parent / "missions"
if not Path("/proc/self/task").is_dir():  # pragma: no cover
    pytest.skip("the worker processes are watched in /proc (Linux)", allow_module_level=True)


def _spawned_children(pid: int) -> set[int]:
    """The children of ``pid`` that multiprocessing's spawn started (not MAVSDK's server, not
    multiprocessing's resource tracker)."""
    out: set[int] = set()
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tasks:
        try:
            kids = Path(f"/proc/{pid}/task/{t}/children").read_text().split()
        except OSError:
            continue
        for k in kids:
            try:
                cmd = Path(f"/proc/{k}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmd:
                out.add(int(k))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@dataclass
class Watched:
    returncode: int
    stdout: list[str]
    first_seen: dict[int, int] = field(default_factory=dict)
    """worker pid -> how many stdout lines the run had printed when it was first seen"""


def _run_watched(tmp_path: Path, mission: Path, *extra: str) -> tuple[Watched, Path]:
    log = tmp_path / "run.mcap"
    cmd = [sys.executable, "-m", "tiltx_mission", "run", str(mission), "--auto-confirm", "--time-scale", "4",
           "--log", str(log), "--no-link", *extra]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    w = Watched(returncode=-1, stdout=[])
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            n = len(w.stdout)
            for k in _spawned_children(proc.pid):
                w.first_seen.setdefault(k, n)
            time.sleep(0.005)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            w.stdout.append(line.rstrip("\n"))
        w.returncode = proc.wait(timeout=180)
    finally:
        done.set()
        watcher.join()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return w, log


def _line_index(lines: list[str], text: str) -> int:
    return next(i for i, s in enumerate(lines) if text in s)


def _gone(pids: set[int], within_s: float = 5.0) -> bool:
    deadline = time.monotonic() + within_s
    while any(_alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_a_calibrated_run_corrects_the_tip_and_plans_a_line_in_one_worker_started_before_the_step(
    tmp_path: Path,
) -> None:
    p = default_profile()
    # the calibrated model a little softer than the emulated bench's arm: the tip needs a correction
    sim = p.sim_arm.model_copy(update={"backbone_ei_n_mm2": 1700.0})
    cal = write_profile(p.model_copy(update={"name": "shipped-arm-softer", "calibrated": True, "sim_arm": sim}),
                        tmp_path / "cal.yaml")  # fmt: skip
    w, log = _run_watched(tmp_path, MISSIONS / "bench_tip_then_insert.yaml", "--profile", str(cal))
    assert w.returncode == 0, "\n".join(w.stdout)
    assert not audit_file(log).violations
    events = [x.msg for x in read_typed(log) if x.topic == "/mission/events"]
    corrections = [e for e in events if e.kind == "tip_correction"]
    assert len(corrections) >= 2, [e.message for e in events]  # measured, corrected (in the worker), measured
    ins = [e.data for e in events if e.kind == "insertion_model"]
    assert [d["line_from"] for d in ins] == ["process"], ins  # the arm left the plan's line start
    # one worker process for the run, the correction's and the line's
    assert len(w.first_seen) == 1, (w.first_seen, "\n".join(w.stdout))
    ((pid, seen_at),) = w.first_seen.items()
    # started at bring-up: before the closed-loop step began (not at it)
    assert seen_at <= _line_index(w.stdout, "step 2/5 tip target ..."), (seen_at, "\n".join(w.stdout))
    assert _gone({pid}), f"worker process {pid} left behind after the run"


def test_a_default_profile_run_with_a_closed_loop_target_starts_no_worker(tmp_path: Path) -> None:
    w, log = _run_watched(tmp_path, MISSIONS / "bench_tip_closed_loop.yaml")
    assert w.returncode == 0, "\n".join(w.stdout)
    events = [x.msg for x in read_typed(log) if x.topic == "/mission/events"]
    assert any(e.kind == "tip_correction" for e in events)  # the closed loop ran (on the loop: closed form)
    assert w.first_seen == {}, w.first_seen
