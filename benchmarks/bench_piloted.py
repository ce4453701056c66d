"""Piloted flight figures (issue #25) on the simulators: the piloted wall inspection flown by the
simulated pilot (``run --sim-pilot``: POSCTL by the guidance, 0.35 s reaction time, an unsteady
hand) for a few pilot seeds. Prints, per run and over all: the time from the pilot's stable hover
to the arm moving (the operator's auto-confirm, 0.5 s, is in it) and the distance the pilot held
from the hover point while the tip was inserted, as a ratio to the mission's drift tolerance (the
limit the failsafe enforces). The same figures of a PX4 SITL run come from its log
(``tiltx_mission.flightlog.piloted``; tests/sitl/test_sitl_piloted.py prints them with ``-s``).

    nice -n 5 .venv/bin/python benchmarks/bench_piloted.py [--runs 3] [--time-scale 4]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tiltx_mission.flightlog.piloted import piloted_figures_of
from tiltx_mission.mission.plan import load_mission

ROOT = Path(__file__).parents[1]
WALL = ROOT / "missions" / "wall_inspection_piloted.yaml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--time-scale", type=float, default=4.0)
    a = ap.parse_args()
    m = load_mission(WALL).mission
    drift = m.failsafe.drift_tolerance_m or m.vehicle.hold_tolerance_m
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(a.runs):
            log = Path(tmp) / f"run{seed}.mcap"
            cmd = [sys.executable, "-m", "tiltx_mission", "run", str(WALL), "--sim-pilot", "--sim-pilot-seed",
                   str(seed), "--time-scale", str(a.time_scale), "--auto-confirm", "--no-link", "--quiet",
                   "--log", str(log)]  # fmt: skip
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            if r.returncode != 0:
                print(f"seed {seed}: exit {r.returncode}\n{r.stdout}{r.stderr}")
                continue
            f = piloted_figures_of(log)
            rows.append(f)
            print(f"seed {seed}: stable hover -> arm moving {f.hover_to_arm_s:.2f} s; insertion: max "
                  f"{f.insertion_max_m * 1000:.0f} mm, rms {f.insertion_rms_m * 1000:.0f} mm from the hover point "
                  f"({f.insertion_samples} states)")  # fmt: skip
    if not rows:
        sys.exit("no run completed")
    worst = max(f.insertion_max_m or 0.0 for f in rows)
    print(f"over {len(rows)} runs: stable hover -> arm moving median "
          f"{statistics.median(f.hover_to_arm_s or 0.0 for f in rows):.2f} s; insertion max {worst * 1000:.0f} mm = "
          f"{worst / drift:.2f} x the drift tolerance ({drift * 1000:.0f} mm)")  # fmt: skip


if __name__ == "__main__":
    main()
