"""Calibration of the physical arm from synthetic Exp 1 bench data (truth known, unknown to the fit)."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import (
    NotIdentifiable,
    calibrated_profile,
    fit,
    synthesize_exp1,
    write_profile,
)
from tiltx_mission.flightlog import FlightLogWriter
from tiltx_mission.kinematics import ArmModel, quaternion_from_matrix
from tiltx_mission.kinematics.physical import PhysicalArm, mechanics_from_sim, tolerances_from_sim
from tiltx_mission.messages import ArmConfig, BenchSample, MocapPose
from tiltx_mission.profile import default_profile, load_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

PROFILE = default_profile()
MODEL = ArmModel(PROFILE)
# the truth: the shipped sim arm's tolerances, mechanics the profile does not know
TRUTH = PhysicalArm(
    PROFILE,
    replace(mechanics_from_sim(PROFILE.sim_arm), ei=2.6e-3, tendon_ea=380.0, friction=0.1),
    tolerances_from_sim(PROFILE.sim_arm),
)
TRUE = {
    "section_length_mm": 5.0, "cable_offset_mm": -2.0, "spool_radius_1_mm": 0.5, "spool_radius_2_mm": -0.3,
    "spool_radius_3_mm": 0.2, "cable_length_1_mm": 1.5, "cable_length_2_mm": 1.0, "cable_length_3_mm": 1.2,
    "tilt_offset_deg": 1.0, "telescope_offset_mm": 2.0, "hinge_x_mm": 2.0, "hinge_y_mm": -1.0, "hinge_z_mm": 3.0,
    "backbone_ei_n_mm2": 2600.0, "tendon_ea_n": 380.0, "friction_coefficient": 0.1,
}  # fmt: skip


@pytest.fixture(scope="module")
def exp1() -> object:
    return synthesize_exp1(TRUTH, MODEL, repeats=2, noise_m=0.2e-3, seed=3)


def test_parameters_recovered_within_their_uncertainty(exp1: object) -> None:
    res = fit(exp1, PROFILE)  # type: ignore[arg-type]
    assert res.rms_m < 0.5e-3
    for name, true in TRUE.items():
        err = abs(res.values[name] - true)
        assert err < 3.0 * res.sigma[name], (name, res.values[name], true, res.sigma[name])
        assert res.sigma[name] > 0


def test_one_tilt_cannot_tell_the_telescope_offset_from_the_hinge() -> None:
    data = synthesize_exp1(TRUTH, MODEL, cases=[(0, 0), (0, 75)], repeats=1, seed=1)
    with pytest.raises(NotIdentifiable) as exc:
        fit(data, PROFILE)
    assert "telescope_offset_mm" in exc.value.names and "hinge_z_mm" in exc.value.names
    assert "telescope_offset_mm: not determined" in str(exc.value)


def test_calibrated_profile_reproduces_the_fitted_model(tmp_path: Path, exp1: object) -> None:
    res = fit(exp1, PROFILE)  # type: ignore[arg-type]
    path = write_profile(calibrated_profile(PROFILE, res), tmp_path / "cal.yaml")
    cal = load_profile(path)
    q = exp1.q[:48]  # type: ignore[attr-defined]
    fitted = res.model.predict(res.z, q)[0]
    again = PhysicalArm(cal).solve(q).tip_u
    assert np.abs(fitted - again).max() < 1e-6
    assert cal.geometry.section_length_mm == pytest.approx(PROFILE.geometry.section_length_mm + 5.0, abs=0.5)


def _write_log(path: Path, data: object) -> None:
    with FlightLogWriter(path) as w:
        t = 0.0
        for i in range(len(data)):  # type: ignore[arg-type]
            tilt, ext = data.tilt_deg[i], data.extension_mm[i]  # type: ignore[attr-defined]
            a, b, k, ph = MODEL.motors_to_config(data.q[i])  # type: ignore[attr-defined]
            cfg = ArmConfig(tilt_rad=float(a), extension_m=float(b), kappa_per_m=float(k), phi_rad=float(ph))
            tip = data.measured_u[i]  # type: ignore[attr-defined]
            for dt in (0.1, 0.2, 0.3, 0.4):
                w.write(
                    "/mocap/poses", MocapPose(t_s=t + dt, frame="U", position_m=(0, 0, 0), q=(1, 0, 0, 0)), flush=False
                )
                w.write(
                    "/mocap/poses", MocapPose(t_s=t + dt, frame="E", position_m=tuple(tip), q=(1, 0, 0, 0)), flush=False
                )  # type: ignore[arg-type]
            w.write(
                "/bench/samples",
                BenchSample(
                    t_start_s=t, t_end_s=t + 0.5, experiment="exp1", slice=int(data.slice[i]),  # type: ignore[attr-defined]
                    point_id=data.point_id[i], repeat=int(data.repeat[i]), tilt_deg=float(tilt),  # type: ignore[attr-defined]
                    extension_mm=float(ext), commanded=cfg,
                    model_tip_position_u_m=tuple(data.model_u[i]),  # type: ignore[arg-type, attr-defined]
                    model_tip_q_u=tuple(quaternion_from_matrix(np.eye(3))),  # type: ignore[arg-type]
                ),
                flush=False,
            )  # fmt: skip
            t += 1.0


def test_calibrate_command_on_a_bench_log(tmp_path: Path) -> None:
    data = synthesize_exp1(TRUTH, MODEL, repeats=1, noise_m=0.2e-3, seed=5)
    log = tmp_path / "bench.mcap"
    _write_log(log, data)
    out = tmp_path / "cal.yaml"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "calibrate", str(log), "--out", str(out), "--holdout", "slices"],
        capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "held-out tip error per slice" in r.stdout and "strongest correlations" in r.stdout
    rows = [line.split() for line in r.stdout.splitlines() if line.strip().startswith("all ")]
    before, after = float(rows[0][2]), float(rows[0][3])
    assert after < before / 5
    cal = load_profile(out)
    assert math.isclose(cal.sim_arm.tilt_offset_deg, 1.0, abs_tol=0.1)
