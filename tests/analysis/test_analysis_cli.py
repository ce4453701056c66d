"""`tiltx-mission analyze` end to end on generated logs (and `mocap import`)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from analysis_synth import build, write_log

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.cli import main
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.frames import body_to_frame, frame_to_body
from tiltx_mission.mocap.motive_csv import write_motive_csv

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

OFFSET_S = 42.125  # t_log = t_mocap + OFFSET_S
FIGURES = {
    "exp1_xyz_tilt0_ext75.png",
    "exp1_xyz_tilt90_ext0.png",
    "exp1_error_per_slice.png",
    "downwash_position_error.png",
    "downwash_orientation_error.png",
}
CONFIG_YAML = """\
up_axis: y
bodies:
  - {frame: U, name: TiltX_UAV}
  - {frame: E, id: 5}
"""


@pytest.fixture(scope="module")
def synth():  # type: ignore[no-untyped-def]
    return build()


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _check_metrics(out: Path) -> None:
    slices = _rows(out / "slice_errors.csv")
    exp1 = [r for r in slices if r["condition"] == "propellers_off"]
    assert len(exp1) == 4
    for r in exp1:
        assert (r["reference"], r["pos_err_mean_mm"], r["pos_err_std_mm"]) == ("model", "3.000", "1.000")
        assert (r["ori_err_mean_deg"], r["ori_err_std_deg"]) == ("2.000", "1.000")
        assert r["n_samples"] == "24"
    down = [r for r in slices if r["condition"] != "propellers_off"]
    assert {(r["condition"], r["tilt_deg"], r["extension_mm"]) for r in down} == {
        ("free", "0", "75"),
        ("wall", "90", "0"),
    }
    for r in down:
        assert (r["reference"], r["pos_err_mean_mm"], r["pos_err_std_mm"]) == ("propellers_off_mean", "3.000", "2.000")
        assert (r["ori_err_mean_deg"], r["ori_err_std_deg"]) == ("1.500", "1.000")
    points = _rows(out / "point_errors.csv")
    assert len(points) == 2 * 2 * 3 + 2 * 3
    p1 = next(
        r for r in points if r["condition"] == "propellers_off" and r["point_id"] == "P1" and r["tilt_deg"] == "0"
    )
    # the propellers-off mean is the model by construction
    for a in "xyz":
        assert float(p1[f"measured_{a}_mm"]) == pytest.approx(float(p1[f"reference_{a}_mm"]), abs=2e-3)
    for name in FIGURES:
        f = out / name
        assert f.stat().st_size > 10_000 and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_analyze_a_log_without_mocap(tmp_path: Path, synth, capsys) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / "bench.mcap"
    write_log(log, synth)
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "poses: /manipulator/state measured tip" in text
    assert "pos_err_mean_mm" in text and "propellers_off_mean" in text
    _check_metrics(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mocap_offset_s"] is None and summary["notes"] == []


def _mocap_from_synth(synth, cfg: MocapConfig):  # type: ignore[no-untyped-def]
    """The synthetic tip track as Motive would record it: {U} parked and yawed in a y-up room,
    {E} = T_MU · T_UE, both as rigid-body poses."""
    from tiltx_mission.mocap.frames import frame_axes_in_mocap

    c = frame_axes_in_mocap(cfg)
    q_mu = qt.multiply(qt.from_axis_angle(c[:, 2], math.radians(25.0)), qt.from_matrix(c))
    p_mu = np.array([0.8, 0.95, -1.3])
    bu, be = BodyMap(frame="U", name="TiltX_UAV"), BodyMap(frame="E", id=5)
    track_u, track_e = [], []
    for p, q in zip(synth.track_p, synth.track_q, strict=True):
        p_me, q_me = qt.compose(p_mu, q_mu, p, q)
        track_u.append(tuple(map(tuple, frame_to_body(cfg, bu, p_mu, q_mu))))
        track_e.append(tuple(map(tuple, frame_to_body(cfg, be, p_me, q_me))))
    return [t - OFFSET_S for t in synth.track_t], track_u, track_e, bu, be


def test_analyze_with_a_motive_csv_estimates_the_offset(tmp_path: Path, synth, capsys) -> None:  # type: ignore[no-untyped-def]
    cfg_path = tmp_path / "mocap.yaml"
    cfg_path.write_text(CONFIG_YAML)
    cfg = MocapConfig.model_validate(
        {"up_axis": "y", "bodies": [{"frame": "U", "name": "TiltX_UAV"}, {"frame": "E", "id": 5}]}
    )
    times, tu, te, _, _ = _mocap_from_synth(synth, cfg)
    take = tmp_path / "take.csv"
    write_motive_csv(take, times, [("TiltX_UAV", 1, tu), ("TiltX_EE", 5, te)])
    log = tmp_path / "bench.mcap"
    write_log(log, synth)
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--mocap", str(take), "--mocap-config", str(cfg_path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "poses: mocap take.csv" in text and "estimated by cross-correlation" in text
    _check_metrics(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mocap_offset_estimated"] is True
    assert summary["mocap_offset_s"] == pytest.approx(OFFSET_S, abs=0.002)

    # the same with the offset given, and through `mocap import` → MCAP
    out2 = tmp_path / "out2"
    mc = tmp_path / "take.mcap"
    assert main(["mocap", "import", str(take), "--config", str(cfg_path), "--out", str(mc)]) == 0
    assert (
        main(
            [
                "analyze",
                str(log),
                "--mocap",
                str(mc),
                "--mocap-config",
                str(cfg_path),
                "--mocap-offset-s",
                str(OFFSET_S),
                "--out",
                str(out2),
            ]
        )
        == 0
    )
    _check_metrics(out2)
    assert json.loads((out2 / "summary.json").read_text())["mocap_offset_s"] == OFFSET_S


def test_analyze_uses_mocap_poses_in_the_log(tmp_path: Path, synth) -> None:  # type: ignore[no-untyped-def]
    cfg = MocapConfig(bodies=[BodyMap(frame="U", name="TiltX_UAV"), BodyMap(frame="E", id=5)])
    times, tu, te, bu, be = _mocap_from_synth(synth, cfg)
    poses: list[MocapPose] = []
    for t, u, e in zip(times, tu, te, strict=True):
        poses.append(body_to_frame(cfg, bu, t + OFFSET_S, u[0], u[1], source="natnet"))
        poses.append(body_to_frame(cfg, be, t + OFFSET_S, e[0], e[1], source="natnet"))
    log = tmp_path / "bench.mcap"
    write_log(log, synth, states=False, mocap=poses)
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    _check_metrics(out)
    assert json.loads((out / "summary.json").read_text())["source"] == "mocap /mocap/poses"


def test_user_errors_are_one_line(tmp_path: Path, synth, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["analyze", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such file" in err
    log = tmp_path / "empty.mcap"
    write_log(log, build(repeats=1).__class__())  # a log with no messages at all
    assert main(["analyze", str(log), "--out", str(tmp_path / "o")]) == 2
    assert "no /bench/samples" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap")
    assert main(["analyze", str(junk), "--out", str(tmp_path / "o")]) == 2
    assert "not an MCAP" in capsys.readouterr().err


def _flightlog(path: Path, synth, *, close: bool = True) -> None:  # type: ignore[no-untyped-def]
    from tiltx_mission.flightlog import FlightLogWriter

    w = FlightLogWriter(path)
    items = [("/manipulator/state", m, m.t_s) for m in synth.states] + [
        ("/bench/samples", m, m.t_end_s) for m in synth.samples
    ]
    for topic, m, _ in sorted(items, key=lambda x: x[2]):
        w.write(topic, m)
    if close:
        w.close(outcome="completed")


def test_analyze_a_log_of_the_project_flight_log_writer(tmp_path: Path, synth) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / "run.mcap"
    _flightlog(log, synth)
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out), "--no-figures"]) == 0
    slices = _rows(out / "slice_errors.csv")
    assert {(r["pos_err_mean_mm"], r["pos_err_std_mm"]) for r in slices} == {("3.000", "1.000"), ("3.000", "2.000")}
    assert not list(out.glob("*.png"))


def test_analyze_a_torn_log(tmp_path: Path, synth) -> None:  # type: ignore[no-untyped-def]
    # a writer killed mid-run: no summary, no footer, the last record cut in half
    log = tmp_path / "run.mcap"
    _flightlog(log, synth, close=False)
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - 37])
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out), "--no-figures"]) == 0
    slices = _rows(out / "slice_errors.csv")
    exp1 = [r for r in slices if r["condition"] == "propellers_off"]
    assert len(exp1) == 4 and all(r["pos_err_mean_mm"] == "3.000" for r in exp1)
