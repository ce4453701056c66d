"""A piloted mission (``vehicle.control: pilot``) flown by the scripted pilot, as a user runs it:
``tiltx-mission run MISSION ... --link-port L`` in its own process group, the scripted pilot on
the vehicle's ground-station port reading the guidance from the run's link (``ws://127.0.0.1:L``).
Shared by the PX4 SITL tests (test_sitl_piloted.py) and the harness's own test on the built-in
simulated vehicle (test_scripted_pilot.py)."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

from mavgcs import MavlinkGcs
from px4sitl import start_process_group
from scripted_pilot import GuidanceFeed, ScriptedPilot
from sitl_mission import ROOT, MissionRun
from udp_relay import free_udp_port

from tiltx_mission.flightlog.piloted import PilotedFigures, piloted_figures
from tiltx_mission.vehicle.sim.pilot import PilotSkill

HERE = Path(__file__).parent


def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_piloted(mission: Path, workdir: Path, *extra: str) -> tuple[MissionRun, int]:
    """``run MISSION --auto-confirm --link-port L --log ... EXTRA``; returns the run and L."""
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / "run.mcap"
    link_port = free_tcp_port()
    cmd = [sys.executable, "-m", "tiltx_mission", "run", str(mission), "--auto-confirm", "--link-port",
           str(link_port), "--log", str(log), *extra]  # fmt: skip
    proc = start_process_group(
        cmd,
        cwd=ROOT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout_path=workdir / "run.stdout.log",
        stderr_path=workdir / "run.stderr.log",
    )
    return MissionRun(proc, log, workdir / "run.stdout.log", workdir / "run.stderr.log"), link_port


def fly_piloted(
    mission: Path,
    workdir: Path,
    gcs: MavlinkGcs,
    *extra: str,
    speed: float = 1.0,
    timeout_s: float = 600.0,
    skill: PilotSkill | None = None,
) -> tuple[MissionRun, ScriptedPilot, int]:
    """Start the run and the scripted pilot; wait for the run's end (audited); returns the run,
    the pilot and the exit code."""
    run, link_port = start_piloted(mission, workdir, *extra)
    feed = GuidanceFeed(f"ws://127.0.0.1:{link_port}").start()
    pilot = ScriptedPilot(gcs, feed, speed=speed, skill=skill).start()
    try:
        code = run.wait_exit(timeout_s)
    finally:
        pilot.close()
        feed.close()
        run.stop()
        gcs.release_sticks()
    assert feed.received > 10, f"the scripted pilot saw {feed.received} guidance messages\n{run.output()}"
    return run, pilot, code


def check_piloted_completed(run: MissionRun) -> PilotedFigures:
    """A completed piloted flight's log: every step done, no decision, no vehicle command (and the
    audit's piloted rule judged it: ``wait_exit`` audited the log), every arm move in the pilot's
    stable hover within the tolerance, landed and disarmed, the arm stowed. Returns its figures."""
    from tiltx_mission.flightlog.audit import audit_file

    events = run.events()
    kinds = [e.kind for e in events]
    assert not run.decisions(), [(d.rule, d.reason) for d in run.decisions()]
    assert "vehicle_command" not in kinds and "failsafe_vehicle_action" not in kinds
    assert audit_file(run.log).rules["piloted_no_vehicle_command"].status == "pass"
    done = [e.data["kind"] for e in events if e.kind == "step_done"]
    assert done[:3] == ["preflight", "await_pilot", "pilot_hold"] and done[-1] == "await_landing", done
    starts = [e for e in events if e.kind == "manipulator_move_started"]
    assert starts
    for e in starts:
        assert e.data["in_air"] is True and e.data["stable"] is True, e.data
        assert e.data["hold_distance_m"] <= e.data["hold_tolerance_m"], e.data
    last = run.vehicle_states()[-1]
    assert not last.armed and not last.in_air, last
    assert run.records("/manipulator/state")[-1].msg.stowed
    return piloted_figures(run.records())


def held_while_the_arm_was_out(run: MissionRun) -> float:
    """The vehicle's largest distance (3-D, PX4's estimate as logged in ``/vehicle/state``) from
    the pilot's hold target from the first arm move to the arm stowed: what the drift rule
    judged."""
    events = run.events()
    stable = next(e for e in events if e.kind == "pilot_hover_stable")
    target = stable.data["hold_target_ned_m"]
    start = next(e.t_s for e in events if e.kind == "manipulator_move_started")
    end = next(e.t_s for e in events if e.kind == "step_done" and e.data["kind"] == "stow")
    return max(
        math.dist(s.position_ned_m, target)
        for s in run.vehicle_states()
        if start <= s.t_s <= end and s.position_ned_m is not None
    )


def sim_gcs(port: int) -> MavlinkGcs:
    """The scripted pilot's client on the built-in simulated vehicle's ``--sim-output
    udpin://127.0.0.1:PORT`` (the vehicle answers whoever talks to it, as PX4's GCS link)."""
    return MavlinkGcs(f"udpout:127.0.0.1:{port}", 1).start()


def sim_output_port() -> int:
    return free_udp_port()
