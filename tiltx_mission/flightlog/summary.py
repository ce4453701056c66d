"""`log info`: what a flight log says about its run, as a dict (``--json``) or readable text.

How the run ended is ``run_end.outcome`` when the writer closed the log; otherwise the last
mission state seen, flagged as "log not closed" (the process was killed or is still running).
Faults are the manipulator's ``fault`` changes and servos going offline, raising an alert or
reporting hardware-error bits (first time each is seen, and when it clears).
"""

from __future__ import annotations

import contextlib
import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tiltx_mission.flightlog.reader import read_log

WARNING_LEVELS = ("warning", "error", "critical")
TEXT_LIST_LIMIT = 40


def _utc(ns: int | None) -> str | None:
    if ns is None:
        return None
    return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="milliseconds")


def _servo_faults(
    servos: list[dict[str, Any]], t_s: float | None, seen: dict[str, str], out: list[dict[str, Any]]
) -> None:
    for s in servos:
        role = str(s.get("role", s.get("id", "?")))
        problems = []
        if s.get("online") is False:
            problems.append("offline")
        if s.get("hardware_error"):
            problems.append(f"hardware_error=0x{int(s['hardware_error']):02x}")
        if s.get("alert"):
            problems.append("alert")
        state = ", ".join(problems)
        if seen.get(role, "") != state:
            out.append({"t_s": t_s, "source": f"servo {role}", "fault": state or "cleared"})
            seen[role] = state


def summarize(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read the whole log once and return its summary (JSON-serialisable)."""
    stream = read_log(path)
    counts: dict[str, int] = {}
    first_ns: int | None = None
    last_ns: int | None = None
    first_t: float | None = None
    last_t: float | None = None
    mission_name: str | None = None
    last_state: str | None = None
    events: list[dict[str, Any]] = []
    decisions: list[dict[str, Any]] = []
    commands: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    servo_seen: dict[str, str] = {}
    manip_fault: str | None = None
    for rec in stream:
        counts[rec.topic] = counts.get(rec.topic, 0) + 1
        first_ns = rec.log_time_ns if first_ns is None else min(first_ns, rec.log_time_ns)
        last_ns = rec.log_time_ns if last_ns is None else max(last_ns, rec.log_time_ns)
        if rec.t_s is not None:
            first_t = rec.t_s if first_t is None else min(first_t, rec.t_s)
            last_t = rec.t_s if last_t is None else max(last_t, rec.t_s)
        d = rec.data
        if rec.topic == "/mission/progress":
            mission_name = mission_name or d.get("mission")
            last_state = d.get("state", last_state)
        elif rec.topic == "/mission/events":
            if d.get("level") in WARNING_LEVELS:
                events.append({k: d.get(k) for k in ("t_s", "level", "source", "kind", "message")})
        elif rec.topic == "/safety/decisions":
            decisions.append({k: d.get(k) for k in ("t_s", "rule", "reason", "actions", "severity")})
        elif rec.topic == "/operator/commands":
            commands.append({k: d.get(k) for k in ("t_s", "command", "operator", "step")})
        elif rec.topic == "/manipulator/state":
            fault = d.get("fault")
            if fault != manip_fault:
                faults.append({"t_s": rec.t_s, "source": "manipulator", "fault": fault or "cleared"})
                manip_fault = fault
            _servo_faults(list(d.get("servos") or []), rec.t_s, servo_seen, faults)
        elif rec.topic == "/servo/states":
            _servo_faults(list(d.get("servos") or []), rec.t_s, servo_seen, faults)
    run = stream.metadata.get("run", {})
    run_end = stream.metadata.get("run_end")
    command_line: Any = run.get("command_line")
    if command_line:
        with contextlib.suppress(ValueError):
            command_line = json.loads(command_line)
    closed = not stream.torn and run_end is not None
    if run_end is not None and run_end.get("outcome"):
        ended = run_end["outcome"]
    elif last_state is not None:
        ended = f"last mission state {last_state}"
    else:
        ended = "unknown"
    if not closed:
        ended += " (log not closed: the process was killed or is still running)"
    return {
        "file": str(Path(path)),
        "size_bytes": Path(path).stat().st_size,
        "complete": closed,
        "torn": stream.torn,
        "mission": run.get("mission") or mission_name,
        "profile": run.get("profile") or None,
        "command_line": command_line,
        "versions": {k.removesuffix("_version"): v for k, v in run.items() if k.endswith("_version")},
        "start_utc": _utc(first_ns) or run.get("started_utc"),
        "end_utc": _utc(last_ns),
        "duration_s": None if first_ns is None or last_ns is None else (last_ns - first_ns) / 1e9,
        "supervisor_time_s": None if first_t is None or last_t is None else [first_t, last_t],
        "ended": ended,
        "exit_code": (
            int(run_end["exit_code"]) if run_end and run_end.get("exit_code", "").lstrip("-").isdigit() else None
        ),
        "final_mission_state": last_state,
        "messages": sum(counts.values()),
        "counts": counts,
        "bad_records": stream.bad_records,
        "events": events,
        "safety_decisions": decisions,
        "faults": faults,
        "operator_commands": commands,
    }


def _t(t: Any) -> str:
    return f"{t:9.3f} s" if isinstance(t, int | float) else "        ? s"


def _limited(rows: list[str]) -> list[str]:
    if len(rows) <= TEXT_LIST_LIMIT:
        return rows
    return [*rows[:TEXT_LIST_LIMIT], f"    ... {len(rows) - TEXT_LIST_LIMIT} more (see --json)"]


def _grouped_faults(faults: list[dict[str, Any]]) -> list[tuple[Any, str, str]]:
    """Servo faults seen at the same time with the same text on one line ("servos a, b: offline")."""
    groups: list[tuple[Any, list[str], str, bool]] = []  # (t_s, names, fault, is_servo)
    for f in faults:
        src = str(f["source"])
        is_servo = src.startswith("servo ")
        name = src.removeprefix("servo ")
        last = groups[-1] if groups else None
        if last is not None and is_servo and last[3] and last[0] == f["t_s"] and last[2] == f["fault"]:
            last[1].append(name)
        else:
            groups.append((f["t_s"], [name], str(f["fault"]), is_servo))
    return [
        (t, (("servos " if len(names) > 1 else "servo ") if servo else "") + ", ".join(names), fault)
        for t, names, fault, servo in groups
    ]


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"{s['file']}  ({s['size_bytes']} bytes, {'complete' if s['complete'] else 'NOT CLOSED (torn)'})"]
    lines.append(f"  mission:   {s['mission'] or '?'}" + (f"   profile: {s['profile']}" if s["profile"] else ""))
    if s["command_line"]:
        cl = s["command_line"]
        lines.append(f"  command:   {' '.join(cl) if isinstance(cl, list) else cl}")
    lines.append(f"  start:     {s['start_utc'] or '?'}")
    lines.append(f"  end:       {s['end_utc'] or '?'}")
    dur = s["duration_s"]
    span = s["supervisor_time_s"]
    lines.append(
        f"  duration:  {'?' if dur is None else f'{dur:.3f} s'} wall"
        + ("" if span is None else f", supervisor time {span[0]:.3f} … {span[1]:.3f} s")
    )
    lines.append(f"  ended:     {s['ended']}" + ("" if s["exit_code"] is None else f" (exit code {s['exit_code']})"))
    lines.append(f"  messages:  {s['messages']}" + (f" ({s['bad_records']} unreadable)" if s["bad_records"] else ""))
    for topic, n in sorted(s["counts"].items()):
        lines.append(f"    {topic:<22} {n:>8}")
    lines.append(f"  safety decisions: {len(s['safety_decisions'])}")
    lines += _limited(
        [
            f"    {_t(d['t_s'])}  {d['rule']}: {d['reason']} -> {', '.join(d['actions'] or []) or 'no action'}"
            for d in s["safety_decisions"]
        ]
    )
    lines.append(f"  faults: {len(s['faults'])}")
    lines += _limited([f"    {_t(t)}  {src}: {fault}" for t, src, fault in _grouped_faults(s["faults"])])
    lines.append(f"  events (warning and above): {len(s['events'])}")
    lines += _limited(
        [f"    {_t(e['t_s'])}  {e['level']:<8} {e['source']}/{e['kind']}: {e['message']}" for e in s["events"]]
    )
    if s["operator_commands"]:
        lines.append(f"  operator commands: {len(s['operator_commands'])}")
        lines += _limited([f"    {_t(c['t_s'])}  {c['command']} by {c['operator']}" for c in s["operator_commands"]])
    return "\n".join(lines)
