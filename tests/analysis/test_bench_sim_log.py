"""The analysis on a real simulator log of bench_workspace: the shipped mission, shortened (one
tilt/extension case, slices 1-2, one repeat, 0.5 s holds) and run with `tiltx-mission run` on the
built-in simulators without the emulated motion capture (``--no-sim-mocap``: the measured tip of
/manipulator/state is the constant-curvature FK of the measured servo angles); then
`tiltx-mission analyze` on its log. With the emulated bench's mocap: tests/calibration/."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

from ruamel.yaml import YAML

ROOT = Path(__file__).parents[2]


def test_analyze_a_simulated_bench_workspace_run(tmp_path: Path) -> None:
    y = YAML()
    mission = y.load((ROOT / "missions" / "bench_workspace.yaml").read_text())
    block = next(s for s in mission["steps"] if s["do"] == "repeat")
    block["times"] = 1
    block["steps"] = block["steps"][1:2]  # tilt 30 deg, extension 0
    block["steps"][0]["hold_point_s"] = 0.5
    block["steps"][0]["slices"] = [1, 2]
    short = tmp_path / "bench_short.yaml"
    with short.open("w") as f:
        y.dump(mission, f)
    log = tmp_path / "bench.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(short), "--auto-confirm", "--time-scale", "8",
         "--log", str(log), "--no-link", "-q", "--no-sim-mocap"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    out = tmp_path / "out"
    a = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "analyze", str(log), "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert a.returncode == 0, a.stdout + a.stderr
    rows = list(csv.DictReader((out / "slice_errors.csv").open()))
    assert {(row["experiment"], row["condition"], row["slice"]) for row in rows} == {
        ("exp1", "propellers_off", "1"),
        ("exp1", "propellers_off", "2"),
    }
    for row in rows:
        assert int(row["n_holds"]) == 12  # twelve bend-plane angles per slice, each held once
        # the simulator's servos follow their goals: the measured tip is the model's within 1 mm
        assert float(row["pos_err_mean_mm"]) < 1.0
    points = list(csv.DictReader((out / "point_errors.csv").open()))
    ids = {p["point_id"] for p in points}
    assert {f"P{i}" for i in range(13, 25)} <= ids  # slice 1 is P13..P24, as in the paper's figures
    assert (out / "exp1_error_per_slice.png").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary
