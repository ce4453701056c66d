"""Run ``tiltx-mission run`` against a vehicle URL (PX4 SITL) as a user would, and read its log.

The run is a subprocess in its own process group (``stop()`` = SIGINT, i.e. an operator abort,
then SIGKILL), with stdout/stderr kept in the test's folder beside its MCAP log. Tests wait on
events of the log while it is being written (:meth:`MissionRun.wait_event`) to act mid-mission.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from failsafe_checks import check_failsafe_log, check_states_continue
from mavgcs import MavlinkGcs
from px4sitl import Px4Sitl, start_process_group, stop_process_group, tail

from tiltx_mission.flightlog import read_typed
from tiltx_mission.messages import FlightMode

HERE = Path(__file__).parent
ROOT = HERE.parents[1]
WALL = HERE / "missions" / "wall_inspection_gps.yaml"  # missions/wall_inspection.yaml with GPS tolerances
DWELL = HERE / "missions" / "sitl_dwell.yaml"
SLICE = HERE / "missions" / "slice_cycle_flight_gps.yaml"  # missions/slice_cycle_flight.yaml, GPS tolerances
BENCH = HERE / "missions" / "bench_motor_test.yaml"  # a bench case with PX4's actuator test


def mission_command(mission: Path, vehicle_url: str, log: Path, *extra: str) -> list[str]:
    """The command line a user types for a real vehicle, minus the dashboard link. With PX4 at a
    speed factor (TILTX_SITL_SPEED), the mission clock and the servo emulator run at it too."""
    from px4sitl import speed_factor

    speed = speed_factor()
    # with --servos (a servo emulator of the test's) the mission clock is the wall clock: `run`
    # matches it to PX4's speed only with its built-in emulator
    if speed != 1.0 and "--servos" not in extra:
        extra = ("--sitl-speed-factor", f"{speed:g}", *extra)
    return [
        sys.executable,
        "-m",
        "tiltx_mission",
        "run",
        str(mission),
        "--vehicle",
        vehicle_url,
        "--confirm-real-hardware",
        "--auto-confirm",
        "--no-link",
        "--log",
        str(log),
        *extra,
    ]


@dataclass
class MissionRun:
    proc: subprocess.Popen[bytes]
    log: Path
    stdout_path: Path
    stderr_path: Path
    code: int | None = None
    _records: list[Any] = field(default_factory=list)

    # --------------------------------------------------------------- process

    def wait_exit(self, timeout_s: float) -> int:
        """The exit code; on timeout the run is aborted (SIGINT, then SIGKILL) and this raises."""
        try:
            self.code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.code = self.stop()
            raise AssertionError(f"the mission did not end within {timeout_s:g} s\n{self.output()}") from None
        self.audit()
        return self.code

    def audit(self) -> None:
        """`log audit` of the run's flight log on real PX4: every end-to-end log goes through it."""
        from tiltx_mission.flightlog.audit import audit_file

        report = audit_file(self.log)
        if report.violations:
            raise AssertionError(f"log audit found violations on PX4 SITL:\n{report.format()}")

    def stop(self) -> int:
        if self.code is None:
            self.code = stop_process_group(self.proc, sigint_wait_s=20.0)
        return self.code

    def output(self) -> str:
        return f"stdout:\n{tail(self.stdout_path, 40)}\nstderr:\n{tail(self.stderr_path, 40)}"

    # --------------------------------------------------------------- log

    def records(self, topic: str | None = None) -> list[Any]:
        if self.code is None or not self._records:
            self._records = list(read_typed(self.log))
        return [r for r in self._records if topic is None or r.topic == topic]

    def events(self) -> list[Any]:
        return [r.msg for r in self.records("/mission/events")]

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events()]

    def decisions(self) -> list[Any]:
        return [r.msg for r in self.records("/safety/decisions")]

    def vehicle_states(self) -> list[Any]:
        return [r.msg for r in self.records("/vehicle/state")]

    def _try_events(self) -> list[Any]:
        # only the events topic, validated: cheaper than every record (the supervisor runs beside us)
        from tiltx_mission.flightlog import read_log
        from tiltx_mission.messages import Event

        try:
            return [Event.model_validate(r.data) for r in read_log(self.log, topics={"/mission/events"})]
        except Exception:  # the log is being written: a partial chunk at its end
            return []

    def wait_event(self, event_kind: str, timeout_s: float, /, **data: Any) -> Any:
        """The first event of ``event_kind`` whose data has ``data``, polling the log being written."""
        kind = event_kind
        deadline = time.monotonic() + timeout_s
        tick = threading.Event()
        while True:
            for e in self._try_events() if self.log.exists() else []:
                if e.kind == kind and all(e.data.get(k) == v for k, v in data.items()):
                    return e
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"the run ended ({self.proc.returncode}) before a {kind} event {data}\n{self.output()}"
                )
            if time.monotonic() > deadline:
                raise AssertionError(f"no {kind} event {data} within {timeout_s:g} s\n{self.output()}")
            tick.wait(0.25)


def start_mission(mission: Path, px4: Px4Sitl, workdir: Path, *extra: str, url: str | None = None) -> MissionRun:
    """``run MISSION --vehicle URL`` (default PX4's API link) as the companion computer of PX4's
    system (``--system-id``: instance N is N+1)."""
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / "run.mcap"
    vehicle_url = url or px4.api_url
    proc = start_process_group(
        mission_command(mission, vehicle_url, log, "--system-id", str(px4.ports.system_id), *extra),
        cwd=ROOT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout_path=workdir / "run.stdout.log",
        stderr_path=workdir / "run.stderr.log",
    )
    return MissionRun(proc, log, workdir / "run.stdout.log", workdir / "run.stderr.log")


def check_failsafe(
    run: MissionRun, rule: str, action: str | None = None, retract: str = "done"
) -> tuple[Any, list[Any]]:
    """The simulator suite's assertions on our log (tests/failsafe_checks.py, shared with
    tests/supervisor/test_failsafes.py): the first decision is ``rule``; the retract started and
    ended as ``retract``; the vehicle commands after the decision are exactly ``[action]`` (None:
    none), after the retract; no arm move after the decision; the state records go on while the
    failsafe runs. Returns (decision, events)."""
    events = run.events()
    assert run.decisions(), "no safety decision logged\n" + run.output()
    first = check_failsafe_log(run.decisions(), events, rule, action, retract)
    check_states_continue([r.msg.t_s for r in run.records("/manipulator/state")], events, first.t_s, rule)
    return first, events


def gcs_client(px4: Px4Sitl, *, heartbeat: bool = True) -> MavlinkGcs:
    """The test's one client on PX4's ground-station port. PX4's UDP link sends only to the
    first client it hears from (for its whole run), so a test must not open a second one there."""
    host, port = px4.gcs_address
    gcs = MavlinkGcs(f"udpout:{host}:{port}", px4.ports.system_id, heartbeat=heartbeat).start()
    gcs.wait_heartbeat(30.0)
    return gcs


def land_with(gcs: MavlinkGcs, timeout_s: float = 120.0) -> None:
    """End the flight from the second client (after our supervisor has stopped commanding)."""
    if gcs.armed:
        gcs.set_mode(FlightMode.land)
        gcs.wait_disarmed(timeout_s)
