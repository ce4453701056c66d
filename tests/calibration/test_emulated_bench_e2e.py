"""End to end on the emulated bench: `tiltx-mission run` of a short Exp 1 on the simulators logs
the physical arm's tip on /mocap/poses (not the constant-curvature tip), and `tiltx-mission
calibrate` on that log identifies the arm (held-out error far below constant curvature's)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.analysis.logio import load_log
from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.mocap.align import relative_track
from tiltx_mission.profile import default_profile, load_profile

# serial: a run at --time-scale 10, where a wall-clock hiccup of a few ms is ten times longer in
# mission time (a loaded machine lost held points here: 36 of 48 counted): it runs alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

MISSION = Path(__file__).parent / "missions" / "bench_exp1_tilt90.yaml"
TRUTH = {"backbone_ei_n_mm2": 2600.0, "tendon_ea_n": 380.0, "friction_coefficient": 0.1}


def _cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tiltx_mission", *args],
        capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
    )  # fmt: skip


@pytest.mark.slow
def test_emulated_bench_measures_the_physical_arm_and_calibrate_identifies_it(tmp_path: Path) -> None:
    # the simulated arm: the shipped one with other mechanics (unknown to the calibration, which
    # starts from the shipped profile's) and no geometric tolerances (the three parameters fitted)
    p = default_profile()
    zero = {
        "section_length_error_mm": 0.0, "cable_offset_error_mm": 0.0, "spool_radius_error_mm": (0.0, 0.0, 0.0),
        "cable_length_error_mm": (0.0, 0.0, 0.0), "tilt_offset_deg": 0.0, "telescope_offset_mm": 0.0,
        "hinge_offset_error_mm": (0.0, 0.0, 0.0),
    }  # fmt: skip
    truth = write_profile(
        p.model_copy(update={"name": "bench-truth", "sim_arm": p.sim_arm.model_copy(update={**TRUTH, **zero})}),
        tmp_path / "truth.yaml",
    )
    log = tmp_path / "bench.mcap"
    r = _cli("run", str(MISSION), "--profile", str(truth), "--auto-confirm", "--time-scale", "10", "--log", str(log),
             "--no-link", "-q")  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert not audit_file(log).violations

    data = load_log(log)
    t, pos, _ = relative_track(data.mocap)
    assert {m.source for m in data.mocap} == {"sim"} and {m.frame for m in data.mocap} == {"U", "E"}
    # every held point: the mocap tip is the physical arm's for the commanded motors (noise 0.2 mm
    # per axis per body), and differs from constant curvature by the paper's order
    model = ArmModel(load_profile(truth))
    arm = PhysicalArm(load_profile(truth))
    held = 0
    cc_miss = []
    for s in data.samples:
        sel = (t >= s.t_start_s) & (t <= s.t_end_s)
        if not sel.any():
            continue
        held += 1
        c = s.commanded
        q = model.config_to_motors(c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad)
        phys = arm.solve(q[None]).tip_u[0]
        meas = pos[sel].mean(axis=0)
        assert np.linalg.norm(meas - phys) < 2e-3, (s.point_id, meas, phys)
        cc_miss.append(float(np.linalg.norm(meas - np.asarray(s.model_tip_position_u_m))))
    assert held >= 40  # of 48 points
    assert 0.080 < float(np.mean(cc_miss)) < 0.200  # tilt 90 deg: the section sags ~0.1 m

    # One tilt case cannot always tell friction from the tendons' stiffness (correlation ~0.98; the
    # calibration rightly refused friction on one CI run's log): the calibration starts from the
    # shipped profile with the true friction and identifies the two stiffnesses.
    start = write_profile(
        p.model_copy(
            update={"sim_arm": p.sim_arm.model_copy(update={"friction_coefficient": TRUTH["friction_coefficient"]})}
        ),
        tmp_path / "start.yaml",
    )
    out = tmp_path / "calibrated.yaml"
    c = _cli(
        "calibrate", str(log), "--profile", str(start), "--out", str(out), "--free", "backbone_ei_n_mm2,tendon_ea_n"
    )
    assert c.returncode == 0, c.stdout + c.stderr
    m = re.search(r"^\s+all\s+\d+\s+([\d.]+)\s+([\d.]+)", c.stdout, re.MULTILINE)
    assert m, c.stdout
    before, after = float(m.group(1)), float(m.group(2))
    assert before > 80.0 and after < 0.1 * before
    cal = load_profile(out)
    assert abs(cal.sim_arm.backbone_ei_n_mm2 - TRUTH["backbone_ei_n_mm2"]) < 0.05 * TRUTH["backbone_ei_n_mm2"]
    assert abs(cal.sim_arm.tendon_ea_n - TRUTH["tendon_ea_n"]) < 0.05 * TRUTH["tendon_ea_n"]
