"""Calibration you can trust (#29): the fit stays within the build's tolerances (friction never
below 0, a parameter on a bound reported "at bound" with no ± value), its uncertainties are
honest (they cover the truth as often as a 1-σ should), data that cannot identify a parameter
name the fewest to fix and the holds that would identify them, a fit stopped at its iteration cap
says so and writes no profile unless asked, and each hold's settled part is found from the data."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import (
    AT_BOUND,
    IDENTIFIED,
    NOT_IDENTIFIED,
    NotIdentifiable,
    calibrated_profile,
    fit,
    load_bench_logs,
    parameter_bounds,
    profile_header,
    servo_arrival,
    settle_time,
    smallest_fix,
    synthesize_exp1,
    track_noise,
    write_profile,
)
from tiltx_mission.flightlog import FlightLogWriter
from tiltx_mission.kinematics import ArmModel, quaternion_from_matrix
from tiltx_mission.kinematics.physical import PhysicalArm, Tolerances, mechanics_from_sim, tolerances_from_sim
from tiltx_mission.messages import ArmConfig, BenchSample, ManipulatorState, MocapPose, ServoState
from tiltx_mission.profile import SERVO_ROLES, default_profile, load_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

PROFILE = default_profile()
MODEL = ArmModel(PROFILE)
MECH = mechanics_from_sim(PROFILE.sim_arm)
TWO_TILTS = [(0, 0), (90, 75)]


def test_friction_is_never_below_zero_and_a_parameter_on_its_bound_has_no_sigma(tmp_path: Path) -> None:
    # data whose best unconstrained fit has negative friction (an arm with μ = -0.05: tendons that
    # friction would help, which no arm has): the fit must end on the bound μ = 0
    truth = PhysicalArm(PROFILE, replace(MECH, friction=-0.05), Tolerances())
    data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, noise_m=0.1e-3, seed=2)
    free = ["friction_coefficient", "backbone_ei_n_mm2", "tendon_ea_n"]
    res = fit(data, PROFILE, free, check=False)
    assert res.converged
    assert res.values["friction_coefficient"] == 0.0
    assert res.status["friction_coefficient"] == AT_BOUND and res.sigma["friction_coefficient"] is None
    assert "at bound (tolerance [0, 1])" in res.describe("friction_coefficient")
    # the parameters inside their bounds keep a finite uncertainty
    for n in ("backbone_ei_n_mm2", "tendon_ea_n"):
        assert res.status[n] == IDENTIFIED
        assert 0 < res.sigma[n] < math.inf  # type: ignore[operator]
    # the written profile: friction 0, the header says at bound, with no ± for it
    path = write_profile(calibrated_profile(PROFILE, res), tmp_path / "cal.yaml", profile_header(res, ["x.mcap"]))
    assert load_profile(path).sim_arm.friction_coefficient == 0.0
    line = next(x for x in path.read_text().splitlines() if "friction_coefficient:" in x and x.startswith("#"))
    assert "at bound" in line and "±" not in line


def test_a_length_beyond_the_stated_tolerance_ends_at_bound() -> None:
    # a section 12 mm longer than nominal, beyond the profile's 10 mm tolerance
    truth = PhysicalArm(PROFILE, MECH, Tolerances(section_length=12e-3))
    data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, noise_m=0.1e-3, seed=2)
    res = fit(data, PROFILE, ["section_length_mm", "backbone_ei_n_mm2"], check=False)
    assert res.values["section_length_mm"] == pytest.approx(PROFILE.tolerances.section_length_mm, abs=1e-12)
    assert res.status["section_length_mm"] == AT_BOUND and res.sigma["section_length_mm"] is None
    assert res.status["backbone_ei_n_mm2"] == IDENTIFIED


def test_friction_stays_non_negative_across_noisy_fits_of_a_frictionless_arm() -> None:
    truth = PhysicalArm(PROFILE, replace(MECH, friction=0.0), Tolerances())
    free = ["friction_coefficient", "backbone_ei_n_mm2", "tendon_ea_n"]
    seen_bound = 0
    for seed in range(4):
        data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, noise_m=0.3e-3, seed=seed)
        res = fit(data, PROFILE, free, check=False)
        mu = res.values["friction_coefficient"]
        assert mu >= 0.0
        if res.status["friction_coefficient"] == AT_BOUND:
            seen_bound += 1
            assert mu == 0.0 and res.sigma["friction_coefficient"] is None
        else:
            assert res.sigma["friction_coefficient"] is not None and abs(mu) < 3 * res.sigma["friction_coefficient"]
    assert 0 <= seen_bound <= 4


def test_the_uncertainty_covers_the_truth_as_a_one_sigma_should() -> None:
    # the same arm measured with independent noise eight times: the standardised errors
    # (fitted − true)/σ of the identified parameters must have an RMS near 1 (0.5 .. 1.8 for 8×3
    # samples), so σ is neither far too small (a pseudo-inverse's zero) nor far too large
    truth = PhysicalArm(
        PROFILE, replace(MECH, ei=2.4e-3, tendon_ea=340.0, friction=0.15), Tolerances(cable_length=(1e-3, 0, 0))
    )
    true = {"backbone_ei_n_mm2": 2400.0, "tendon_ea_n": 340.0, "cable_length_1_mm": 1.0}
    zs = []
    for seed in range(8):
        data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, noise_m=0.5e-3, seed=100 + seed)
        res = fit(data, PROFILE, list(true), check=False)
        assert res.converged
        for n, v in true.items():
            assert res.status[n] == IDENTIFIED
            zs.append((res.values[n] - v) / res.sigma[n])  # type: ignore[operator]
    rms = math.sqrt(float(np.mean(np.square(zs))))
    assert 0.5 < rms < 1.8, zs


def test_data_that_cannot_identify_name_the_fewest_to_fix_and_the_holds_that_would() -> None:
    # one tilt (0°) at two extensions cannot tell the telescope offset from the hinge's z
    truth = PhysicalArm(PROFILE, MECH, Tolerances(telescope_offset=2e-3, hinge_offset=(0.0, 0.0, 3e-3)))
    data = synthesize_exp1(truth, MODEL, cases=[(0, 0), (0, 75)], repeats=1, noise_m=0.2e-3, seed=1)
    free = ["telescope_offset_mm", "hinge_z_mm", "backbone_ei_n_mm2"]
    with pytest.raises(NotIdentifiable) as exc:
        fit(data, PROFILE, free)
    e = exc.value
    assert set(e.names) == {"telescope_offset_mm", "hinge_z_mm"}
    assert len(e.fix) == 1 and e.fix[0] in {"telescope_offset_mm", "hinge_z_mm"}
    msg = str(e)
    assert "telescope_offset_mm: not determined at all" in msg and "fix the fewest" in msg
    # the holds that identify them: another tilt (the telescope then moves the tip across z)
    assert e.suggestions and all("tilt 0 deg" not in s for s in e.suggestions)
    assert "holds" in e.suggestions[0]
    # without the check: the fit says which are not identified, with no ± value
    res = fit(data, PROFILE, free, check=False)
    assert {n for n, s in res.status.items() if s == NOT_IDENTIFIED} == {"telescope_offset_mm", "hinge_z_mm"}
    assert res.sigma["telescope_offset_mm"] is None and len(res.fix) == 1 and res.fix[0] in set(e.names)
    assert "not identified" in res.describe("hinge_z_mm")
    # ... and adding the suggested case identifies them
    tilt = float(e.suggestions[0].split("tilt ")[1].split(" deg")[0])
    ext = float(e.suggestions[0].split("extension ")[1].split(" mm")[0])
    more = synthesize_exp1(truth, MODEL, cases=[(0, 0), (0, 75), (tilt, ext)], repeats=1, noise_m=0.2e-3, seed=1)
    res2 = fit(more, PROFILE, free)
    assert all(s == IDENTIFIED for s in res2.status.values())
    assert abs(res2.values["telescope_offset_mm"] - 2.0) < 3 * res2.sigma["telescope_offset_mm"]  # type: ignore[operator]


def test_smallest_fix_on_a_known_normal_matrix() -> None:
    # p0 and p1 move the data identically (one direction between them), p2 alone: fixing either
    # of p0, p1 identifies the rest; p3 only weakly seen: it must be fixed too
    j = np.zeros((30, 4))
    rng = np.random.default_rng(0)
    a = rng.normal(size=30)
    j[:, 0] = a
    j[:, 1] = a
    j[:, 2] = rng.normal(size=30)
    j[:, 3] = 1e-3 * rng.normal(size=30)
    fix = smallest_fix(j.T @ j, 0.01, [0, 1, 2, 3])
    assert len(fix) == 2 and 3 in fix and ({0, 1} & set(fix))
    assert smallest_fix(j.T @ j, 0.01, [0, 2]) == []


def test_bounds_come_from_the_profiles_tolerances() -> None:
    tol = PROFILE.tolerances.model_copy(update={"section_length_mm": 4.0, "friction_coefficient_max": 0.5})
    p = PROFILE.model_copy(update={"tolerances": tol})
    b = parameter_bounds(p)
    assert b["section_length_mm"] == (-4.0, 4.0) and b["friction_coefficient"] == (0.0, 0.5)
    lo, hi = b["backbone_ei_n_mm2"]
    assert lo > 0 and hi / PROFILE.sim_arm.backbone_ei_n_mm2 == pytest.approx(tol.backbone_ei_ratio)
    with pytest.raises(ValueError, match=r"tolerances\.cable_offset_mm"):
        PROFILE.model_validate({**PROFILE.model_dump(), "tolerances": {**tol.model_dump(), "cable_offset_mm": 8.0}})


def test_a_fit_stopped_by_its_iteration_cap_is_not_converged() -> None:
    truth = PhysicalArm(PROFILE, replace(MECH, ei=2.6e-3), tolerances_from_sim(PROFILE.sim_arm))
    data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, seed=4)
    res = fit(data, PROFILE, ["backbone_ei_n_mm2", "tendon_ea_n", "section_length_mm"], max_iter=1, check=False)
    assert not res.converged and "iteration cap" in res.stop_reason and res.iterations == 1
    full = fit(data, PROFILE, ["backbone_ei_n_mm2", "tendon_ea_n", "section_length_mm"], check=False)
    assert full.converged and full.iterations > 1


# ---------------------------------------------------------------------------- the command
def _write_log(path: Path, data: object, *, lag_points: int = 0, frames: int = 6) -> None:
    """A bench log: per hold ``frames`` mocap frames of the measured tip and servo states at the
    commanded motors; the first ``lag_points`` holds: the servos arrive after 70 % of the hold and
    the tip sits 8 mm off until then."""
    with FlightLogWriter(path) as w:
        t = 0.0
        for i in range(len(data)):  # type: ignore[arg-type]
            a, b, k, ph = MODEL.motors_to_config(data.q[i])  # type: ignore[attr-defined]
            cfg = ArmConfig(tilt_rad=float(a), extension_m=float(b), kappa_per_m=float(k), phi_rad=float(ph))
            tip = np.asarray(data.measured_u[i])  # type: ignore[attr-defined]
            q = np.asarray(data.q[i])  # type: ignore[attr-defined]
            lag = i < lag_points
            for f in range(frames):
                dt = (f + 0.5) / frames
                late = lag and dt < 0.7
                p = tip + (np.array([8e-3, 0, 0]) if late else 0.0)
                qs = q + (np.array([0.3, 0, 0, 0, 0]) if late else 0.0)
                w.write("/mocap/poses", MocapPose(t_s=t + dt, frame="U", position_m=(0, 0, 0), q=(1, 0, 0, 0)),
                        flush=False)  # fmt: skip
                w.write("/mocap/poses", MocapPose(t_s=t + dt, frame="E", position_m=tuple(p), q=(1, 0, 0, 0)),
                        flush=False)  # type: ignore[arg-type]  # fmt: skip
                servos = [ServoState(role=r, id=j + 1, position_rad=float(qs[j])) for j, r in enumerate(SERVO_ROLES)]
                w.write("/manipulator/state", ManipulatorState(t_s=t + dt, servos=servos), flush=False)
            w.write(
                "/bench/samples",
                BenchSample(
                    t_start_s=t, t_end_s=t + 1.0, experiment="exp1", slice=int(data.slice[i]),  # type: ignore[attr-defined]
                    point_id=data.point_id[i], repeat=int(data.repeat[i]), tilt_deg=float(data.tilt_deg[i]),  # type: ignore[attr-defined]
                    extension_mm=float(data.extension_mm[i]), commanded=cfg,  # type: ignore[attr-defined]
                    model_tip_position_u_m=tuple(data.model_u[i]),  # type: ignore[arg-type, attr-defined]
                    model_tip_q_u=tuple(quaternion_from_matrix(np.eye(3))),  # type: ignore[arg-type]
                ),
                flush=False,
            )  # fmt: skip
            t += 1.5


def _calibrate(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "calibrate", *args],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def test_a_fit_that_did_not_converge_writes_no_profile_unless_asked(tmp_path: Path) -> None:
    truth = PhysicalArm(PROFILE, replace(MECH, ei=2.6e-3, tendon_ea=380.0), Tolerances())
    data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, seed=5)
    log = tmp_path / "bench.mcap"
    _write_log(log, data)
    out = tmp_path / "cal.yaml"
    common = [str(log), "--out", str(out), "--free", "backbone_ei_n_mm2,tendon_ea_n", "--holdout", "none", "-q"]
    r = _calibrate(*common, "--max-iter", "1")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "NOT CONVERGED" in r.stdout and "no profile written" in r.stderr and "--accept-unconverged" in r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists()
    r = _calibrate(*common, "--max-iter", "1", "--accept-unconverged")
    assert r.returncode == 0, r.stdout + r.stderr
    text = out.read_text()
    assert "NOT CONVERGED" in text.splitlines()[1]
    r = _calibrate(*common)
    assert r.returncode == 0, r.stdout + r.stderr
    header = [x for x in out.read_text().splitlines() if x.startswith("#")]
    assert ", converged:" in header[1]
    assert any(x.startswith("#   backbone_ei_n_mm2: ") and " ± " in x for x in header)
    assert any("kept at the start profile's values" in x and "section_length_mm" in x for x in header)
    bad = _calibrate(*common, "--max-iter", "0")
    assert bad.returncode == 2 and "--max-iter must be at least 1" in bad.stderr


def test_settled_part_of_each_hold_from_the_servos_and_the_tip(tmp_path: Path) -> None:
    truth = PhysicalArm(PROFILE, replace(MECH, ei=2.6e-3, tendon_ea=380.0), Tolerances())
    data = synthesize_exp1(truth, MODEL, cases=TWO_TILTS, repeats=1, noise_m=0.0, seed=6)
    log = tmp_path / "bench.mcap"
    _write_log(log, data, lag_points=5, frames=10)
    got = load_bench_logs([log], PROFILE)
    rep = got.settle
    assert rep is not None and len(got) == len(data)  # the lagging holds settle late, none dropped
    assert np.abs(got.measured_u - data.measured_u).max() < 1e-9  # the 8 mm lag is left out
    assert rep.servo_s.max() == pytest.approx(0.75, abs=1e-9) and np.median(rep.settle_s) == pytest.approx(0.05)
    assert "servos at their goals" in rep.summary()
    # a fixed settle time of 0 takes the lag in
    fixed = load_bench_logs([log], PROFILE, settle_s=0.0)
    assert np.abs(fixed.measured_u - data.measured_u).max() > 4e-3
    # holds whose servos arrive with fewer than 3 tip samples to spare are left out, and said so
    _write_log(log, data, lag_points=5, frames=4)
    few = load_bench_logs([log], PROFILE)
    assert len(few) == len(data) - 5 and few.settle is not None and len(few.settle.dropped_servo) == 5
    assert "5 of 96 holds left out whose servos reached their goals too late" in few.settle.summary()


def test_settle_time_of_a_noisy_approach() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0, 10.0, 1 / 30)
    sig = 0.2e-3
    p = np.zeros((len(t), 3))
    p[:, 0] = 6e-3 * np.exp(-t / 0.4)
    p += rng.normal(scale=sig, size=p.shape)
    ts = settle_time(t, p, np.full(3, sig))
    # the approach is within 3·√3·σ of rest from 0.4 ln(6 / 1.04) = 0.70 s on
    assert ts is not None and 0.4 < ts < 1.0
    # still moving at the end: not settled
    p2 = p.copy()
    p2[-2:, 1] += 5e-3
    assert settle_time(t, p2, np.full(3, sig)) is None
    # noise-free at rest from the start
    assert settle_time(t, np.zeros((len(t), 3)), 0.0) == 0.0
    # the servos: arrival after the last reading off the goal, None while still off at the end
    q = np.zeros((5, 5))
    q[:2, 0] = 0.1
    tq = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    assert servo_arrival(tq, q, np.zeros(5), 0.0, 1.0) == pytest.approx(0.5)
    q[-1, 1] = 0.1
    assert servo_arrival(tq, q, np.zeros(5), 0.0, 1.0) is None
    assert math.isnan(servo_arrival(tq, q, np.zeros(5), 2.0, 3.0))  # type: ignore[arg-type]


def test_the_noise_of_a_coarse_track_comes_from_holds_of_three_samples() -> None:
    # a log at --time-scale 10 holds 0.5 s points with 1-3 mocap samples each (the emulated
    # bench's e2e test): the noise must not read zero there, or every noisy sample looks like motion
    # and no hold settles
    rng = np.random.default_rng(1)
    sig = 0.2e-3
    holds = [rng.normal(scale=sig, size=(n, 3)) + rng.normal(size=3) for n in [3] * 40 + [1] * 8]
    noise = track_noise(holds)
    assert np.all((0.5 * sig < noise) & (noise < 2.0 * sig)), noise
    settled = [settle_time(np.arange(len(h)) * 0.17, h, noise) for h in holds if len(h) == 3]
    assert sum(x is not None for x in settled) >= 0.9 * len(settled)
    # fewer than three samples in every hold: nothing to tell noise from motion with
    assert np.all(track_noise([h[:2] for h in holds]) == 0.0)


def test_motors_for_inverts_the_displacement_control_law() -> None:
    # PhysicalArm.motors_for (the cross-check's map from another rod's cable lengths and tensions
    # to motor angles): solve, read the cables' lengths and tensions, map back: the same motors
    from tiltx_mission.kinematics.grid import sample_grid

    arm = PhysicalArm(PROFILE, replace(MECH, friction=0.0), tolerances_from_sim(PROFILE.sim_arm))
    q = np.array([s.motors_rad for s in sample_grid(MODEL, math.radians(30), 0.05)])
    st = arm.solve(q)
    prob, _, _, _ = arm.problem(q)
    q2 = arm.motors_for(st.true_tilt_rad, st.true_extension_m, prob.tendon_lengths(st.curvature), st.tension_n)
    assert np.abs(q2[:, 3:] - q[:, 3:]).max() < 1e-12
    taut = st.tension_n > 0.05  # a slack cable's length is not determined by its (zero) tension
    assert taut.sum() > 50 and np.abs((q2 - q)[:, :3][taut]).max() < 1e-9
    assert np.abs(arm.solve(q2).tip_u - st.tip_u).max() < 1e-9
