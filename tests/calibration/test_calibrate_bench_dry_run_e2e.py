"""End to end (#29): `tiltx-mission calibrate LOG --out P` with its default options on a fresh dry
run of the shipped missions/bench_workspace.yaml at time scale 50 — the emulated bench measuring
the shipped sim arm, the servos lagging their goals into the holds — succeeds, finds the settled
part of each hold from the data, and prints its held-out table.

The mission is the shipped file with its repeat count cut from 3 to 1 (the same six tilt/extension
cases and slices, a third of the wall time); docs/analysis.md has the three-repeat figures."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.profile import load_profile

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "bench_workspace.yaml"

# serial: a run at --time-scale 50, where a wall-clock hiccup of a few ms is fifty times longer in
# mission time: it runs alone (tests/run_suite.sh). slow: ~1.5 min run + ~0.5 min calibration.
pytestmark = [pytest.mark.serial, pytest.mark.slow]


def _cli(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tiltx_mission", *args],
        capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL, cwd=ROOT,
    )  # fmt: skip


def test_calibrate_with_default_options_on_a_fresh_bench_workspace_dry_run(tmp_path: Path) -> None:
    text = MISSION.read_text()
    assert text.count("    times: 3\n") == 1
    mission = tmp_path / "bench_workspace_1.yaml"
    mission.write_text(text.replace("    times: 3\n", "    times: 1\n"))
    log = tmp_path / "bw.mcap"
    r = _cli("run", str(mission), "--auto-confirm", "--time-scale", "50", "--log", str(log), "--no-link", "-q",
             timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert not audit_file(log).violations

    out = tmp_path / "bw_cal.yaml"
    c = _cli("calibrate", str(log), "--out", str(out), timeout=600)
    assert c.returncode == 0, c.stdout + c.stderr
    assert "settled (servos at their goals, then the measured tip at rest) after: median" in c.stdout
    assert "converged" in c.stdout and "NOT CONVERGED" not in c.stdout
    assert "held-out tip error per slice" in c.stdout
    rows = {int(m.group(1)): (float(m.group(2)), float(m.group(3)))
            for m in re.finditer(r"^\s+(\d)\s+\d+\s+([\d.]+)\s+([\d.]+)\s*$", c.stdout, re.MULTILINE)}  # fmt: skip
    assert set(rows) == {1, 2, 3, 4}, c.stdout
    m = re.search(r"^\s+all\s+(\d+)\s+([\d.]+)\s+([\d.]+)", c.stdout, re.MULTILINE)
    assert m, c.stdout
    holds, before, after = int(m.group(1)), float(m.group(2)), float(m.group(3))
    assert holds >= 150  # of 288: the holds whose servos arrived with 3 tip samples to spare
    assert before > 80.0  # constant curvature against the shipped sim arm: ~110 mm
    assert after < 2.0 and after < before / 20
    cal = load_profile(out)
    assert cal.calibrated
    header = [x for x in out.read_text().splitlines() if x.startswith("#")]
    assert any(x.startswith("#   section_length_mm: ") for x in header)
    assert all(" ± " in x or "at bound" in x or "not identified" in x for x in header if x.startswith("#   "))
