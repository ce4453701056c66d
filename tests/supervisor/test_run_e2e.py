"""End to end on the simulators: `tiltx-mission run` with the real MAVSDK core (UDP) and the real
dynamixel-sdk (pty) against the built-in vehicle and servo emulator; assertions read the log."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from supervisor_helpers import ROOT, SHORT, RunResult, audit_log, run_mission

from tiltx_mission.flightlog import read_log, read_typed

# serial: its runs' wall-clock timing is asserted (the publish period's 99th percentile, a SIGKILL losing
# at most 200 ms, a retract within one servo tick): it runs alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

WALL = ROOT / "missions" / "wall_inspection.yaml"


@pytest.fixture(scope="module")
def wall_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return run_mission(tmp_path_factory.mktemp("wall"), WALL, "--time-scale", "6")


def test_wall_inspection_completes(wall_run: RunResult) -> None:
    r = wall_run
    assert r.code == 0, r.stdout + r.stderr
    assert "run ended: completed (exit 0)" in r.stdout
    assert str(r.log) in r.stdout  # the log path is printed
    assert "servo state read: fast sync read (read_mode auto in the profile)" in r.stdout
    kinds = r.kinds()
    assert kinds[0] == "connected" or "mission_started" in kinds
    ended = [e for e in r.events() if e.kind == "mission_ended"]
    assert ended and ended[-1].data["outcome"] == "completed"
    done = [e.data["kind"] for e in r.events() if e.kind == "step_done"]
    assert done == [
        "preflight", "arm", "takeoff", "hold", "approach", "hold", "confirm", "tilt", "extend", "insert",
        "dwell", "retract", "stow", "goto", "land",
    ]  # fmt: skip
    assert not [r_ for r_ in r.records("/safety/decisions")]


def test_no_arm_move_started_outside_the_hold_tolerance(wall_run: RunResult) -> None:
    starts = [e for e in wall_run.events() if e.kind == "manipulator_move_started"]
    assert [e.data["kind"] for e in starts] == ["tilt", "extend", "insert", "retract", "stow"]
    for e in starts:
        assert e.data["in_air"] is True
        assert e.data["stable"] is True
        assert e.data["hold_distance_m"] is not None
        assert e.data["hold_distance_m"] <= e.data["hold_tolerance_m"], e.data


def test_the_tip_went_through_the_conduit(wall_run: RunResult) -> None:
    """During the dwell the tip (FK of the measured servo angles, in local NED) is inside the
    conduit: past its mouth by about the insertion depth, on its axis within the hold accuracy."""
    events = wall_run.events()
    t0 = next(e.t_s for e in events if e.kind == "step_started" and e.data["kind"] == "dwell")
    t1 = next(e.t_s for e in events if e.kind == "step_done" and e.data["kind"] == "dwell")
    tips = [
        r.msg.tip_position_ned_m
        for r in wall_run.records("/manipulator/state")
        if t0 <= r.msg.t_s <= t1 and r.msg.tip_position_ned_m is not None
    ]
    assert len(tips) > 5
    tip = np.mean(np.asarray(tips), axis=0)
    # the conduit: mouth at N 4.0 E 0.0 D -2.0, running north; depth 45 mm
    assert tip[0] == pytest.approx(4.045, abs=0.15)
    assert math.hypot(tip[1], tip[2] + 2.0) < 0.2


def test_state_records_come_at_the_publish_period(wall_run: RunResult) -> None:
    """Vehicle, manipulator and servo states are written together (one snapshot, the one the
    safety rules judged) at the publish period: 0.1 s of mission time, but at most 50 Hz of wall
    time, so 0.12 s of mission time at this run's scale 6."""
    from tiltx_mission.supervisor.supervisor import PUBLISH_MIN_WALL_S, PUBLISH_PERIOD_S

    period = max(PUBLISH_PERIOD_S, PUBLISH_MIN_WALL_S * 6)
    times = {
        topic: [x.msg.t_s for x in wall_run.records(topic)]
        for topic in ("/vehicle/state", "/manipulator/state", "/servo/states")
    }
    assert times["/vehicle/state"] == times["/manipulator/state"] == times["/servo/states"]
    gaps = np.diff(times["/vehicle/state"])
    assert len(gaps) > 200
    assert np.median(gaps) == pytest.approx(period, rel=0.15)
    assert np.percentile(gaps, 99) < 3 * period, np.round(np.sort(gaps)[-10:], 3)


def test_log_has_every_channel_and_closes(wall_run: RunResult) -> None:
    topics = {r.topic for r in read_log(wall_run.log)}
    for t in ("/vehicle/state", "/manipulator/state", "/servo/states", "/mission/progress", "/mission/events"):
        assert t in topics
    info = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "log", "info", str(wall_run.log)], capture_output=True, text=True
    )
    assert info.returncode == 0
    assert "completed" in info.stdout


def test_time_scale_runs_faster_than_real_time(wall_run: RunResult) -> None:
    """The mission's own clock (t_s) against the wall clock (log_time) over the whole run."""
    recs = list(read_log(wall_run.log))
    timed = [r for r in recs if r.t_s is not None]
    mission_s = timed[-1].t_s - timed[0].t_s
    wall_s = (timed[-1].log_time_ns - timed[0].log_time_ns) / 1e9
    assert mission_s / wall_s > 3.0  # asked for 6; the mission is not faster than asked
    assert mission_s / wall_s < 6.5


class _Run:
    """``run`` of the short mission in a subprocess, its output read as it comes (one thread per
    stream): a test waits for the line the run prints when something happens (the event itself,
    not a poll of the growing log)."""

    def __init__(self, log: Path, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tiltx_mission", "run", str(SHORT), "--log", str(log), "--no-link",
             "--auto-confirm", "--time-scale", "4", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
        self._out: list[str] = []
        self._err: list[str] = []
        self._closed = 0  # streams at their end
        self._cond = threading.Condition()
        self._readers = [
            threading.Thread(target=self._read, args=(stream, lines), daemon=True)
            for stream, lines in ((self.proc.stdout, self._out), (self.proc.stderr, self._err))
        ]
        for t in self._readers:
            t.start()

    def _read(self, stream: Any, lines: list[str]) -> None:
        for line in stream:
            with self._cond:
                lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._closed += 1
            self._cond.notify_all()

    def wait_for_line(self, pattern: str, timeout: float) -> None:
        """Until the run prints a line matching ``pattern`` (a regular expression); fails if it
        ends, or prints none within ``timeout`` s."""
        seen, found = 0, False

        def printed() -> bool:
            nonlocal seen, found
            found = found or any(re.search(pattern, line) for line in self._out[seen:])
            seen = len(self._out)
            return found or self._closed == 2

        with self._cond:
            self._cond.wait_for(printed, timeout)
            if not found:
                raise AssertionError(f"no line /{pattern}/ within {timeout} s: {''.join(self._out + self._err)}")

    def finish(self, timeout: float) -> tuple[str, str]:
        """Wait for the end of the run: what it printed (stdout, stderr)."""
        self.proc.wait(timeout)
        for t in self._readers:
            t.join(timeout)
        return "".join(self._out), "".join(self._err)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.finish(30)


STEP_DWELL = r"step \d+/\d+ dwell \.\.\.$"  # what the run prints when its dwell step starts
RETRACT_STARTED = "failsafe: retracting the arm to stow"  # ... and when the failsafe's retract starts


def test_sigint_is_an_operator_abort(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    run = _Run(log)
    try:
        run.wait_for_line(STEP_DWELL, 120)
        run.proc.send_signal(signal.SIGINT)
        out, err = run.finish(timeout=120)
    finally:
        run.kill()
    assert run.proc.returncode == 3, out + err
    decisions = [r.msg for r in read_typed(log) if r.topic == "/safety/decisions"]
    assert decisions[0].rule == "operator_abort"
    kinds = [r.msg.kind for r in read_typed(log) if r.topic == "/mission/events"]
    assert kinds.index("failsafe_retract_started") < kinds.index("failsafe_retract_done")
    audit_log(log)


def test_ctrl_c_during_the_failsafe_retract_lets_it_finish(tmp_path: Path) -> None:
    """Ctrl-C while the failsafe retracts: refused (logged, printed), the retract and the
    vehicle action go on, the run ends as the failsafe (exit 4), not as an abort."""
    log = tmp_path / "run.mcap"
    run = _Run(log, "--fault", "battery:0.2@step=dwell+1")
    try:
        run.wait_for_line(RETRACT_STARTED, 120)
        run.proc.send_signal(signal.SIGINT)
        out, err = run.finish(timeout=120)
    finally:
        run.kill()
    assert run.proc.returncode == 4, out + err
    assert "the failsafe is under way and goes on" in out
    events = [r.msg for r in read_typed(log) if r.topic == "/mission/events"]
    kinds = [e.kind for e in events]
    refused = [e for e in events if e.kind == "command_abort"]
    assert refused and "refused" in refused[0].message and "the failsafe goes on" in refused[0].message
    assert kinds.index("failsafe_retract_started") < kinds.index("failsafe_retract_done")
    assert kinds.index("failsafe_retract_done") < kinds.index("failsafe_vehicle_action")
    audit_log(log)


def test_sigkill_loses_at_most_200_ms(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    run = _Run(log)
    try:
        run.wait_for_line(STEP_DWELL, 120)
        kill_ns = time.time_ns()
        run.proc.send_signal(signal.SIGKILL)
        run.finish(timeout=30)
    finally:
        run.kill()
    recs = list(read_log(log))  # the torn file reads up to its last complete record
    assert recs
    last = max(r.log_time_ns for r in recs)
    assert 0 <= (kill_ns - last) / 1e6 <= 200.0
    topics = {r.topic for r in recs}
    assert "/vehicle/state" in topics and "/manipulator/state" in topics
    report = audit_log(log, allow={"log_complete"})  # torn on purpose; every other invariant holds
    assert [v.rule for v in report.violations] == ["log_complete"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vehicle", "udp://:14540"], "vehicle URL"),
        (["--servos", "/dev/ttyUSB9", "--time-scale", "3"], "--time-scale works only with the simulators"),
        (["--fault", "explode:3"], "unknown fault"),
        (["--fault", "overload:tendon9"], "fault"),
        (["--fault", "overload:tilt@step=conduit"], "no 'conduit' step"),
        (["--vehicle", "udpin://127.0.0.1:9"], "--confirm-real-hardware"),
        # each fault needs its own simulator: a vehicle fault the simulated vehicle, a servo fault the emulator
        (
            ["--vehicle", "udpin://127.0.0.1:9", "--confirm-real-hardware", "--fault", "battery:0.2@5"],
            "injects into the simulated vehicle",
        ),
        (["--servos", "/dev/ttyUSB9", "--fault", "overload:tilt@5"], "injects into the servo emulator"),
        (["--vehicle", "udpin://127.0.0.1:9", "--system-id", "0"], "--system-id 0: must be 1..254"),
        (["--system-id", "3"], "--system-id is for --vehicle"),
    ],
)
def test_setup_errors_are_one_line_and_nothing_moves(tmp_path: Path, args: list[str], message: str) -> None:
    log = tmp_path / "run.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(SHORT), "--log", str(log), "--no-link", *args],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr
    assert not log.exists()
