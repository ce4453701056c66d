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
from px4sitl import Px4Sitl, group_alive, px4_rig, px4_sitl
from test_sitl_mission import link_loss_scenario, pilot_takeover_scenario
from udp_relay import wait_until

sys.path.insert(0, str(Path(__file__).parents[1] / "vehicle"))
from vehicle_testlib import EventLog, take_off

from tiltx_mission.messages import FlightMode

pytestmark = pytest.mark.slow

STANDIN_SPEED = 3.0


class StandInPx4(Px4Sitl):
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


def test_pilot_takeover_scenario_on_the_stand_in(tmp_path: Path) -> None:
    with px4_sitl(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as px4:
        pilot_takeover_scenario(px4, tmp_path / "run", px4_params=False)


def test_link_loss_scenario_on_the_stand_in(tmp_path: Path) -> None:
    with px4_sitl(tmp_path, tmp_path / "px4", speed=STANDIN_SPEED, cls=StandInPx4) as px4:
        link_loss_scenario(px4, tmp_path / "run", px4_failsafe=False)
