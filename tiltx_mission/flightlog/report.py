"""`log report FILE --out DIR`: a flight review of one run — one self-contained HTML page (the
figures embedded as base64 PNG, no script, no external file: it opens offline and can be mailed)
and the same figures as PNG files.

Pipeline, each step a function the tests call on their own:

1. :func:`collect` reads the log once (streaming, torn logs too; ``progress(fraction)`` is
   called as the file is read) into a :class:`FlightData` of numpy arrays and lists.
2. One *series* function per figure (:func:`track_series`, :func:`altitude_series`,
   :func:`hold_distance_series`, :func:`arm_series`, :func:`tip_series`, :func:`servo_series`,
   :func:`battery_series`, :func:`timeline_items`) returns exactly what its figure draws.
3. :func:`make_figures` draws them (matplotlib, Agg) — with PX4's own view added when a ULog is
   given (:mod:`tiltx_mission.flightlog.ulog`).
4. :func:`write_report` writes ``DIR/report.html`` and ``DIR/NN-name.png``.

Times on every axis are the supervisor's ``t_s`` (mission time, as ``log info`` and ``log audit``
print them). Positions are PX4 local NED relative to home (m); the track and the tip are drawn
from above (north up, east right) and from the side (north right, up up).

Where things live: step 1 in :mod:`~tiltx_mission.flightlog.report_data`, step 2 in
:mod:`~tiltx_mission.flightlog.report_series`, step 3 in
:mod:`~tiltx_mission.flightlog.report_figures`; the page (step 4) here.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tiltx_mission.flightlog.reader import FlightLogError
from tiltx_mission.flightlog.report_data import FlightData, collect
from tiltx_mission.flightlog.report_figures import FIGURES, make_figures
from tiltx_mission.flightlog.report_series import timeline_items

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tiltx_mission.flightlog.audit_results import AuditReport
    from tiltx_mission.flightlog.ulog import Px4Overlay


@dataclass
class ReportResult:
    html: Path
    pngs: dict[str, Path]
    data: FlightData
    audit: AuditReport | None
    px4: Px4Overlay | None
    torn_note: str | None


def torn_note(d: FlightData) -> str | None:
    """Where a torn log ends (the last complete record), or None for a complete log."""
    if not d.torn and "run_end" in d.metadata:
        return None
    if d.last_record is None:
        return f"the log has no complete record (it ends at byte {d.end_offset} of {d.size_bytes})"
    i, topic, t = d.last_record
    when = f"t={t:.2f} s" if t is not None else "no time"
    state = "torn" if d.torn else "not closed (no run_end)"
    return (
        f"log {state}: it ends after record #{i} ({topic}, {when}) at byte {d.end_offset} of {d.size_bytes}; "
        "the run's end is not in it (the process was killed or is still running)"
    )


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _summary_rows(d: FlightData, px4: Px4Overlay | None) -> list[tuple[str, str]]:
    run = d.metadata.get("run", {})
    end = d.metadata.get("run_end", {})
    t0, t1 = d.t_range
    rows = [
        ("file", f"{d.path} ({d.size_bytes} bytes)"),
        ("mission", run.get("mission", "?")),
        ("profile", run.get("profile", "?")),
        ("vehicle / servos", f"{run.get('vehicle', '?')} / {run.get('servos', '?')}"),
        ("started (UTC)", run.get("started_utc", "?")),
        ("supervisor time", f"{t0:.2f} … {t1:.2f} s"),
        ("ended", f"{end.get('outcome', '?')} (exit code {end.get('exit_code', '?')})" if end else "no run_end"),
        ("records", f"{d.records}" + (f" ({d.bad_records} unreadable)" if d.bad_records else "")),
    ]
    if px4 is not None:
        al = px4.alignment
        off = px4.frame_offset_ned_m
        rows.append(
            ("PX4 ULog", f"{al.detail}; PX4 NED shifted by {off[0]:+.2f} {off[1]:+.2f} {off[2]:+.2f} m into ours")
        )
    return rows


def _page(
    d: FlightData,
    pngs: dict[str, bytes],
    report: AuditReport | None,
    audit_error: str | None,
    px4: Px4Overlay | None,
) -> str:
    e = html.escape
    run = d.metadata.get("run", {})
    title = f"Flight review: {run.get('mission', Path(d.path).name)}"
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{e(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1150px;margin:auto;padding:1em}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}"
        ".bad{color:#b00;font-weight:bold}.ok{color:#070;font-weight:bold}.warn{background:#fff3cd;padding:.5em}"
        "img{max-width:100%}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        f"<p>Written {e(datetime.now(UTC).isoformat(timespec='seconds'))} by <code>tiltx-mission log report</code>.</p>",
    ]
    note = torn_note(d)
    if note:
        out.append(f'<p class="warn" id="torn">{e(note)}</p>')
    out.append("<h2>Run</h2><table>")
    out += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in _summary_rows(d, px4)]
    out.append("</table>")
    out.append('<h2 id="audit">Audit</h2>')
    if report is None:
        out.append(f'<p class="bad">the audit could not run: {e(audit_error or "?")}</p>')
    else:
        verdict = "clean" if report.clean else f"{len(report.violations)} violation(s)"
        out.append(
            f'<p class="{"ok" if report.clean else "bad"}" id="verdict">{e(verdict)} in {report.records} records</p>'
        )
        if report.violations:
            out.append("<ul>" + "".join(f"<li>{e(v.line())}</li>" for v in report.violations) + "</ul>")
        out.append("<table><tr><th>rule</th><th>status</th><th>notes</th></tr>")
        for r, res in report.rules.items():
            out.append(
                f"<tr><td>{e(r)}</td><td>{e(res.status.replace('_', ' '))}</td><td>{e('; '.join(res.notes))}</td></tr>"
            )
        out.append("</table>")
    out.append("<h2>Figures</h2>")
    for i, name in enumerate(FIGURES, 1):
        b64 = base64.b64encode(pngs[name]).decode("ascii")
        out.append(f'<h3 id="fig-{name}">{i}. {e(name.replace("_", " "))}</h3>')
        out.append(f'<img alt="{e(name)}" src="data:image/png;base64,{b64}">')
    out.append('<h2 id="timeline">Timeline</h2><table><tr><th>t (s)</th><th>what</th><th></th></tr>')
    for it in timeline_items(d, px4):
        t = "?" if math.isnan(it.t_s) else f"{it.t_s:.2f}"
        span = f" → {it.end_s:.2f} ({it.status})" if it.kind == "step" and it.end_s is not None else ""
        cls = ' class="bad"' if it.level in ("critical", "error") else ""
        out.append(f"<tr{cls}><td>{t}</td><td>{e(it.kind)}</td><td>{e(it.text + span)}</td></tr>")
    out.append("</table></body></html>")
    return "\n".join(out)


def write_report(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    ulog: str | os.PathLike[str] | None = None,
    progress: Callable[[float], None] | None = None,
) -> ReportResult:
    """Read the log, audit it, draw the figures and write ``out_dir/report.html`` plus one PNG per
    figure. FlightLogError (unreadable log), UlogError (unreadable or unalignable ULog) and
    OSError (the folder) are for the caller."""
    from tiltx_mission.flightlog.audit import audit_file

    d = collect(path, progress)
    px4 = None
    if ulog is not None:
        from tiltx_mission.flightlog.ulog import overlay, read_px4

        ok = np.all(np.isfinite(d.v_pos), axis=1) if len(d.v_pos) else np.zeros(0, bool)
        px4 = overlay(read_px4(ulog), d.v_wall[ok], d.v_t[ok], d.v_pos[ok])
    report: AuditReport | None = None
    audit_error = None
    try:
        report = audit_file(path)
    except FlightLogError as exc:  # pragma: no cover - collect() read it already
        audit_error = str(exc)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = make_figures(d, px4)
    pngs: dict[str, bytes] = {}
    files: dict[str, Path] = {}
    for i, name in enumerate(FIGURES, 1):
        pngs[name] = _png(figs[name])
        files[name] = out / f"{i:02d}-{name}.png"
        files[name].write_bytes(pngs[name])
    page = out / "report.html"
    page.write_text(_page(d, pngs, report, audit_error, px4), encoding="utf-8")
    return ReportResult(page, files, d, report, px4, torn_note(d))
