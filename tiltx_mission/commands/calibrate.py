"""`tiltx-mission calibrate LOG... --profile P --out P2`: identify the physical arm model from bench logs."""

from __future__ import annotations

import argparse


def _settle(text: str) -> float | None:
    if text.strip().lower() == "auto":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--settle-s must be 'auto' or seconds, not {text!r}") from None
    if not v >= 0.0:
        raise argparse.ArgumentTypeError(f"--settle-s must be >= 0 (got {text})")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--max-iter must be a whole number, not {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"--max-iter must be at least 1 (got {v})")
    return v


def run(args: argparse.Namespace) -> int:
    import time

    from tiltx_mission.analysis.calibration import (
        DEFAULT_FREE,
        PARAMS,
        NotConverged,
        calibrated_profile,
        cross_validate,
        fit,
        load_bench_logs,
        parameter_bounds,
        profile_header,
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
    if data.settle is not None:
        print(data.settle.summary(), flush=True)
    bounds = parameter_bounds(profile)
    say(f"fitting {len(free)} parameters on all data (within the profile's tolerances)")
    result = fit(data, profile, free, noise_m=args.noise_mm * 1e-3, progress=say, max_iter=args.max_iter)
    print()
    state = "converged" if result.converged else "NOT CONVERGED"
    print(
        f"rms tip error after the fit: {result.rms_m * 1e3:.3f} mm ({result.iterations} iterations, {state}: "
        f"{result.stop_reason})"
    )
    print(f"{'parameter':24s} {'value':>12s} {'1-sigma':>10s}  unit   bounds")
    for n in result.free:
        spec = PARAMS[n]
        kind = " (true - nominal)" if spec.delta else ""
        st = result.status[n]
        sig = f"{result.sigma[n]:10.4f}" if result.sigma[n] is not None else f"{st:>10s}"
        lo, hi = bounds[n]
        print(f"{n:24s} {result.values[n]:12.4f} {sig}  {spec.unit:5s}  [{lo:g}, {hi:g}]{kind}")
    print("strongest correlations:")
    for a, b, c in result.strongest_correlations(5):
        print(f"  {a} ~ {b}: {c:+.3f}")
    val = None
    if args.holdout != "none":
        say(f"cross-validation, holding out {args.holdout}")
        val = cross_validate(
            data, profile, free, holdout=args.holdout, progress=None if args.quiet else say, max_iter=args.max_iter
        )
        print()
        print("held-out tip error per slice (mean Euclidean, mm): constant curvature -> calibrated model")
        print(f"{'slice':>5s} {'holds':>6s} {'before':>9s} {'after':>9s}")
        for r in val.rows:
            print(f"{r.slice:5d} {r.n:6d} {r.before_mm:9.2f} {r.after_mm:9.2f}")
        print(f"{'all':>5s} {sum(r.n for r in val.rows):6d} {val.before_mm:9.2f} {val.after_mm:9.2f}"
              f"   (ratio {val.after_mm / val.before_mm:.3f})")  # fmt: skip
        if val.unconverged:
            print(f"({val.unconverged} of {len(val.folds)} folds stopped at the iteration cap: not converged)")
    if not result.converged and not args.accept_unconverged:
        print()
        raise NotConverged(
            f"the fit did not converge ({result.stop_reason}); no profile written. Raise --max-iter "
            f"(now {args.max_iter}), or write it anyway with --accept-unconverged"
        )
    out = calibrated_profile(profile, result)
    write_profile(out, args.out, profile_header(result, args.log, val, args.holdout))
    print()
    note = "" if result.converged else " (NOT CONVERGED: --accept-unconverged)"
    print(f"wrote {args.out}{note} ({time.perf_counter() - t0:.1f} s)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from tiltx_mission.analysis.calibration import DEFAULT_FREE, DEFAULT_MAX_ITER, PARAMS

    p = sub.add_parser(
        "calibrate",
        help="identify the physical arm model (geometry, stiffness, friction) from bench logs with mocap",
        description="Fits the physical arm model (tiltx_mission.kinematics.physical: backbone stiffness against "
        "the section's weight, tendon stiffness and friction, and the geometry: section length, cable offset, "
        "spool radii, cable lengths, tilt and telescope offsets, hinge offset) to the measured tips of the "
        "propellers-off holds of bench logs (mocap {E} in mocap {U}, or the log's measured tip), by "
        "Levenberg-Marquardt within the profile's tolerances (section `tolerances`). Each hold's settled part "
        "is found from the tip's motion (--settle-s auto). Prints each parameter with its 1-sigma uncertainty "
        "(or 'at bound', or 'not identified') and the strongest correlations, cross-validates (held-out slices "
        "by default: per-slice error of constant curvature and of the calibrated model on data the fit did not "
        "see), and writes a profile with the identified geometry and, in sim_arm, the mechanics, each "
        "parameter's uncertainty in its comments. Refuses data that cannot identify a parameter, naming the "
        "fewest parameters to fix and the holds that would identify them; writes no profile from a fit that "
        "did not converge (--max-iter, --accept-unconverged).",
        epilog="parameters: " + ", ".join(PARAMS) + f". Default: all ({len(DEFAULT_FREE)}).",
    )
    p.add_argument("log", metavar="LOG", nargs="+", help="bench log(s) (MCAP) with /bench/samples, Exp 1 holds")
    p.add_argument("--profile", metavar="P", help="the profile the logs were run with (default: shipped)")
    p.add_argument("--out", metavar="P2", required=True, help="calibrated profile to write (YAML)")
    p.add_argument("--free", action="append", metavar="A,B", help="only these parameters (comma-separated)")
    p.add_argument("--fix", action="append", metavar="A,B", help="keep these at the profile's values")
    p.add_argument("--holdout", choices=["slices", "points", "none"], default="slices", help="cross-validation folds")
    p.add_argument("--noise-mm", type=float, default=0.5, help="assumed tip noise for the check before fitting")
    p.add_argument(
        "--settle-s",
        type=_settle,
        default=None,
        metavar="S|auto",
        help="skip the first S s of each hold; auto (default): from the tip's motion, per hold (reported)",
    )
    p.add_argument(
        "--max-iter",
        type=_positive_int,
        default=DEFAULT_MAX_ITER,
        metavar="N",
        help=f"iteration cap of the fit (default {DEFAULT_MAX_ITER}); a fit that reaches it has not converged",
    )
    p.add_argument(
        "--accept-unconverged",
        action="store_true",
        help="write the profile even if the fit stopped at --max-iter (its comments say so)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)
