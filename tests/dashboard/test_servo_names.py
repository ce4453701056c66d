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
        if isinstance(table, Table):  # (a table too wide for the panel is still a rich Table)
            names = [str(c).split("#")[0] for c in table.columns[0]._cells]
        else:  # laid out as one Text: a header line, then a line per servo, its name first
            names = [line.split()[0].split("#")[0] for line in table.plain.splitlines()[1:]]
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


def test_the_servo_panel_text_draws_what_the_rich_table_drew() -> None:
    # The servo panel is laid out as one Text (dashboard/widgets.py servo_table): cell for cell
    # and style for style what the borderless rich Table it replaces draws, at every width the
    # Text is used for (a wider table, or a stale one, is still the Table).
    import random

    from rich.console import Console
    from rich.segment import Segment
    from rich.style import Style
    from rich.table import Table
    from rich.text import Text

    from tiltx_mission.dashboard.widgets import servo_table

    def render(r: object, width: int) -> list[list[Segment]]:
        c = Console(width=width, color_system="truecolor", force_terminal=True)
        lines = c.render_lines(r, c.options.update(width=width), pad=True)  # type: ignore[arg-type]
        return [list(Segment.simplify([Segment(x.text, x.style or Style()) for x in line])) for line in lines]

    rnd = random.Random(26)
    compared = 0
    for _ in range(200):
        wide = rnd.random() < 0.5
        cols = [("servo", False), ("pos°", True)]
        cols += [("goal°", True), ("vel°/s", True)] if wide else []
        cols += [("mA", True), ("°C", True), ("V", True), ("err", False)] + ([("torque", False)] if wide else [])
        texts = ["tendon1#1", "tilt", "—", "12.3", "-120.5", "ok", "overload,voltage", "on", "450", "tendon3 off"]
        styles = ["", "", "bold white on red", "black on yellow"]
        rows = [[Text(rnd.choice(texts), rnd.choice(styles)) for _ in cols] for _ in range(5)]
        width = rnd.choice([50, 60, 80, 100, 120])
        table = Table(
            box=None, pad_edge=False, padding=(0, 1, 0, 0), show_edge=False, expand=False, header_style="bold"
        )
        for h, right in cols:
            table.add_column(h, justify="right" if right else "left", no_wrap=True)
        for r in rows:
            table.add_row(*[x.copy() for x in r])
        mine = servo_table(cols, [[x.copy() for x in r] for r in rows], width, "", "bold")
        if isinstance(mine, Table):
            continue
        compared += 1
        assert render(mine, width) == render(table, width)
    assert compared > 50
    assert isinstance(servo_table([("servo", False)], [[Text("tilt")]], 36, "bright_black", "bright_black"), Table)
