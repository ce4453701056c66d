"""End to end (#18): wall_inspection flown on the simulators with a calibrated profile, the
emulated motion capture measuring the simulated physical arm (``run --sim-mocap``). The profile
is the shipped arm's own model (the shipped profile marked calibrated, so the emulated bench's
arm is the one it was calibrated to), with ``airframe.min_wall_clearance_mm`` 50: on this arm the
calibrated hover brings the propellers to 68 mm from the wall, below the shipped 100 mm
(tests/mission/test_approach_calibrated.py).

What is measured: the *physical* tip (the mocap's {E} relative to {U}) during the dwell, against
the conduit's axis: in the frame of the planned hover point (what the arm is responsible for),
and in local NED with the vehicle where it measured itself (adding the simulated vehicle's own
hold error, which the arm does not correct). Before the approach was planned on the calibrated
model the real tip ended 158 mm below the axis and 42 mm short of the mouth
(benchmarks/bench_insertion.py).

At ``--time-scale 3``. The calibrated lines are planned with the plan (``validate`` time) and the
run takes them from it: no statics at run time (issue #26; before, the controller planned each
line in a thread, ~1 s of wall time from a bent start, holding the GIL against the loop)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.analysis.logio import load_log
from tiltx_mission.flightlog import read_typed
from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.kinematics import FRD_FROM_U
from tiltx_mission.mission.approach import yaw_rotation
from tiltx_mission.mocap.align import relative_track
from tiltx_mission.profile import default_profile

# serial: a whole run at --time-scale 3 whose state must go out every 0.6 s (before #26 the lines
# were planned in a thread of the run and, beside a busy neighbour, it failed safe 'no manipulator
# state for 0.6 s'): it runs alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

WALL = Path(__file__).parents[2] / "missions" / "wall_inspection.yaml"
MOUTH = np.array([4.0, 0.0, -2.0])
NORTH = np.array([1.0, 0.0, 0.0])
DEPTH_M = 0.045
BOUND_M = 2e-3


def off_axis(v: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    along = float(v @ d)
    return float(np.linalg.norm(v - along * d)), along


@pytest.mark.slow
def test_the_physical_tip_ends_inside_the_conduit(tmp_path: Path) -> None:
    p = default_profile()
    prof = p.model_copy(
        update={
            "name": "shipped-arm-model",
            "calibrated": True,
            "airframe": p.airframe.model_copy(update={"min_wall_clearance_mm": 50.0}),
        }
    )
    cal = write_profile(prof, tmp_path / "cal.yaml")
    log = tmp_path / "run.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(WALL), "--profile", str(cal), "--sim-mocap",
         "--auto-confirm", "--time-scale", "3", "--log", str(log), "--no-link"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "run ended: completed (exit 0)" in r.stdout
    assert not audit_file(log).violations
    recs: list[Any] = list(read_typed(log))
    events: list[Any] = [x.msg for x in recs if x.topic == "/mission/events"]
    approach = next(e for e in events if e.kind == "approach_planned")
    hover = np.asarray(approach.data["hover_ned_m"])
    yaw = float(approach.data["yaw_rad"])
    t0 = next(e.t_s for e in events if e.kind == "step_started" and e.data["kind"] == "dwell")
    t1 = next(e.t_s for e in events if e.kind == "step_done" and e.data["kind"] == "dwell")

    # the physical tip during the dwell, from the emulated motion capture
    t, pos, _ = relative_track(load_log(log).mocap)
    tip_u = pos[(t >= t0) & (t <= t1)]
    assert len(tip_u) > 10
    tip_u = tip_u.mean(axis=0)
    # in the planned hover frame: the conduit's mouth and axis in {U}
    to_u = FRD_FROM_U @ yaw_rotation(yaw).T
    off_u, along_u = off_axis(tip_u - to_u @ (MOUTH - hover), to_u @ NORTH)
    # in NED, the vehicle where it measured itself during the dwell
    vs = [x.msg for x in recs if x.topic == "/vehicle/state" and t0 <= x.msg.t_s <= t1 and x.msg.position_ned_m]
    vehicle = np.mean([s.position_ned_m for s in vs], axis=0)
    vyaw = float(np.mean([s.yaw_rad for s in vs]))
    tip_ned = vehicle + yaw_rotation(vyaw) @ (FRD_FROM_U @ tip_u)
    off_ned, along_ned = off_axis(tip_ned - MOUTH, NORTH)
    drift, _ = off_axis(vehicle - hover, NORTH)  # the vehicle's own error across the axis
    print(
        f"physical tip at the end of the insertion: {off_u * 1e3:.2f} mm off the conduit's axis, {along_u * 1e3:.2f} mm "
        f"past the mouth (hover frame); in NED {off_ned * 1e3:.2f} mm off, {along_ned * 1e3:.1f} mm past, the vehicle "
        f"{drift * 1e3:.1f} mm off the hover point across the axis"
    )
    assert off_u < BOUND_M, off_u
    assert along_u == pytest.approx(DEPTH_M, abs=BOUND_M)
    assert off_ned < drift + BOUND_M, (off_ned, drift)

    # planned on the calibrated model, and the extend and the insert ran along its line
    assert approach.data["model"] == "physical"
    lines = [e.data for e in events if e.kind == "insertion_model"]
    assert [d["model"] for d in lines] == ["physical", "physical"], lines
    assert [d["line_from"] for d in lines] == ["plan", "plan"], lines  # the plan's lines: no statics at run time
    started = [e.data["kind"] for e in events if e.kind == "manipulator_move_started"]
    assert started == ["tilt", "extend", "insert", "retract", "stow"]
