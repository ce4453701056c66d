"""Calibration benchmark (#18): a simulated physical arm whose parameters the calibration does not
know (the shipped sim arm's tolerances, other mechanics, and 20 segments where the calibrated model
has 10), a three-repeat Exp 1 data set (six tilt/extension cases, slices 1-4, 0.2 mm mocap noise);
prints the held-out (slice-out) error of the calibrated model against constant curvature, per slice
and overall, and the time of the whole calibration (fit on all data + four cross-validation folds).

    nice .venv/bin/python benchmarks/bench_calibration.py
"""

from __future__ import annotations

import time
from dataclasses import replace

from tiltx_mission.analysis.calibration import cross_validate, fit, synthesize_exp1
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm, mechanics_from_sim, tolerances_from_sim
from tiltx_mission.profile import default_profile


def main() -> None:
    profile = default_profile()
    model = ArmModel(profile)
    mech = replace(mechanics_from_sim(profile.sim_arm), links=20, ei=2.6e-3, tendon_ea=380.0, friction=0.1)
    truth = PhysicalArm(profile, mech, tolerances_from_sim(profile.sim_arm))
    t = time.perf_counter()
    data = synthesize_exp1(truth, model, repeats=3, noise_m=0.2e-3, seed=7)
    print(f"data: {len(data)} holds (6 cases x 48 points x 3 repeats), made in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    cpu = time.process_time()
    res = fit(data, profile)
    t_fit = time.perf_counter() - t
    val = cross_validate(data, profile)
    t_all = time.perf_counter() - t
    cpu_all = time.process_time() - cpu
    state = "converged" if res.converged else "NOT converged"
    print(f"fit on all data: rms {res.rms_m * 1e3:.3f} mm, {res.iterations} iterations ({state}: {res.stop_reason}), "
          f"{t_fit:.1f} s")  # fmt: skip
    true = {
        "section_length_mm": 5.0, "cable_offset_mm": -2.0, "spool_radius_1_mm": 0.5, "spool_radius_2_mm": -0.3,
        "spool_radius_3_mm": 0.2, "cable_length_1_mm": 1.5, "cable_length_2_mm": 1.0, "cable_length_3_mm": 1.2,
        "tilt_offset_deg": 1.0, "telescope_offset_mm": 2.0, "hinge_x_mm": 2.0, "hinge_y_mm": -1.0, "hinge_z_mm": 3.0,
        "backbone_ei_n_mm2": 2600.0, "tendon_ea_n": 380.0, "friction_coefficient": 0.1,
    }  # fmt: skip
    print("| parameter | fitted (1-sigma, or at bound / not identified) | true | |fitted - true| / sigma |")
    print("| --- | --- | ---: | ---: |")
    for n in res.free:
        sig = res.sigma[n]
        z = f"{abs(res.values[n] - true[n]) / sig:.2f}" if sig else ""
        print(f"| {n} | {res.describe(n)} | {true[n]:g} | {z} |")
    if val.unconverged:
        print(f"{val.unconverged} of {len(val.folds)} cross-validation folds stopped at the iteration cap")
    print()
    print("held-out tip error per slice (each slice predicted by the model fitted on the other three), mm")
    print("| slice | holds | constant curvature | calibrated | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for r in val.rows:
        print(f"| {r.slice} | {r.n} | {r.before_mm:.2f} | {r.after_mm:.2f} | {r.after_mm / r.before_mm:.4f} |")
    ratio = val.after_mm / val.before_mm
    print(f"| all | {sum(r.n for r in val.rows)} | {val.before_mm:.2f} | {val.after_mm:.2f} | {ratio:.4f} |")
    print()
    print(f"ratio calibrated / constant curvature: {ratio:.4f} (target <= 0.2: {'met' if ratio <= 0.2 else 'NOT met'})")
    print(f"calibration time (fit + 4 folds): {t_all:.1f} s wall, {cpu_all:.1f} s CPU (target < 60 s: "
          f"{'met' if t_all < 60 else 'NOT met'}; on a loaded machine the CPU time is the figure to compare)")  # fmt: skip


if __name__ == "__main__":
    main()
