"""The simulator suite's failsafes (tests/supervisor/test_failsafes.py) as whole missions on real
PX4 SITL (SIH quadrotor), with the same assertions on our MCAP log (tests/failsafe_checks.py):
the first decision, the retract before the vehicle action, nothing after the decision but the
failsafe. Link loss and pilot takeover are in test_sitl_mission.py. Each fault is made with
PX4's (or the servo emulator's) own mechanism when the dwell of ``sitl_dwell`` starts (the arm
out at tilt 45°, extended 30 mm), as the simulator suite's ``@step=dwell``:

* **low battery** — PX4's battery simulator (``SIM_BAT_MIN_PCT``, ``SIM_BAT_DRAIN``; it drains
  only when armed, down to the floor): to 20 % (below the mission's 30 %, above PX4's
  ``BAT_LOW_THR`` 15 %: only our supervisor reacts) and to 6 % (below PX4's ``BAT_CRIT_THR``
  7 %: PX4's own failsafe, ``COM_LOW_BAT_ACT`` = 3 in SITL: Hold for ``COM_FAIL_ACT_T`` 5 s, then
  return). Ours: retract, then return to launch.
* **drift** — SIH has no wind and no external force (simulator_sih/sih.cpp: the forces are
  thrust, weight and drag ``-SIH_KDV * v``; docs/sitl.md), but it reads ``SIH_MASS`` in flight
  (``parameters_updated``): a lighter vehicle is an upward force on it. Halved, PX4 held it
  within 0.6 m (under the 1.5 m drift tolerance of a GPS vehicle); at 0.2 of the mass PX4's least
  thrust (``MPC_THR_MIN``) lifts it, and it climbs until the test gives the weight back, once
  our log shows the decision. Ours: retract, hold.
* **servo faults** — ``run --fault KIND:ROLE@step=dwell`` into run's built-in servo emulator
  (at PX4's speed) with ``--vehicle``, as the simulator suite does: an overload of tendon 1
  (rebooted, turns restored, stowed) and the telescope unplugged (the arm holds its last safe
  goal). Ours: retract, hold; PX4 holds. The stand-in runs the overload too (test_standin.py).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mavgcs import MavlinkGcs
from px4sitl import Px4Sitl
from sitl_mission import DWELL, MissionRun, check_failsafe, gcs_client, start_mission

from tiltx_mission.messages import FlightMode

pytestmark = pytest.mark.sitl

EXIT_FAILSAFE = 4
# SIM_BAT_DRAIN: seconds (PX4 time) from full to empty while armed. To 6 % it drains at PX4's
# default pace, so that our return (the retract takes about 8 s) is under way before PX4's
# critical level: PX4's failsafe then meets our RTL, deterministically
BAT_DRAIN_S = {20: 20.0, 6: 60.0}


def dwell_failsafe(
    px4: Px4Sitl, tmp_path: Path, inject: Callable[[MavlinkGcs, MissionRun], None], *extra: str
) -> tuple[MissionRun, MavlinkGcs, float]:
    """Fly ``sitl_dwell`` on PX4 with QGC (the test's client on PX4's ground-station port)
    connected all along; when the dwell starts, ``inject(qgc, run)``; the run must end in a failsafe.
    Returns (run, qgc, monotonic time of the injection); the caller closes ``qgc``."""
    asyncio.run(px4.wait_ready())
    qgc = gcs_client(px4)
    try:
        run = start_mission(DWELL, px4, tmp_path, *extra)
        try:
            run.wait_event("step_started", 300.0 / px4.speed, kind="dwell")
            t_inject = time.monotonic()
            inject(qgc, run)
            code = run.wait_exit(180.0)
        finally:
            run.stop()
        assert code == EXIT_FAILSAFE, run.output()
    except BaseException:
        qgc.close()
        raise
    return run, qgc, t_inject


def step_start(events: list[Any], kind: str) -> float:
    return float(next(e.t_s for e in events if e.kind == "step_started" and e.data["kind"] == kind))


@pytest.mark.parametrize("level_pct", [20, 6], ids=["below_ours", "below_px4_critical"])
def test_low_battery_retracts_then_returns(px4: Px4Sitl, tmp_path: Path, level_pct: int) -> None:
    def drain(qgc: MavlinkGcs, _run: MissionRun) -> None:
        assert qgc.param_set("SIM_BAT_DRAIN", BAT_DRAIN_S[level_pct]) == BAT_DRAIN_S[level_pct]
        assert qgc.param_set("SIM_BAT_MIN_PCT", level_pct) == level_pct

    run, qgc, t_inject = dwell_failsafe(px4, tmp_path, drain)
    with qgc:
        first, events = check_failsafe(run, "battery_low", "return_to_launch")
        assert "< 30 %" in first.reason, first.reason
        # PX4 returns (the mode our command asked for), lands at home and disarms
        qgc.wait_mode({FlightMode.return_to_launch}, 30.0 / px4.speed, since=t_inject)
        ours = [e for e in events if e.kind == "mode_changed" and e.data.get("to") == "RETURN_TO_LAUNCH"]
        assert ours, [e.message for e in events if e.kind.startswith("mode_changed")]
        qgc.wait_disarmed(120.0 / px4.speed)
        qgc.wait_mode({FlightMode.hold}, 10.0, since=t_inject)  # PX4's after-disarm HOLD
        # what PX4 did of its own: nothing but its return and its after-disarm Hold. Down to 20 %
        # it never warned (BAT_LOW_THR 15 %); down to 6 % its critical level (BAT_CRIT_THR 7 %)
        # came while our return was under way, and its failsafe (COM_LOW_BAT_ACT 3: return) had
        # nothing to change: no "Hold for 5 seconds", no mode of its own
        assert [m for t, m in qgc.modes if t >= t_inject] == [FlightMode.return_to_launch, FlightMode.hold]
        px4_own = [
            e.message
            for e in events
            if e.kind == "mode_changed_externally"
            or (e.kind == "mode_changed_by_vehicle" and e.data.get("reason") != "after_disarm")
        ]
        assert not px4_own, px4_own
        in_air = [s.battery_remaining for s in run.vehicle_states() if s.in_air and s.battery_remaining is not None]
        if level_pct < 7:
            assert min(in_air) < 0.07, min(in_air)  # PX4's critical level, in the air
        else:
            assert min(in_air) > 0.15, min(in_air)  # never PX4's low level


def test_drift_under_a_weight_change_retracts_then_holds(px4: Px4Sitl, tmp_path: Path) -> None:
    def lighten(qgc: MavlinkGcs, run: MissionRun) -> None:
        mass = qgc.param_value("SIH_MASS")
        # PX4's least collective thrust (MPC_THR_MIN of SIH's 4 * SIH_T_MAX) must outweigh the
        # lighter vehicle, so that it climbs until the weight is back: halving the mass (a step
        # PX4 can hold against) moved it 0.6 m, under the 1.5 m drift tolerance
        least_thrust_n = qgc.param_value("MPC_THR_MIN") * 4 * qgc.param_value("SIH_T_MAX")
        assert MASS_FACTOR * mass * 9.81 < 0.9 * least_thrust_n, (mass, least_thrust_n)
        assert qgc.param_set("SIH_MASS", MASS_FACTOR * mass) == pytest.approx(MASS_FACTOR * mass)
        try:
            run.wait_event("failsafe_latched", 30.0 / px4.speed)
        finally:
            assert qgc.param_set("SIH_MASS", mass) == pytest.approx(mass)

    run, qgc, t_inject = dwell_failsafe(px4, tmp_path, lighten)
    with qgc:
        first, events = check_failsafe(run, "drift", "hold")
        # it was the push: the vehicle climbed (NED: down more negative) off its hold at the dwell
        states = [s for s in run.vehicle_states() if s.position_ned_m is not None]
        t_dwell = step_start(events, "dwell")
        z0 = next(s.position_ned_m[2] for s in states if s.t_s >= t_dwell)
        z_decision = next(s.position_ned_m[2] for s in states if s.t_s >= first.t_s)
        assert z_decision < z0 - 1.0, (z0, z_decision, first.reason)
        # PX4 holds (our command) and never left Hold
        assert qgc.modes_since(t_inject) in ([], [FlightMode.hold]), qgc.modes_since(t_inject)


MASS_FACTOR = 0.2  # SIH_MASS during the push (a lift of 0.8 of the weight)

SERVO_CASES = [("overload:tendon1", "done"), ("unplug:telescope", "failed")]


def servo_fault_scenario(px4: Px4Sitl, workdir: Path, spec: str, retract: str) -> None:
    """``run --fault SPEC@step=dwell`` with ``--vehicle`` (PX4, or the stand-in) and the built-in
    servo emulator, at PX4's speed, as the simulator suite injects it: retract, hold; PX4 holds."""
    run, qgc, t_inject = dwell_failsafe(px4, workdir, lambda _qgc, _run: None, "--fault", f"{spec}@step=dwell")
    with qgc:
        _, events = check_failsafe(run, "servo_fault", "hold", retract)
        injected = [e for e in events if e.kind == "fault_injected"]
        assert [e.data for e in injected] == [{"spec": f"{spec}@step=dwell", "target": "servo"}], injected
        assert qgc.modes_since(t_inject) in ([], [FlightMode.hold]), qgc.modes_since(t_inject)


@pytest.mark.parametrize(("spec", "retract"), SERVO_CASES, ids=[c[0].split(":")[0] for c in SERVO_CASES])
def test_servo_fault_retracts_then_holds(px4: Px4Sitl, tmp_path: Path, spec: str, retract: str) -> None:
    servo_fault_scenario(px4, tmp_path, spec, retract)
