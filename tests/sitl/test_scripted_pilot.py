"""The scripted pilot of the PX4 SITL piloted tests, on the built-in simulated vehicle (no PX4:
runs in CI like test_harness.py): a second MAVLink client on the vehicle's ground-station link
(``run --sim-output udpin://...``) streaming MANUAL_CONTROL in POSCTL by the guidance it reads on
the run's link flies the piloted slice-cycle mission to its end; the log is clean and has no
vehicle command. The same code flies PX4 in test_sitl_piloted.py."""

from __future__ import annotations

from pathlib import Path

import pytest
from piloted_flight import HERE, check_piloted_completed, fly_piloted, sim_gcs, sim_output_port

SLICE_P = HERE.parents[1] / "missions" / "slice_cycle_flight_piloted.yaml"
SCALE = 2.0


@pytest.mark.slow
def test_scripted_pilot_flies_the_simulated_vehicle(tmp_path: Path) -> None:
    port = sim_output_port()
    gcs = sim_gcs(port)
    try:
        run, pilot, code = fly_piloted(
            SLICE_P, tmp_path, gcs, "--time-scale", str(SCALE), "--sim-output", f"udpin://127.0.0.1:{port}",
            speed=SCALE, timeout_s=300.0,
        )  # fmt: skip
    finally:
        gcs.close()
    assert code == 0, run.output()
    assert not pilot.errors, pilot.errors
    check_piloted_completed(run)
    assert pilot.flown.armed_at is not None  # the pilot armed, from the ground station
    flying = [s for s in run.vehicle_states() if s.in_air]
    assert {s.flight_mode.value for s in flying} == {"POSCTL"}
