"""`tiltx-mission log info|export|recover|audit|report`: look into, convert, repair, audit and review
MCAP flight logs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _info(args: argparse.Namespace) -> int:
    from tiltx_mission.flightlog.summary import format_summary, summarize

    s = summarize(args.file)
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0


def _export(args: argparse.Namespace) -> int:
    from tiltx_mission.errors import UserError
    from tiltx_mission.flightlog.export import export_csv
    from tiltx_mission.messages import TOPICS

    if args.csv is None:
        raise UserError("log export: give --csv DIR (the folder for one CSV file per topic)")
    topics = args.topic or None
    for t in topics or []:
        if t not in TOPICS:
            raise UserError(f"--topic {t}: unknown topic; topics: {', '.join(TOPICS)}")
    out = Path(args.csv)
    if out.exists() and not out.is_dir():
        raise UserError(f"--csv {out}: exists and is not a folder")
    try:
        files = export_csv(args.file, out, topics)
    except OSError as exc:
        raise UserError(f"--csv {out}: cannot write: {exc.strerror or exc}") from exc
    if not files:
        print(f"{args.file}: no messages to export")
    for topic, path in files.items():
        print(f"{topic:<22} -> {path}")
    return 0


def _recover(args: argparse.Namespace) -> int:
    from tiltx_mission.errors import UserError
    from tiltx_mission.flightlog import recover

    src = Path(args.file)
    out = Path(args.out) if args.out else src.with_name(src.stem + ".recovered.mcap")
    try:
        r = recover(src, out)
    except OSError as exc:
        raise UserError(f"{out}: cannot write: {exc.strerror or exc}") from exc
    state = f"torn, {r.bytes_dropped} bytes after the last complete record dropped" if r.was_torn else "was complete"
    print(f"{r.path_out}: {r.messages} messages recovered from {r.path_in} ({state})")
    return 0


def _audit(args: argparse.Namespace) -> int:
    """Exit 0: every log clean; 1: a violation in some log; 2: some log unreadable (one line
    each on stderr; the other logs are still audited)."""
    import sys

    from tiltx_mission.flightlog.audit import audit_file
    from tiltx_mission.flightlog.reader import FlightLogError

    code = 0
    reports = []
    for f in args.files:
        try:
            report = audit_file(f)
        except FlightLogError as exc:
            print(f"tiltx-mission log audit: error: {exc}", file=sys.stderr)
            if args.json:
                reports.append({"file": str(f), "error": str(exc)})
            code = 2
            continue
        if not report.clean and code == 0:
            code = 1
        if args.json:
            reports.append(report.to_dict())
        else:
            print(report.format())
    if args.json:
        print(json.dumps(reports, indent=2, default=str))
    return code


def _report(args: argparse.Namespace) -> int:
    import sys
    import time

    from tiltx_mission.errors import UserError
    from tiltx_mission.flightlog.report import write_report

    if args.out is None:
        raise UserError("log report: give --out DIR (the folder for report.html and the PNG figures)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    src = Path(args.file)
    big = src.is_file() and src.stat().st_size > 5 * 2**20
    shown = {"at": 0.0}

    def progress(frac: float) -> None:  # long logs: a line per tenth of the file, at most one a second
        now = time.monotonic()
        if big and (frac >= 1.0 or now - shown["at"] >= 1.0):
            shown["at"] = now
            print(f"reading {src}: {frac * 100:3.0f} %", file=sys.stderr, flush=True)

    try:
        r = write_report(src, out, ulog=args.ulog, progress=progress)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write: {exc.strerror or exc}") from exc
    if r.torn_note:
        print(f"{src}: {r.torn_note}", file=sys.stderr)
    if r.px4 is not None:
        print(f"PX4 ULog {args.ulog}: {r.px4.alignment.detail}")
    verdict = (
        "audit: not run"
        if r.audit is None
        else f"audit: {'clean' if r.audit.clean else f'{len(r.audit.violations)} violation(s)'}"
    )
    print(f"{r.html}  ({len(r.pngs)} figures beside it; {verdict})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "log",
        help="summarise, export, repair or audit MCAP flight logs",
        description="Work with the MCAP flight logs every run writes (they also open in Foxglove and PlotJuggler).",
    )
    logsub = p.add_subparsers(dest="log_command", metavar="SUBCOMMAND", required=True)

    info = logsub.add_parser(
        "info",
        help="summary: duration, messages per topic, how the run ended, warnings, safety decisions, faults",
        description="Print a summary of a flight log. Works on logs of killed runs (reads up to the torn end).",
    )
    info.add_argument("file", metavar="FILE", help="an MCAP flight log")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=_info)

    export = logsub.add_parser(
        "export",
        help="export each topic to a CSV file",
        description="Write one CSV file per topic with flat columns; units stay in the column names "
        "(e.g. position_ned_n_m, velocity_ned_d_m_s, tendon1_position_rad).",
    )
    export.add_argument("file", metavar="FILE", help="an MCAP flight log")
    export.add_argument("--csv", metavar="DIR", help="folder for the CSV files (created if missing)")
    export.add_argument("--topic", action="append", metavar="TOPIC", help="only this topic (repeatable)")
    export.set_defaults(func=_export)

    rec = logsub.add_parser(
        "recover",
        help="turn a torn log (killed run) into a complete, indexed MCAP",
        description="Rewrite a flight log without summary/footer (the run was killed) as a complete, "
        "chunked and indexed MCAP that seeking tools open. The input is not changed.",
    )
    rec.add_argument("file", metavar="FILE", help="the torn MCAP flight log")
    rec.add_argument("--out", metavar="FILE", help="output file (default: FILE's name with .recovered.mcap)")
    rec.set_defaults(func=_recover)

    aud = logsub.add_parser(
        "audit",
        help="check logs against the safety invariants (exit 0 clean, 1 violations, 2 unreadable)",
        description="Check flight logs (simulator, SITL or real flights, of this or older versions) against "
        "the safety invariants: the arm leaves stow only in a stable hold; after a failsafe decision nothing "
        "but the failsafe acts; the retract starts within one servo tick; the arm is stowed before a land, a "
        "return and the failsafe's vehicle action; no disarm in the air; no vehicle command after a pilot "
        "takeover; no gap in the state records; the log is complete; the deployed tip clears the ground. "
        "Each violation is printed with its time, the rule and the records that show it; what the log "
        "cannot show is said ('cannot check'), never passed. Exit 0 clean, 1 violations, 2 unreadable. "
        "The rules: docs/flightlog.md, section Audit.",
    )
    aud.add_argument("files", nargs="+", metavar="FILE", help="MCAP flight logs")
    aud.add_argument("--json", action="store_true", help="print the reports as a JSON list")
    aud.set_defaults(func=_audit)

    rep = logsub.add_parser(
        "report",
        help="flight review: one self-contained HTML page with the figures, and the figures as PNG",
        description="Write a flight review of one run: DIR/report.html (figures embedded, opens offline) and "
        "DIR/NN-name.png: the vehicle track in local NED with the hold targets and tolerances, altitude, "
        "distance to the hold target, the arm's commanded vs measured configuration, the tip against the "
        "mission's targets, servo current/temperature/voltage, battery, and a timeline of steps, operator "
        "commands, faults and safety decisions, with the audit's verdict. Works on torn logs (says where the "
        "log ends). With --ulog, PX4's own view (estimator position vs setpoint, nav state, failsafe flags) is "
        "added, aligned by PX4's GPS time or by cross-correlating the altitude (docs/flightlog.md).",
    )
    rep.add_argument("file", metavar="FILE", help="an MCAP flight log")
    rep.add_argument("--out", metavar="DIR", help="folder for report.html and the PNGs (created if missing)")
    rep.add_argument("--ulog", metavar="PX4.ulg", help="PX4's ULog of the same flight (SITL: the test's px4/log/)")
    rep.set_defaults(func=_report)
