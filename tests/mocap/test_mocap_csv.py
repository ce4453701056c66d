"""Import of a Motive CSV export (generated in Motive's layout)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.errors import UserError
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.motive_csv import read_motive_csv, write_motive_csv

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def _file(tmp_path: Path, units: str = "Meters", scale: float = 1.0) -> Path:
    q1 = tuple(qt.normalize([0.9, 0.1, 0.2, -0.1]))
    track_u = [((1.0 * scale, 0.5 * scale, 2.0 * scale), q1)] * 3
    track_e: list = [
        ((1.1 * scale, 0.2 * scale, 2.0 * scale), (1.0, 0.0, 0.0, 0.0)),
        None,
        ((1.2 * scale, 0.2 * scale, 2.0 * scale), (0.0, 0.0, 1.0, 0.0)),
    ]
    track_x = [((9.0, 9.0, 9.0), (1.0, 0.0, 0.0, 0.0))] * 3
    path = tmp_path / "take.csv"
    write_motive_csv(
        path,
        [0.0, 1 / 120, 2 / 120],
        [("TiltX_UAV", 1, track_u), ("TiltX_EE", 7, track_e), ("Other", 3, track_x)],
        units=units,
    )  # type: ignore[list-item]
    return path


CFG = MocapConfig(up_axis="z", bodies=[BodyMap(frame="U", name="TiltX_UAV"), BodyMap(frame="E", id=7)])


def test_reads_rigid_bodies_skips_markers_and_untracked_frames(tmp_path: Path) -> None:
    take = read_motive_csv(_file(tmp_path), CFG, offset_s=10.0)
    assert take.metadata["Rotation Type"] == "Quaternion"
    assert take.bodies_found == {"U": "TiltX_UAV (1)", "E": "TiltX_EE (7)"}
    us = [p for p in take.poses if p.frame == "U"]
    es = [p for p in take.poses if p.frame == "E"]
    assert len(us) == 3 and len(es) == 2  # the E cells of frame 1 are empty
    assert [p.t_s for p in es] == pytest.approx([10.0, 10.0 + 2 / 120])
    np.testing.assert_allclose(es[1].position_m, (1.2, 0.2, 2.0), atol=1e-9)
    # X,Y,Z,W in the file → (w,x,y,z); z-up FLU config: no axes change
    assert qt.angle_between_rad(us[0].q, [0.9, 0.1, 0.2, -0.1]) < 1e-7
    assert qt.angle_between_rad(es[1].q, [0.0, 0.0, 1.0, 0.0]) < 1e-7
    assert all(p.source == "motive_csv" for p in take.poses)


def test_millimetres_and_y_up_conversion(tmp_path: Path) -> None:
    cfg = CFG.model_copy(update={"up_axis": "y"})
    take = read_motive_csv(_file(tmp_path, "Millimeters", 1000.0), cfg)
    e0 = next(p for p in take.poses if p.frame == "E")
    np.testing.assert_allclose(e0.position_m, (1.1, 0.2, 2.0), atol=1e-9)
    # body at identity in a y-up world: the frame is R_x(−90°) of it (see tiltx_mission.mocap)
    assert qt.angle_between_rad(e0.q, qt.from_axis_angle([1, 0, 0], -np.pi / 2)) < 1e-7


def test_errors_name_the_file_and_problem(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no such Motive CSV"):
        read_motive_csv(tmp_path / "missing.csv", CFG)
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(UserError, match="not a Motive CSV export"):
        read_motive_csv(bad, CFG)
    euler = _file(tmp_path)
    euler.write_text(euler.read_text().replace("Quaternion", "XYZ"))
    with pytest.raises(UserError, match="Rotation Type: Quaternion"):
        read_motive_csv(euler, CFG)
    with pytest.raises(UserError, match=r"no rigid body matches.*TiltX_UAV \(1\)"):
        read_motive_csv(_file(tmp_path), MocapConfig(bodies=[BodyMap(frame="U", name="nope")]))
