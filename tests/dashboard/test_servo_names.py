"""One name per servo wherever the user sees it: the profile's role names (SERVO_ROLES) in the
dashboard's servo table, the flight log's servo states and `run --fault`; anything else is
refused with the list of ids and names."""

from __future__ import annotations

from pathlib import Path

import pytest
from dash_helpers import MutableClock, full_state
from link_helpers import wait_for
from rich.table import Table

from tiltx_mission import cli
from tiltx_mission.dashboard import DashboardApp
from tiltx_mission.dashboard.widgets import ServoPanel
from tiltx_mission.errors import UserError
from tiltx_mission.link import LinkServer
from tiltx_mission.profile import SERVO_ROLES, default_profile
from tiltx_mission.servo.emulator.faults import parse_fault

MISSION = Path(__file__).resolve().parents[2] / "missions" / "wall_inspection.yaml"


@pytest.mark.parametrize("size", [(80, 24), (160, 48)])
async def test_servo_table_names_the_servos_by_their_roles(size):
    server = LinkServer()
    server.publish(full_state(10.0))
    app = DashboardApp(server.local_source(), clock=MutableClock(), tick_s=0)
    async with app.run_test(size=size) as pilot:
        await wait_for(lambda: app.model.manipulator is not None)
        app.render_all()
        await pilot.pause()
        panel = app.query_one("#servos", ServoPanel)
        table = panel.build(app.model)
        assert isinstance(table, Table)
        names = [str(c).split("#")[0] for c in table.columns[0]._cells]
        assert names == list(SERVO_ROLES)


def test_run_fault_with_an_unknown_servo_lists_the_ids_and_names(capsys, tmp_path):
    log = tmp_path / "run.mcap"
    code = cli.main(["run", str(MISSION), "--fault", "unplug:tele@step=tilt", "--log", str(log)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "no servo 'tele'" in err
    assert "servos: 1 tendon1, 2 tendon2, 3 tendon3, 4 tilt, 5 telescope" in err
    assert not log.exists()


def test_parser_takes_the_profiles_roles_and_no_abbreviation():
    servos = default_profile().servos
    roles = {r: servos.axis(r).id for r in SERVO_ROLES}
    assert parse_fault("unplug:telescope", roles).id == 5
    assert parse_fault("load:tendon2:0.3", roles).id == 2
    assert parse_fault("overload:4", roles).id == 4
    for alias in ("tele", "tend1", "Telescope"):
        with pytest.raises(UserError, match=r"no servo .*: expected an integer id or a role name; servos: 1 tendon1"):
            parse_fault(f"unplug:{alias}", roles)
    with pytest.raises(UserError, match=r"load:1:lots.*expected a number, got 'lots'"):
        parse_fault("load:1:lots", roles)
    # custom ids are listed as the profile has them
    with pytest.raises(UserError, match=r"servos: 11 tendon1, 12 tilt$"):
        parse_fault("stall:arm", {"tilt": 12, "tendon1": 11})
