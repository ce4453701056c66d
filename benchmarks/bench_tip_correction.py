"""Closed-loop tip correction on the emulated bench (#18): the shipped simulated physical arm is
the truth (the emulated motion capture: rigid bodies {U} and {E}, 0.2 mm noise per axis per body,
nine frames averaged per measurement as ``tip_correction`` does at 30 Hz); the controller runs

* the shipped profile (constant-curvature IK: the open-loop tip misses by tens of mm), and
* a calibrated profile (identified by ``calibrate``'s fit from a one-repeat Exp 1 of the same
  arm: the open-loop tip already lands within the model's accuracy),

and :class:`~tiltx_mission.kinematics.tip.TipCorrector` corrects the tip: at most 5 corrections,
tolerance 2 mm. Targets: tips the physical arm reaches (its tip for commanded configurations at
tilt 0, 30, 60 and 90 deg), so each is reachable by construction. Prints the error after each
iteration per target, and the time per correction (IK on the chosen model).

    nice .venv/bin/python benchmarks/bench_tip_correction.py
"""

from __future__ import annotations

import math
import time

import numpy as np

from tiltx_mission.analysis.calibration import calibrated_profile, fit, synthesize_exp1
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.tip import TipCorrector, TipSolver
from tiltx_mission.mocap.align import relative_track
from tiltx_mission.mocap.sim_bench import EmulatedMotive
from tiltx_mission.profile import HardwareProfile, default_profile

FRAMES = 9
TARGET_CONFIGS = [  # (tilt deg, extension mm, kappa 1/m, phi deg) commanded on the shipped profile
    (0, 30, 4.0, 30),
    (0, 60, 6.0, 200),
    (30, 50, 5.0, 115),
    (30, 10, 3.0, -60),
    (60, 20, 4.0, 0),
    (90, 40, 6.0, 0),
    (90, 70, 7.0, 20),
]


def measure(bench: EmulatedMotive, run_model: ArmModel, config: tuple[float, ...]) -> np.ndarray:
    q = np.repeat(np.asarray(run_model.config_to_motors(*config))[None], FRAMES, axis=0)
    _, p, _ = relative_track(bench.poses(list(np.arange(FRAMES) / 30.0), q))
    return p.mean(axis=0)


def run(
    profile: HardwareProfile, name: str, targets: list[np.ndarray], configs: list[tuple[float, float, float, float]]
) -> list[list[float]]:
    solver = TipSolver(profile)
    model = solver.model
    bench = EmulatedMotive(profile, lambda: None, time.monotonic, lambda _p: None, seed=3)
    print(f"\n{name}: IK on {'the calibrated physical model' if solver.physical is not None else 'constant curvature'}")
    print("| target (mm, {U}) | tilt | error after iteration 0, 1, ... (mm) | corrections | result |")
    print("| --- | ---: | --- | ---: | --- |")
    rows = []
    t_ik = []
    truth_model = ArmModel(default_profile())
    for target, config in zip(targets, configs, strict=True):
        tilt = config[0]
        t = time.perf_counter()
        first = solver.solve(target, tilt_rad=tilt, nearest=True).config
        t_ik.append(time.perf_counter() - t)
        corr = TipCorrector(solver, target, tilt)
        cfg = first
        while True:
            nxt = corr.update(measure(bench, model, cfg), cfg)
            if nxt is None:
                break
            cfg = nxt
        errs = [e * 1e3 for e in corr.errors_m]
        res = "within 2 mm" if corr.done else "not within 2 mm: " + (corr.reasons[0] if corr.reasons else "?")
        c_run = [float(x) for x in model.motors_to_config(truth_model.config_to_motors(*config))]
        bad = model.limit_violations(*c_run)
        if bad and not corr.done:
            res += f" — unreachable within this profile's limits (the arm's own command: {bad[0]})"
        tx = ", ".join(f"{x * 1e3:.0f}" for x in target)
        print(
            f"| ({tx}) | {math.degrees(tilt):.0f} | {', '.join(f'{e:.2f}' for e in errs)} | {corr.corrections} | {res} |"
        )
        rows.append(errs)
    print(f"IK (first solve) {np.mean(t_ik) * 1e3:.0f} ms mean per target")
    return rows


def main() -> None:
    shipped = default_profile()
    truth_model = ArmModel(shipped)
    bench = EmulatedMotive(shipped, lambda: None, time.monotonic, lambda _p: None)
    bench.noise_m = 0.0
    targets, configs = [], []
    for a, b, k, p in TARGET_CONFIGS:
        c = (math.radians(a), b * 1e-3, k, math.radians(p))
        targets.append(measure(bench, truth_model, c))
        configs.append(c)
    t = time.perf_counter()
    data = synthesize_exp1(bench.bench.arm, truth_model, repeats=1, noise_m=0.2e-3, seed=11)
    res = fit(data, shipped)
    cal = calibrated_profile(shipped, res)
    print(f"calibration: {len(data)} holds, rms {res.rms_m * 1e3:.3f} mm, {time.perf_counter() - t:.1f} s")
    run(shipped, "shipped profile", targets, configs)
    run(cal, "calibrated profile", targets, configs)


if __name__ == "__main__":
    main()
