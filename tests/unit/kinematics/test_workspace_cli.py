"""Workspace reach figures and plot; the `kinematics` CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.cli import main
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.workspace import plot_workspace, reach_report, sample_workspace
from tiltx_mission.profile import default_profile, default_profile_path

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = ArmModel()
P = default_profile()


def test_reach_figures_are_the_geometric_extremes() -> None:
    pts, cfg = sample_workspace(M)
    assert M.within_limits(*cfg.T).all()
    r = reach_report(M, pts)
    g = P.geometry
    hx, _, hz = g.hinge_offset.m
    straight_ahead = hx + g.s_m + g.extension_range_m[1] + g.section_length_m
    assert r.forward_reach_m == pytest.approx(straight_ahead, abs=1e-12)
    assert r.required_forward_reach_m == pytest.approx(0.377)
    assert r.forward_margin_m == pytest.approx(straight_ahead - 0.377)
    assert r.hinge_reach_m == pytest.approx(g.s_m + 0.075 + g.section_length_m)
    # no sample is farther from the hinge than the straight, fully extended arm
    hinge = np.array([hx, 0.0, -hz])
    assert np.linalg.norm(pts - hinge, axis=-1).max() <= r.hinge_reach_m + 1e-12
    # a random denser sample never beats the reported maxima
    rng = np.random.default_rng(0)
    n = 20000
    extra = M.tip_position_u(
        rng.uniform(0, math.pi / 2, n), rng.uniform(0, 0.075, n), rng.uniform(0, 7.5, n), rng.uniform(-4, 4, n)
    )
    assert extra[:, 0].max() <= r.forward_reach_m + 1e-12
    assert np.linalg.norm(extra, axis=-1).max() <= r.total_reach_m + 1e-3
    text = "\n".join(r.lines())
    assert "377 mm" in text and "590 mm" in text and "PLACEHOLDER" in text


def test_plot_writes_a_png(tmp_path: Path) -> None:
    out = plot_workspace(M, tmp_path / "ws.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 50_000


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["kinematics", *argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_cli_fk_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "fk", "--tilt-deg", "90", "--extension-mm", "75")
    assert code == 0 and "tip in {U}" in out and "(466.00, 0.00, -40.00) mm" in out
    code, out, _ = _run(capsys, "fk", "--tilt-deg", "30", "--kappa-per-m", "3", "--phi-deg", "45", "--json")
    d = json.loads(out)
    np.testing.assert_allclose(
        np.array(d["tip_u_mm"]) / 1e3, M.tip_position_u(math.radians(30), 0, 3, math.radians(45)), atol=1e-12
    )
    assert list(d["servo_angles_deg"]) == ["tendon1", "tendon2", "tendon3", "tilt", "telescope"]
    assert d["tip_frd_mm"][2] == pytest.approx(-d["tip_u_mm"][2])


def test_cli_limit_and_input_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = _run(capsys, "fk", "--tilt-deg", "95")
    assert code == 2 and err.strip() == "tiltx-mission kinematics: error: tilt 95.0 deg above max 90.0 deg by 5.0 deg"
    code, _, err = _run(capsys, "fk", "--kappa-per-m", "nan")
    assert code == 2 and "finite" in err and len(err.strip().splitlines()) == 1
    code, _, err = _run(capsys, "ik", "--target-mm", "1000", "0", "0")
    assert code == 2 and "unreachable" in err and "nearest reachable point" in err
    assert len(err.strip().splitlines()) == 1


def test_cli_ik_round_trips(capsys: pytest.CaptureFixture[str]) -> None:
    tip = M.tip_position_u(0.4, 0.03, 4.0, 1.0) * 1e3
    code, out, _ = _run(capsys, "ik", "--target-mm", *(f"{v:.6f}" for v in tip), "--json")
    d = json.loads(out)
    assert code == 0 and d["error_mm"] < 1e-5
    np.testing.assert_allclose(d["tip_u_mm"], tip, atol=1e-5)
    code, out, _ = _run(capsys, "ik", "--target-mm", *(f"{v:.6f}" for v in tip), "--tilt-deg", f"{math.degrees(0.4)}")
    assert code == 0 and "reached" in out and "servo angles" in out
    code, out, _ = _run(capsys, "ik", "--target-mm", *(f"{v:.6f}" for v in tip), "--approach", "1", "0", "0", "--json")
    d = json.loads(out)
    assert code == 0 and d["error_mm"] < 1e-5
    assert d["approach_error_deg"] == pytest.approx(math.degrees(math.acos(d["tip_tangent_u"][0])), abs=1e-4)
    hinge_tip = M.fk_hinge(0.4, 0.03, 4.0, 1.0)[:3, 3] * 1e3
    code, out, _ = _run(capsys, "ik", "--target-mm", *(f"{v:.6f}" for v in hinge_tip), "--frame", "H", "--json")
    np.testing.assert_allclose(json.loads(out)["tip_u_mm"], tip, atol=1e-5)


def test_cli_grid_and_workspace(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = _run(capsys, "grid", "--tilt-deg", "90", "--slice", "1", "--json")
    rows = json.loads(out)
    assert code == 0 and [r["point_id"] for r in rows] == [f"P{i}" for i in range(13, 25)]
    code, out, _ = _run(capsys, "grid")
    assert code == 0 and "P60" in out
    png = tmp_path / "w.png"
    code, out, _ = _run(capsys, "workspace", "--plot", str(png))
    assert code == 0 and "forward reach" in out and png.exists()


def test_cli_profile_option(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from ruamel.yaml import YAML

    yaml = YAML()
    data = yaml.load(default_profile_path())
    data["geometry"]["section_length_mm"] = 250
    f = tmp_path / "long.yaml"
    with f.open("w") as fh:
        yaml.dump(data, fh)
    code, out, _ = _run(capsys, "fk", "--profile", str(f), "--json")
    assert code == 0 and json.loads(out)["tip_u_mm"][2] == pytest.approx(-(40 + 131 + 250))
    bad = tmp_path / "bad.yaml"
    bad.write_text(f.read_text().replace("section_length_mm: 250", "section_length_mm: -5"))
    code, _, err = _run(capsys, "fk", "--profile", str(bad))
    assert code == 2 and "section_length_mm" in err
