"""`log report`: the figures' data from a real simulator run (the wall-inspection mission through
`tiltx-mission run`, supervisor_helpers.run_mission), the page and PNGs, a torn copy of the
same log, and the command's errors. Every series is checked against the log's own records
(read_typed), not only that files exist."""

from __future__ import annotations

import base64
import math
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "supervisor"))

from supervisor_helpers import RunResult

from tiltx_mission import cli
from tiltx_mission.flightlog import read_log, read_typed
from tiltx_mission.flightlog.report import write_report
from tiltx_mission.flightlog.report_data import collect
from tiltx_mission.flightlog.report_figures import FIGURES
from tiltx_mission.flightlog.report_series import (
    altitude_series,
    arm_series,
    battery_series,
    hold_distance_series,
    servo_series,
    timeline_items,
    tip_series,
    track_series,
)
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.profile import SERVO_ROLES

ROOT = Path(__file__).resolve().parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def sim_log(wall_inspection_run: RunResult) -> Path:
    """The session's one wall_inspection run on the simulators (tests/conftest.py): read only."""
    assert wall_inspection_run.log.exists(), wall_inspection_run.stderr
    return wall_inspection_run.log


def typed(log: Path, topic: str) -> list:
    return [r for r in read_typed(log, [topic])]


pytestmark = pytest.mark.slow


def test_series_are_the_logs_records(sim_log: Path) -> None:
    d = collect(sim_log)
    vs = typed(sim_log, "/vehicle/state")
    ms = typed(sim_log, "/manipulator/state")
    ss = typed(sim_log, "/servo/states")
    pr = typed(sim_log, "/mission/progress")
    assert len(vs) > 100 and len(ms) == len(vs)

    tr = track_series(d)
    np.testing.assert_array_equal(tr["ned"], np.array([v.msg.position_ned_m or (math.nan,) * 3 for v in vs]))
    np.testing.assert_array_equal(tr["t"], [v.msg.t_s for v in vs])
    targets = {tuple(p.msg.hold_target_ned_m) for p in pr if p.msg.hold_target_ned_m is not None}
    assert {tuple(t) for t in tr["hold_targets"]} == targets and len(targets) >= 2
    plan = load_mission(WALL)
    assert tr["tolerance_m"] == pytest.approx(plan.mission.vehicle.hold_tolerance_m)

    al = altitude_series(d)
    np.testing.assert_allclose(al["altitude_m"], [-v.msg.position_ned_m[2] for v in vs])
    assert al["altitude_m"].max() > 1.5  # it flew (the mission holds at 2 m)

    hd = hold_distance_series(d)
    want = [math.nan if p.msg.hold_distance_m is None else p.msg.hold_distance_m for p in pr]
    np.testing.assert_array_equal(hd["distance_m"], want)

    ar = arm_series(d)
    meas = np.array([[m.msg.measured.tilt_rad, m.msg.measured.extension_m] for m in ms])
    np.testing.assert_allclose(ar["measured"][:, 0], np.degrees(meas[:, 0]))
    np.testing.assert_allclose(ar["measured"][:, 1], meas[:, 1] * 1000)
    assert ar["commanded"][:, 0].max() == pytest.approx(90.0, abs=0.5)  # the tilt step's 90°
    assert ar["measured"][:, 0].max() > 85.0

    tp = tip_series(d)
    np.testing.assert_array_equal(tp["tip_ned"], [m.msg.tip_position_ned_m or (math.nan,) * 3 for m in ms])
    conduit = plan.mission.targets["conduit"]
    np.testing.assert_allclose(tp["targets_ned"], [conduit.point_ned_m])
    np.testing.assert_allclose(tp["directions_ned"], [conduit.direction_ned])
    approach = next(e.msg for e in typed(sim_log, "/mission/events") if e.msg.kind == "approach_planned")
    np.testing.assert_allclose(tp["hover_ned"], [approach.data["hover_ned_m"]])
    # the tip went into the conduit: closest approach within the insertion's reach of the target
    dist = np.linalg.norm(tp["tip_ned"] - np.asarray(conduit.point_ned_m), axis=1)
    assert np.nanmin(dist) < 0.15

    sv = servo_series(d)
    assert list(sv) == list(SERVO_ROLES)
    tele = [s for rec in ss for s in rec.msg.servos if s.role == "telescope"]
    np.testing.assert_allclose(sv["telescope"]["current_ma"], [s.current_a * 1000 for s in tele])
    np.testing.assert_allclose(sv["telescope"]["temperature_c"], [s.temperature_c for s in tele])
    np.testing.assert_allclose(sv["telescope"]["t"], [rec.msg.t_s for rec in ss])

    bt = battery_series(d)
    # (a state before the first battery message has none: NaN in the series, a gap in the figure)
    expected = [np.nan if v.msg.battery_remaining is None else v.msg.battery_remaining * 100 for v in vs]
    np.testing.assert_allclose(bt["remaining_pct"], expected)
    assert np.isfinite(bt["remaining_pct"]).sum() > 0.9 * len(vs)


def test_timeline_has_every_step_command_and_the_end(sim_log: Path) -> None:
    d = collect(sim_log)
    items = timeline_items(d)
    steps = [i for i in items if i.kind == "step"]
    plan = load_mission(WALL)
    assert len(steps) == len(plan.steps)
    assert all(s.status == "done" and s.end_s is not None and s.end_s >= s.t_s for s in steps)
    assert [s.t_s for s in steps] == sorted(s.t_s for s in steps)
    commands = [i for i in items if i.kind == "command"]
    assert [c.text.split(" ")[0] for c in commands] == [
        r.msg.command.value for r in typed(sim_log, "/operator/commands")
    ]
    assert [i.t_s for i in items] == sorted(i.t_s for i in items)


def test_page_is_self_contained_and_carries_the_figures_and_the_audit(sim_log: Path, tmp_path: Path) -> None:
    r = write_report(sim_log, tmp_path / "out")
    page = r.html.read_text(encoding="utf-8")
    assert [p.name for p in r.pngs.values()] == [f"{i:02d}-{n}.png" for i, n in enumerate(FIGURES, 1)]
    embedded = re.findall(r'<img alt="([a-z_]+)" src="data:image/png;base64,([A-Za-z0-9+/=]+)">', page)
    assert [name for name, _ in embedded] == list(FIGURES)
    for name, b64 in embedded:
        png = base64.b64decode(b64)
        assert png.startswith(PNG_MAGIC) and png == r.pngs[name].read_bytes()
    # opens offline: nothing loaded from anywhere else
    assert "<script" not in page and "http://" not in page and "https://" not in page and "<link" not in page
    assert r.audit is not None and r.audit.clean
    assert 'id="verdict">clean in' in page
    assert r.torn_note is None and 'id="torn"' not in page
    for rule in r.audit.rules:
        assert f"<td>{rule}</td>" in page
    assert "wall_inspection" in page and "completed (exit code 0)" in page


def test_torn_log(sim_log: Path, tmp_path: Path) -> None:
    torn = tmp_path / "torn.mcap"
    data = sim_log.read_bytes()
    torn.write_bytes(data[: int(len(data) * 0.6)])
    stream = read_log(torn)
    records = list(stream)
    assert stream.torn
    r = write_report(torn, tmp_path / "torn-out")
    d = r.data
    assert d.torn and d.records == len(records)
    assert d.last_record is not None and d.last_record[0] == len(records) - 1
    assert d.last_record[1] == records[-1].topic and d.end_offset == stream.end_offset
    n_vs = sum(1 for rec in records if rec.topic == "/vehicle/state")
    assert len(track_series(d)["ned"]) == n_vs < len(collect(sim_log).v_t)
    assert r.torn_note is not None
    assert f"record #{len(records) - 1} ({records[-1].topic}" in r.torn_note
    assert f"at byte {stream.end_offset} of {len(data) * 6 // 10}" in r.torn_note
    page = r.html.read_text(encoding="utf-8")
    assert 'id="torn"' in page and f"record #{len(records) - 1}" in page
    assert r.audit is not None and "log_complete" in {v.rule for v in r.audit.violations}
    assert all(p.read_bytes().startswith(PNG_MAGIC) for p in r.pngs.values())


def test_progress_is_reported_as_the_file_is_read(sim_log: Path) -> None:
    seen: list[float] = []
    collect(sim_log, progress=seen.append)
    assert seen[-1] == 1.0 and seen == sorted(seen) and len(seen) >= 5


def test_cli_report_and_its_errors(sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["log", "report", str(sim_log), "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "report.html" in out and "8 figures" in out and "audit: clean" in out
    assert cli.main(["log", "report", str(sim_log)]) == 2
    err = capsys.readouterr().err
    assert "--out DIR" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["log", "report", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "Traceback" not in err
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["log", "report", str(sim_log), "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert cli.main(["log", "report", str(sim_log), "--out", str(tmp_path / "u"), "--ulog", str(f)]) == 2
    err = capsys.readouterr().err
    assert "not a readable ULog" in err and len(err.strip().splitlines()) == 1


def test_report_of_a_shipped_older_log(tmp_path: Path) -> None:
    """The pre-latch log of issue #16 (tests/flightlog/data): a failsafe at a confirm; the
    report's timeline carries the decision and its audit the violations `log audit` finds."""
    src = Path(__file__).parent / "data" / "wall_inspection_battery_at_confirm_prefix.mcap"
    log = tmp_path / "old.mcap"
    shutil.copy(src, log)
    r = write_report(log, tmp_path / "old")
    safety = [i for i in timeline_items(r.data) if i.kind == "safety"]
    assert safety and safety[0].text.startswith("battery_low")
    assert r.audit is not None and {"after_failsafe", "stowed_before_vehicle_action"} <= {
        v.rule for v in r.audit.violations
    }
    assert "battery_low" in r.html.read_text(encoding="utf-8")


@pytest.mark.parametrize("gps", [True, False], ids=["gps_time", "altitude_xcorr"])
def test_report_with_a_ulog_of_the_same_flight(sim_log: Path, tmp_path: Path, gps: bool) -> None:
    """A ULog made from the simulator run's own vehicle states, as PX4 would have logged them:
    booted 25 s before our first record, its local frame shifted from ours. The report finds
    the shift of the clocks (exactly with GPS time, to the 50 ms grid by the altitude) and of
    the frames, and draws PX4's traces on ours."""
    from test_report_ulog import px4_ulog

    d = collect(sim_log)
    ok = np.all(np.isfinite(d.v_pos), axis=1)
    wall, ned = d.v_wall[ok], d.v_pos[ok]
    boot = wall[0] - 25.0
    off = np.array([1.5, -0.75, 0.25])
    ulg = tmp_path / "px4.ulg"
    px4_ulog(ulg, wall, ned, boot_unix_s=boot, frame_offset=off, gps=gps)
    r = write_report(sim_log, tmp_path / "out", ulog=ulg)
    px4 = r.px4
    assert px4 is not None
    assert px4.alignment.method == ("gps_time" if gps else "altitude_xcorr")
    assert px4.alignment.offset_s == pytest.approx(boot, abs=1e-3 if gps else 0.06)
    np.testing.assert_allclose(px4.frame_offset_ned_m, off, atol=0.02)
    # Unix time → t_s is the straight line through our records (t_s runs 4x the wall clock here,
    # and each record is written a little after its t_s was taken): each PX4 sample lands on our
    # record of the same instant to within that record's own distance from the line (a record a
    # loaded machine wrote late is off the line by its delay, the others are not) plus the clock
    # shift's error (1 ms with GPS time, the 50 ms grid of the altitude's: times 4 in t_s)
    fit = np.polyval(np.polyfit(wall - wall[0], d.v_t[ok], 1), wall - wall[0])
    off_line = np.abs(fit - d.v_t[ok])
    assert np.median(off_line) < 0.05  # the records do follow the line
    assert px4.t_pos.shape == d.v_t[ok].shape
    miss = np.abs(px4.t_pos - d.v_t[ok]) - off_line
    assert np.max(miss) <= (0.01 if gps else 4 * 0.06), np.sort(miss)[-5:]
    np.testing.assert_allclose(px4.pos, ned, atol=0.02)
    items = [i.text for i in timeline_items(d, px4)]
    assert "PX4 nav state AUTO_TAKEOFF" in items and "PX4 failsafe_flags.battery_warning raised" in items
    page = r.html.read_text(encoding="utf-8")
    assert px4.alignment.detail.split(":")[0] in page and "PX4 nav state AUTO_RTL" in page
