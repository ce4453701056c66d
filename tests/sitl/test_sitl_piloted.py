"""Piloted flight on real PX4 SITL (SIH quadrotor), issue #25: the scripted pilot (a second
MAVLink client on PX4's ground-station port, streaming MANUAL_CONTROL in POSCTL by the guidance it
reads on the run's link; tests/sitl/scripted_pilot.py) arms PX4 from the ground station, takes off
in POSCTL, flies to the precomputed hover point and holds; our supervisor sends PX4 no command at
all and runs the arm. The paper's two flights (their GPS copies) complete; the logs are clean
under `log audit` and hold no vehicle command. The figures of each flight are printed (`-s`)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from piloted_flight import HERE, check_piloted_completed, fly_piloted, held_while_the_arm_was_out
from px4faults import allow_mavlink_sticks
from px4sitl import SIH_IMU_NOISE, Px4Sitl
from sitl_mission import gcs_client
from ulog_truth import estimate_vs_truth

pytestmark = pytest.mark.sitl

MISSIONS = {
    "wall": HERE / "missions" / "wall_inspection_piloted_gps.yaml",
    "slice": HERE / "missions" / "slice_cycle_flight_piloted_gps.yaml",
}


@pytest.mark.parametrize("name", list(MISSIONS))
def test_sitl_piloted_flight_completes(px4: Px4Sitl, tmp_path: Path, name: str) -> None:
    asyncio.run(px4.wait_ready())
    gcs = gcs_client(px4)
    try:
        allow_mavlink_sticks(gcs)
        # the scripted pilot's law asks position mode for velocities: PX4's "direct velocity"
        # variant (sticks map to velocity, as the simulated vehicle's stick model); PX4's default
        # (4, sticks map to acceleration with a virtual brake) lags the pilot's corrections
        assert gcs.param_set("MPC_POS_MODE", 0) == 0
        # EKF2's IMU process noise set to SIH's IMU noise (px4sitl.SIH_IMU_NOISE)
        for param, value in SIH_IMU_NOISE.items():
            assert gcs.param_set(param, value) == pytest.approx(value)
        extra = ["--vehicle", px4.api_url, "--confirm-real-hardware", "--system-id", str(px4.ports.system_id)]
        if px4.speed != 1.0:
            extra += ["--sitl-speed-factor", f"{px4.speed:g}"]
        run, pilot, code = fly_piloted(
            MISSIONS[name], tmp_path / "run", gcs, *extra, speed=px4.speed, timeout_s=900.0 / px4.speed
        )
        assert code == 0, run.output() + f"\npilot errors: {pilot.errors}"
        figures = check_piloted_completed(run)
        held = held_while_the_arm_was_out(run)
        print(f"\n{name} on PX4 SITL: {figures}; from the hold target while the arm was out: at most {held:.2f} m")
        for ulg in px4.ulogs():
            print(f"{ulg.name}: {estimate_vs_truth(ulg)}")
        # PX4 flew it in POSCTL throughout (the pilot's), armed by the pilot from the ground station
        flying = [s for s in run.vehicle_states() if s.in_air and s.armed]  # (MAVSDK's streams update apart)
        assert flying and {s.flight_mode.value for s in flying} == {"POSCTL"}
        assert pilot.flown.armed_at is not None
        # a pilot's switch to POSCTL is expected by the vehicle link (info, pilot_mode), no warning
        # (PX4 SITL boots in POSCTL: the pilot may not need to switch at all)
        switches = [e for e in run.events() if e.kind == "mode_changed_externally"]
        assert all(e.data.get("pilot_mode") and e.level.value == "info" for e in switches), switches
        if name == "wall":
            assert figures.insertion_samples > 10 and figures.insertion_max_m is not None
            assert figures.insertion_max_m <= 0.5  # the pilot held HOLD HERE (0.5 m) through the insertion
        assert px4.running()
    finally:
        gcs.release_sticks()
        gcs.close()
