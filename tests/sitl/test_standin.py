"""The SITL harness end to end without PX4: the project's own PX4-like simulated vehicle
(``tiltx-mission sim-vehicle``) stands in for ``bin/px4``, started by :class:`px4sitl.Px4Sitl` as
a process group on PX4 instance N's ports (it sends the API link to 14540+N, listens on the
ground-station port 18570+N, system id N+1). The same scenario code as the SITL tests then runs:
the vehicle rig through the relay with the PX4 fault injector, and whole missions with a pilot
takeover and a link cut. What only PX4 does (its data-link-loss failsafe) is checked on SITL only.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from px4sitl import ENV_SPEED, Px4Sitl, group_alive, px4_rig, px4_sitl, speed_factor
from test_sitl_failsafes import servo_fault_scenario
from test_sitl_mission import link_loss_scenario, pilot_takeover_scenario
from udp_relay import wait_until

sys.path.insert(0, str(Path(__file__).parents[1] / "vehicle"))
from vehicle_testlib import EventLog, take_off

from tiltx_mission.messages import FlightMode

pytestmark = pytest.mark.slow

STANDIN_SPEED = 4.0  # the stand-in and the mission clock both at this speed (as TILTX_SITL_SPEED does on SITL)


class StandInPx4(Px4Sitl):
    has_px4_params = False

    def command(self) -> list[str]:
        p = self.ports
        return [
            sys.executable, "-m", "tiltx_mission", "sim-vehicle",
            "--mavlink", f"udpout://127.0.0.1:{p.api_remote}",
            "--mavlink", f"udpin://127.0.0.1:{p.gcs_local}",
            "--system-id", str(p.system_id),
            "--time-scale", f"{self.speed:g}",
        ]  # fmt: skip


async def test_rig_through_the_relay_with_px4_faults(tmp_path: Path) -> None:
    async with px4_rig(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as (v, faults, px4):
        assert v.system_id == px4.ports.system_id
        log = EventLog(v)
        faults.drop_link(4.5)
        await log.wait("link_lost", timeout_s=10.0)
        await log.wait("link_restored", timeout_s=15.0)
        assert faults.relay.counters.dropped_cut > 0
        await take_off(v, 3.0)
        n = len(log.events)
        faults.pilot_mode(FlightMode.posctl)
        ev = await log.wait("mode_changed_externally", after=n, to="POSCTL")
        assert ev.data["from"] == "HOLD"
        pgid = px4.proc.pid  # type: ignore[union-attr]
    wait_until(lambda: not group_alive(pgid), 10.0, "the stand-in's process group gone")


@pytest.fixture
def mission_at_standin_speed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole missions run as with ``TILTX_SITL_SPEED``: the stand-in at that speed and
    ``run --sitl-speed-factor`` matching the mission clock and the servo emulator to it."""
    monkeypatch.setenv(ENV_SPEED, f"{STANDIN_SPEED:g}")
    assert speed_factor() == STANDIN_SPEED


@pytest.mark.usefixtures("mission_at_standin_speed")
def test_pilot_takeover_scenario_on_the_stand_in(tmp_path: Path) -> None:
    with px4_sitl(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as px4:
        pilot_takeover_scenario(px4, tmp_path / "run")


@pytest.mark.usefixtures("mission_at_standin_speed")
def test_link_loss_scenario_on_the_stand_in(tmp_path: Path) -> None:
    with px4_sitl(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as px4:
        link_loss_scenario(px4, tmp_path / "run")


@pytest.mark.usefixtures("mission_at_standin_speed")
def test_servo_fault_scenario_on_the_stand_in(tmp_path: Path) -> None:
    """``run --fault overload:tendon1@step=dwell`` with ``--vehicle``: the fault goes into run's
    built-in servo emulator while the (stand-in) PX4 flies; retract, hold."""
    with px4_sitl(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as px4:
        servo_fault_scenario(px4, tmp_path / "run", "overload:tendon1", "done")


STANDIN_PX4 = """#!/bin/sh
# stand-in for bin/px4: the project's simulated vehicle on PX4 instance N's ports
n=0
while [ $# -gt 0 ]; do case "$1" in -i) n="$2"; shift 2;; *) shift;; esac; done
echo "INFO  [px4] stand-in instance $n model $PX4_SIM_MODEL speed $PX4_SIM_SPEED_FACTOR"
exec {python} -m tiltx_mission sim-vehicle --mavlink udpout://127.0.0.1:$((14540+n)) \\
  --mavlink udpin://127.0.0.1:$((18570+n)) --system-id $((n+1)) --time-scale "$PX4_SIM_SPEED_FACTOR"
"""


def test_runner_script_end_to_end_with_a_stand_in_build(tmp_path: Path) -> None:
    """run_sitl_tests.sh with PX4_SITL_DIR at a folder whose bin/px4 is the stand-in: the runner,
    the time-limit plugin, the ``px4``/``sitl_rig`` fixtures and a SITL test run for real."""
    import os
    import subprocess

    build = tmp_path / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "etc" / "init.d-posix" / "airframes").mkdir(parents=True)
    (build / "etc" / "init.d-posix" / "airframes" / "10040_sihsim_quadx").write_text("")
    px4 = build / "bin" / "px4"
    px4.write_text(STANDIN_PX4.format(python=sys.executable))
    px4.chmod(0o755)
    here = Path(__file__).parent
    r = subprocess.run(
        [str(here / "run_sitl_tests.sh"), "-q", "-p", "no:cacheprovider", "--basetemp", str(tmp_path / "runs"),
         "tests/vehicle/test_vehicle_link.py::test_connect_and_ready_state[sitl]",
         "tests/vehicle/test_vehicle_link.py::test_arm_and_disarm_on_the_ground[sitl]"],
        capture_output=True, text=True, timeout=300,
        env=dict(os.environ, PX4_SITL_DIR=str(build), TILTX_SITL_SPEED="2", PYTEST=str(Path(sys.executable).with_name("pytest"))),
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "2 passed" in r.stdout, r.stdout[-3000:]
    logs = sorted((tmp_path / "runs").rglob("px4.stdout.log"))
    assert len(logs) >= 2 and all("stand-in instance" in p.read_text() for p in logs)
    assert all("speed 2" in p.read_text() for p in logs)
    assert "bringing up nodes" in r.stdout or "created: 2/2 workers" in r.stdout, r.stdout[
        -3000:
    ]  # two PX4s side by side
