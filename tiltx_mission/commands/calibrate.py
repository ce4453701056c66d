"""`tiltx-mission calibrate LOG... --profile P --out P2`: identify the physical arm model from bench logs."""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    import time

    from tiltx_mission.analysis.calibration import (
        DEFAULT_FREE,
        PARAMS,
        calibrated_profile,
        cross_validate,
        fit,
        load_bench_logs,
        write_profile,
    )
    from tiltx_mission.errors import UserError
    from tiltx_mission.profile import load_profile

    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", flush=True)

    profile = load_profile(args.profile)
    free = list(DEFAULT_FREE) if not args.free else [n.strip() for n in ",".join(args.free).split(",") if n.strip()]
    fixed = [n.strip() for n in ",".join(args.fix or []).split(",") if n.strip()]
    for n in free + fixed:
        if n not in PARAMS:
            raise UserError(f"unknown parameter {n!r}; known: {', '.join(PARAMS)}")
    free = [n for n in free if n not in fixed]
    if not free:
        raise UserError("no parameter left to calibrate")
    data = load_bench_logs(args.log, profile, settle_s=args.settle_s)
    cases = ", ".join(f"tilt {a:g} deg ext {b:g} mm" for a, b in data.cases)
    say(f"{len(data)} held points from {len(args.log)} log(s); cases: {cases}")
    say(f"fitting {len(free)} parameters on all data")
    result = fit(data, profile, free, noise_m=args.noise_mm * 1e-3, progress=say)
    print()
    print(f"rms tip error after the fit: {result.rms_m * 1e3:.3f} mm ({result.iterations} iterations)")
    print(f"{'parameter':24s} {'value':>12s} {'1-sigma':>10s}  unit")
    for n in result.free:
        spec = PARAMS[n]
        kind = "" if spec.log or n == "friction_coefficient" else " (true - nominal)"
        print(f"{n:24s} {result.values[n]:12.4f} {result.sigma[n]:10.4f}  {spec.unit}{kind}")
    print("strongest correlations:")
    for a, b, c in result.strongest_correlations(5):
        print(f"  {a} ~ {b}: {c:+.3f}")
    val = None
    if args.holdout != "none":
        say(f"cross-validation, holding out {args.holdout}")
        val = cross_validate(data, profile, free, holdout=args.holdout, progress=None if args.quiet else say)
        print()
        print("held-out tip error per slice (mean Euclidean, mm): constant curvature -> calibrated model")
        print(f"{'slice':>5s} {'holds':>6s} {'before':>9s} {'after':>9s}")
        for r in val.rows:
            print(f"{r.slice:5d} {r.n:6d} {r.before_mm:9.2f} {r.after_mm:9.2f}")
        print(f"{'all':>5s} {sum(r.n for r in val.rows):6d} {val.before_mm:9.2f} {val.after_mm:9.2f}"
              f"   (ratio {val.after_mm / val.before_mm:.3f})")  # fmt: skip
    out = calibrated_profile(profile, result)
    header = f"Calibrated by tiltx-mission calibrate from {', '.join(str(p) for p in args.log)}\n"
    header += f"rms tip error {result.rms_m * 1e3:.3f} mm"
    if val is not None:
        header += f"; held-out ({args.holdout}) {val.before_mm:.2f} mm (constant curvature) -> {val.after_mm:.2f} mm"
    write_profile(out, args.out, header)
    print()
    print(f"wrote {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from tiltx_mission.analysis.calibration import DEFAULT_FREE, PARAMS

    p = sub.add_parser(
        "calibrate",
        help="identify the physical arm model (geometry, stiffness, friction) from bench logs with mocap",
        description="Fits the physical arm model (tiltx_mission.kinematics.physical: backbone stiffness against "
        "the section's weight, tendon stiffness and friction, and the geometry: section length, cable offset, "
        "spool radii, cable lengths, tilt and telescope offsets, hinge offset) to the measured tips of the "
        "propellers-off holds of bench logs (mocap {E} in mocap {U}, or the log's measured tip), by "
        "Levenberg-Marquardt. Prints each parameter with its 1-sigma uncertainty and the strongest "
        "correlations, cross-validates (held-out slices by default: per-slice error of constant curvature "
        "and of the calibrated model on data the fit did not see), and writes a profile with the identified "
        "geometry and, in sim_arm, the mechanics. Refuses, naming the parameter, data that cannot identify "
        "one (e.g. a single tilt cannot tell the telescope offset from the hinge offset).",
        epilog="parameters: " + ", ".join(PARAMS) + f". Default: all ({len(DEFAULT_FREE)}).",
    )
    p.add_argument("log", metavar="LOG", nargs="+", help="bench log(s) (MCAP) with /bench/samples, Exp 1 holds")
    p.add_argument("--profile", metavar="P", help="the profile the logs were run with (default: shipped)")
    p.add_argument("--out", metavar="P2", required=True, help="calibrated profile to write (YAML)")
    p.add_argument("--free", action="append", metavar="A,B", help="only these parameters (comma-separated)")
    p.add_argument("--fix", action="append", metavar="A,B", help="keep these at the profile's values")
    p.add_argument("--holdout", choices=["slices", "points", "none"], default="slices", help="cross-validation folds")
    p.add_argument("--noise-mm", type=float, default=0.5, help="assumed tip noise for the check before fitting")
    p.add_argument("--settle-s", type=float, default=0.0, metavar="S", help="skip the first S s of each hold")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)
