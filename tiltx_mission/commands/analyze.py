"""`tiltx-mission analyze LOG [--mocap FILE] --out DIR`: the paper's bench-top metrics and figures."""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tiltx_mission.analysis.bench import format_table
    from tiltx_mission.analysis.run import run_analysis
    from tiltx_mission.errors import UserError
    from tiltx_mission.mocap.config import load_mocap_config

    if args.settle_s < 0:
        raise UserError("--settle-s must be >= 0")
    config = load_mocap_config(args.mocap_config)
    from tiltx_mission.profile import load_profile

    profile = load_profile(args.profile)
    calibrated = load_profile(args.calibrated) if args.calibrated else None
    report = run_analysis(
        args.log,
        args.out,
        mocap_path=args.mocap,
        mocap_config=config,
        mocap_offset_s=args.mocap_offset_s,
        settle_s=args.settle_s,
        figures=not args.no_figures,
        profile=profile,
        calibrated=calibrated,
    )
    print(f"poses: {report.source}")
    if report.mocap_offset_s is not None:
        how = "estimated by cross-correlation" if report.offset_estimated else "given"
        print(f"mocap time offset: {report.mocap_offset_s:+.3f} s ({how}; t_log = t_mocap + offset)")
    print()
    print("Position (eq pos_error/pos_mean/pos_std, population σ) and orientation error per slice:")
    print(format_table(report.results.slices) if report.results.slices else "(no samples with measurements)")
    for note in report.results.notes:
        print(f"note: {note}")
    if report.comparison is not None and report.comparison.rows:
        from tiltx_mission.analysis.models import format_comparison

        print()
        which = "constant curvature and the calibrated model" if calibrated is not None else "constant curvature"
        print(f"Propellers-off tip error per slice, hold means against {which} (mean ± population σ, mm):")
        print(format_comparison(report.comparison))
    print()
    out = Path(args.out)
    for f in report.files:
        print(f"wrote {out / f.name}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "analyze",
        help="bench-top metrics, tables and figures from a flight log (and motion capture)",
        description="Per slice and condition: Euclidean position error of each sample against the reference "
        "(the model for propellers-off holds, the propellers-off mean of the same point for propellers-on "
        "holds), its mean and population standard deviation, and the orientation error against the "
        "reference (Markley mean for the propellers-off orientation). Writes slice_errors.csv, "
        "point_errors.csv, summary.json and PNG figures to --out. Poses: mocap {E} in mocap {U} when "
        "--mocap is given or the log has /mocap/poses, else the measured tip of /manipulator/state.",
    )
    p.add_argument("log", metavar="LOG", help="flight log (MCAP) with /bench/samples")
    p.add_argument("--mocap", metavar="FILE", help="Motive CSV export (or an MCAP file with /mocap/poses)")
    p.add_argument(
        "--mocap-config", metavar="YAML", help="rigid body → frame map and Motive axes (default: names U..E, y up)"
    )
    p.add_argument(
        "--mocap-offset-s",
        type=float,
        metavar="S",
        help="t_log = t_mocap + S; default: estimated by cross-correlating the tip motion",
    )
    p.add_argument("--settle-s", type=float, default=0.0, metavar="S", help="skip the first S seconds of each hold")
    p.add_argument("--profile", metavar="P", help="the profile the log was run with (default: shipped)")
    p.add_argument(
        "--calibrated",
        metavar="P2",
        help="a calibrated profile (tiltx-mission calibrate): its physical model's tip against the measured one, "
        "per slice and by direction, next to constant curvature's (model_errors.csv, "
        "exp1_residuals_by_direction.png)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.set_defaults(func=run)
