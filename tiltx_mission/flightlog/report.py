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
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.flightlog.reader import FlightLogError, read_log
from tiltx_mission.profile import SERVO_ROLES

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tiltx_mission.flightlog.audit_results import AuditReport
    from tiltx_mission.flightlog.ulog import Px4Overlay

FIGURES = ("track", "altitude", "hold_distance", "arm", "tip", "servos", "battery", "timeline")
"""The figures, in page order (PNG files ``01-track.png`` ... ``08-timeline.png``)."""
NAN3 = (math.nan, math.nan, math.nan)


def _vec(v: Any, n: int = 3) -> tuple[float, ...]:
    if isinstance(v, list | tuple) and len(v) == n and all(isinstance(x, int | float) for x in v):
        return tuple(float(x) for x in v)
    return (math.nan,) * n


def _f(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _cfg(c: Any) -> tuple[float, float, float, float]:
    if not isinstance(c, dict):
        return (math.nan, math.nan, math.nan, math.nan)
    return (_f(c.get("tilt_rad")), _f(c.get("extension_m")), _f(c.get("kappa_per_m")), _f(c.get("phi_rad")))


@dataclass
class TimelineItem:
    t_s: float
    kind: str  # step, command, fault, safety, event, px4
    text: str
    end_s: float | None = None  # steps
    status: str = ""
    level: str = "info"


@dataclass
class FlightData:
    """One run's log as arrays (each topic's times in supervisor ``t_s``, ``*_wall`` Unix s)."""

    path: str
    size_bytes: int
    metadata: dict[str, dict[str, str]]
    torn: bool
    end_offset: int
    bad_records: int
    records: int
    last_record: tuple[int, str, float | None] | None  # index, topic, t_s
    # vehicle
    v_t: np.ndarray
    v_wall: np.ndarray
    v_pos: np.ndarray  # (n, 3)
    v_battery: np.ndarray  # 0..1
    v_voltage: np.ndarray
    v_in_air: np.ndarray
    v_mode: list[str]
    # mission progress
    p_t: np.ndarray
    p_hold_target: np.ndarray  # (n, 3), NaN without a target
    p_hold_distance: np.ndarray
    steps: list[dict[str, Any]]
    walls: list[dict[str, Any]]  # distinct approach geometries (target, direction, hover)
    hold_tolerances: list[float]
    # manipulator
    m_t: np.ndarray
    m_commanded: np.ndarray  # (n, 4) tilt rad, extension m, kappa 1/m, phi rad
    m_measured: np.ndarray
    m_tip_ned: np.ndarray  # (n, 3)
    m_tracking: np.ndarray
    # servos: role -> (t, current A, temperature C, voltage V)
    servos: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    events: list[dict[str, Any]]
    decisions: list[dict[str, Any]]
    commands: list[dict[str, Any]]
    faults: list[dict[str, Any]] = field(default_factory=list)

    @property
    def t_range(self) -> tuple[float, float]:
        ts = [a for a in (self.v_t, self.m_t, self.p_t) if len(a)]
        if not ts:
            return (0.0, 1.0)
        return (float(min(a[0] for a in ts)), float(max(a[-1] for a in ts)))


def collect(path: str | os.PathLike[str], progress: Callable[[float], None] | None = None) -> FlightData:
    """Read the log at ``path`` once (complete or torn) into :class:`FlightData`."""
    from tiltx_mission.flightlog.summary import _servo_faults

    p = Path(path)
    stream = read_log(p)
    size = p.stat().st_size
    v_t: list[float] = []
    v_wall: list[float] = []
    v_pos: list[tuple[float, ...]] = []
    v_bat: list[float] = []
    v_volt: list[float] = []
    v_air: list[bool] = []
    v_mode: list[str] = []
    p_t: list[float] = []
    p_tgt: list[tuple[float, ...]] = []
    p_dist: list[float] = []
    steps: list[dict[str, Any]] = []
    walls: list[dict[str, Any]] = []
    tolerances: list[float] = []
    m_t: list[float] = []
    m_cmd: list[tuple[float, ...]] = []
    m_meas: list[tuple[float, ...]] = []
    m_tip: list[tuple[float, ...]] = []
    m_trk: list[float] = []
    servo_rows: dict[str, list[tuple[float, float, float, float]]] = {}
    events: list[dict[str, Any]] = []
    decisions: list[dict[str, Any]] = []
    commands: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    servo_seen: dict[str, str] = {}
    manip_fault: str | None = None
    have_servo_topic = False
    n = 0
    last: tuple[int, str, float | None] | None = None
    next_report = 0.0
    for rec in stream:
        d = rec.data
        t = rec.t_s if rec.t_s is not None else math.nan
        last = (n, rec.topic, rec.t_s)
        n += 1
        if progress is not None and size:
            frac = stream.end_offset / size
            if frac >= next_report:
                progress(min(frac, 1.0))
                next_report = frac + 0.1
        if rec.topic == "/vehicle/state":
            v_t.append(t)
            v_wall.append(rec.log_time_ns / 1e9)
            v_pos.append(_vec(d.get("position_ned_m")))
            v_bat.append(_f(d.get("battery_remaining")))
            v_volt.append(_f(d.get("battery_voltage_v")))
            v_air.append(bool(d.get("in_air")))
            v_mode.append(str(d.get("flight_mode", "")))
        elif rec.topic == "/mission/progress":
            p_t.append(t)
            p_tgt.append(_vec(d.get("hold_target_ned_m")))
            p_dist.append(_f(d.get("hold_distance_m")))
            if isinstance(d.get("steps"), list) and d["steps"]:
                steps = d["steps"]
            w = d.get("wall")
            if isinstance(w, dict) and (not walls or walls[-1] != w):
                walls.append(w)
        elif rec.topic == "/manipulator/state":
            m_t.append(t)
            m_cmd.append(_cfg(d.get("commanded")))
            m_meas.append(_cfg(d.get("measured")))
            m_tip.append(_vec(d.get("tip_position_ned_m")))
            m_trk.append(_f(d.get("tracking_error_rad")))
            fault = d.get("fault")
            if fault != manip_fault:
                faults.append({"t_s": rec.t_s, "source": "manipulator", "fault": fault or "cleared"})
                manip_fault = fault
            if not have_servo_topic:
                _servo_rows(d.get("servos"), t, servo_rows)
            _servo_faults(list(d.get("servos") or []), rec.t_s, servo_seen, faults)
        elif rec.topic == "/servo/states":
            if not have_servo_topic:  # the servo topic is the source from now on
                have_servo_topic = True
                servo_rows.clear()
            _servo_rows(d.get("servos"), t, servo_rows)
        elif rec.topic == "/mission/events":
            events.append({k: d.get(k) for k in ("t_s", "level", "source", "kind", "message", "data")})
            raw = d.get("data")
            data: dict[str, Any] = raw if isinstance(raw, dict) else {}
            tol = data.get("hold_tolerance_m")
            if isinstance(tol, int | float) and tol not in tolerances:
                tolerances.append(float(tol))
            if d.get("kind") == "approach_planned" and not walls and isinstance(data.get("hover_ned_m"), list):
                walls.append({"hover_ned_m": data["hover_ned_m"], "yaw_rad": data.get("yaw_rad")})
            if d.get("kind") == "fault_injected":
                faults.append({"t_s": rec.t_s, "source": "injected", "fault": str(data.get("spec", d.get("message")))})
        elif rec.topic == "/safety/decisions":
            decisions.append({k: d.get(k) for k in ("t_s", "rule", "reason", "actions")})
        elif rec.topic == "/operator/commands":
            commands.append({k: d.get(k) for k in ("t_s", "command", "operator", "step")})
    if progress is not None:
        progress(1.0)
    if not tolerances:
        tolerances = _mission_tolerance(stream.metadata.get("run", {}))
    servos = {
        role: tuple(np.array(col, dtype=float) for col in zip(*rows, strict=True))
        for role, rows in servo_rows.items()
        if rows
    }
    order = {r: i for i, r in enumerate(SERVO_ROLES)}
    servos = dict(sorted(servos.items(), key=lambda kv: order.get(kv[0], 99)))

    def arr(x: list[Any], width: int | None = None) -> np.ndarray:
        a = np.array(x, dtype=float)
        return a.reshape(0, width) if width and not len(x) else a

    return FlightData(
        path=str(p),
        size_bytes=size,
        metadata=stream.metadata,
        torn=stream.torn,
        end_offset=stream.end_offset,
        bad_records=stream.bad_records,
        records=n,
        last_record=last,
        v_t=arr(v_t),
        v_wall=arr(v_wall),
        v_pos=arr(v_pos, 3),
        v_battery=arr(v_bat),
        v_voltage=arr(v_volt),
        v_in_air=np.array(v_air, dtype=bool),
        v_mode=v_mode,
        p_t=arr(p_t),
        p_hold_target=arr(p_tgt, 3),
        p_hold_distance=arr(p_dist),
        steps=steps,
        walls=walls,
        hold_tolerances=tolerances,
        m_t=arr(m_t),
        m_commanded=arr(m_cmd, 4),
        m_measured=arr(m_meas, 4),
        m_tip_ned=arr(m_tip, 3),
        m_tracking=arr(m_trk),
        servos=servos,  # type: ignore[arg-type]
        events=events,
        decisions=decisions,
        commands=commands,
        faults=faults,
    )


def _servo_rows(servos: Any, t: float, out: dict[str, list[tuple[float, float, float, float]]]) -> None:
    for s in servos or []:
        if isinstance(s, dict):
            out.setdefault(str(s.get("role", s.get("id"))), []).append(
                (t, _f(s.get("current_a")), _f(s.get("temperature_c")), _f(s.get("voltage_v")))
            )


def _mission_tolerance(run: dict[str, str]) -> list[float]:
    """The mission's hold tolerance from the mission file the run names, if it can still be read
    (older logs' move events lack it)."""
    src = run.get("mission_file")
    if not src or not Path(src).is_file():
        return []
    try:
        from tiltx_mission.mission.plan import load_mission

        return [float(load_mission(src).mission.vehicle.hold_tolerance_m)]
    except Exception:  # an edited or moved mission file: no tolerance drawn
        return []


# ============================================================================ series


def track_series(d: FlightData) -> dict[str, Any]:
    """The vehicle's NED track, the distinct hold targets and their tolerance radius."""
    targets = d.p_hold_target[np.all(np.isfinite(d.p_hold_target), axis=1)] if len(d.p_hold_target) else d.p_hold_target
    distinct: list[tuple[float, float, float]] = []
    for row in targets:
        tpl = (float(row[0]), float(row[1]), float(row[2]))
        if tpl not in distinct:
            distinct.append(tpl)
    return {
        "t": d.v_t,
        "ned": d.v_pos,
        "hold_targets": np.array(distinct, dtype=float).reshape(-1, 3),
        "tolerance_m": max(d.hold_tolerances) if d.hold_tolerances else None,
    }


def altitude_series(d: FlightData) -> dict[str, np.ndarray]:
    """Altitude above home (−D) of the vehicle and of the hold target."""
    return {
        "t": d.v_t,
        "altitude_m": -d.v_pos[:, 2] if len(d.v_pos) else np.zeros(0),
        "target_t": d.p_t,
        "target_altitude_m": -d.p_hold_target[:, 2] if len(d.p_hold_target) else np.zeros(0),
    }


def hold_distance_series(d: FlightData) -> dict[str, Any]:
    """Distance to the hold target as the mission progress reports it (NaN without a target)."""
    return {
        "t": d.p_t,
        "distance_m": d.p_hold_distance,
        "tolerance_m": max(d.hold_tolerances) if d.hold_tolerances else None,
    }


def arm_series(d: FlightData) -> dict[str, np.ndarray]:
    """Commanded and measured configuration in the report's units (deg, mm, 1/m, deg)."""
    scale = np.array([180 / math.pi, 1000.0, 1.0, 180 / math.pi])
    return {
        "t": d.m_t,
        "commanded": d.m_commanded * scale if len(d.m_commanded) else d.m_commanded,
        "measured": d.m_measured * scale if len(d.m_measured) else d.m_measured,
        "tracking_error_deg": np.degrees(d.m_tracking),
    }


ARM_AXES = ("tilt (deg)", "extension (mm)", "κ (1/m)", "φ (deg)")


def tip_series(d: FlightData) -> dict[str, Any]:
    """The tip in NED (``tip_position_ned_m``), the mission's targets (the conduit: its point and
    axis) and the approach's hover points, from the approach step (``/mission/progress`` wall)."""
    targets: list[tuple[float, ...]] = []
    directions: list[tuple[float, ...]] = []
    hovers: list[tuple[float, ...]] = []
    for w in d.walls:  # distinct geometries (the wall is republished with every progress record)
        t = _vec(w.get("target_ned_m"))
        dr = _vec(w.get("direction_ned"))
        if all(math.isfinite(x) for x in t) and (t, dr) not in zip(targets, directions, strict=True):
            targets.append(t)
            directions.append(dr)
        h = _vec(w.get("hover_ned_m"))
        if all(math.isfinite(x) for x in h) and h not in hovers:
            hovers.append(h)
    return {
        "t": d.m_t,
        "tip_ned": d.m_tip_ned,
        "targets_ned": np.array(targets, dtype=float).reshape(-1, 3),
        "directions_ned": np.array(directions, dtype=float).reshape(-1, 3),
        "hover_ned": np.array(hovers, dtype=float).reshape(-1, 3),
    }


def servo_series(d: FlightData) -> dict[str, dict[str, np.ndarray]]:
    """Per servo role: time, current (mA), temperature (°C), voltage (V)."""
    return {
        role: {"t": t, "current_ma": cur * 1000.0, "temperature_c": temp, "voltage_v": volt}
        for role, (t, cur, temp, volt) in d.servos.items()
    }


def battery_series(d: FlightData) -> dict[str, np.ndarray]:
    return {"t": d.v_t, "remaining_pct": d.v_battery * 100.0, "voltage_v": d.v_voltage}


def timeline_items(d: FlightData, px4: Px4Overlay | None = None) -> list[TimelineItem]:
    """Steps (with their spans), operator commands, faults, safety decisions, the warnings and
    errors among the events, and PX4's mode changes and failsafe flags when a ULog is given; in
    time order."""
    t_end = d.t_range[1]
    items: list[TimelineItem] = []
    for s in d.steps:
        if s.get("started_s") is None:
            continue
        end = s.get("ended_s")
        items.append(
            TimelineItem(
                float(s["started_s"]),
                "step",
                f"{int(s.get('index', 0)) + 1} {s.get('label', s.get('kind', ''))}",
                end_s=float(end) if end is not None else t_end,
                status=str(s.get("status", "")),
            )
        )
    for c in d.commands:
        who = f" by {c['operator']}" if c.get("operator") else ""
        items.append(TimelineItem(_f(c.get("t_s")), "command", f"{c.get('command')}{who}"))
    for f in d.faults:
        items.append(TimelineItem(_f(f.get("t_s")), "fault", f"{f['source']}: {f['fault']}", level="warning"))
    for dec in d.decisions:
        acts = ", ".join(dec.get("actions") or []) or "no action"
        items.append(
            TimelineItem(
                _f(dec.get("t_s")), "safety", f"{dec.get('rule')}: {dec.get('reason')} -> {acts}", level="critical"
            )
        )
    for e in d.events:
        if e.get("level") in ("warning", "error", "critical") and e.get("source") != "safety":
            items.append(
                TimelineItem(
                    _f(e.get("t_s")),
                    "event",
                    f"{e.get('source')}/{e.get('kind')}: {e.get('message')}",
                    level=str(e["level"]),
                )
            )
    if px4 is not None:
        for t, name in px4.nav_changes():
            items.append(TimelineItem(t, "px4", f"PX4 nav state {name}"))
        for t, flag, raised in px4.failsafe_changes():
            items.append(
                TimelineItem(
                    t, "px4", f"PX4 {flag} {'raised' if raised else 'cleared'}", level="warning" if raised else "info"
                )
            )
    items.sort(key=lambda i: math.inf if math.isnan(i.t_s) else i.t_s)
    return items


# ============================================================================ figures

STATUS_COLOUR = {
    "done": "tab:green",
    "failed": "tab:red",
    "aborted": "tab:red",
    "running": "tab:blue",
    "waiting": "gold",
}
ROW = {"step": 0, "command": 1, "fault": 2, "safety": 3, "event": 4, "px4": 5}
PX4_STYLE: dict[str, Any] = {"color": "tab:orange", "lw": 1.0, "alpha": 0.9}
PX4_SP_STYLE: dict[str, Any] = {"color": "tab:purple", "lw": 1.0, "ls": "--", "alpha": 0.9}


def _mark_torn(ax: Any, d: FlightData) -> None:
    if d.torn and d.last_record is not None and d.last_record[2] is not None:
        ax.axvline(d.last_record[2], color="red", ls=":", lw=1)


def make_figures(d: FlightData, px4: Px4Overlay | None = None) -> dict[str, Figure]:
    """One matplotlib figure per name of :data:`FIGURES` (Agg; the caller closes them)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    figs: dict[str, Figure] = {}

    # 1 track
    tr = track_series(d)
    fig = Figure(figsize=(11, 5), layout="constrained")
    top, side = fig.subplots(1, 2)
    ned = tr["ned"]
    if len(ned):
        top.plot(ned[:, 1], ned[:, 0], lw=1, label="vehicle (our log)")
        side.plot(ned[:, 0], -ned[:, 2], lw=1)  # (one legend entry for both panels)
    for i, tg in enumerate(tr["hold_targets"]):
        top.plot(tg[1], tg[0], "kx", label="hold targets" if i == 0 else None)
        side.plot(tg[0], -tg[2], "kx")
        if tr["tolerance_m"]:
            top.add_patch(Circle((tg[1], tg[0]), tr["tolerance_m"], fill=False, ls="--", color="grey"))
            side.add_patch(Circle((tg[0], -tg[2]), tr["tolerance_m"], fill=False, ls="--", color="grey"))
    if px4 is not None:
        top.plot(px4.pos[:, 1], px4.pos[:, 0], label="PX4 estimator", **PX4_STYLE)
        side.plot(px4.pos[:, 0], -px4.pos[:, 2], **PX4_STYLE)
        if len(px4.sp):
            top.plot(px4.sp[:, 1], px4.sp[:, 0], label=f"PX4 setpoint ({px4.setpoint_topic})", **PX4_SP_STYLE)
            side.plot(px4.sp[:, 0], -px4.sp[:, 2], **PX4_SP_STYLE)
    tol = f" (tolerance {tr['tolerance_m']:.2f} m dashed)" if tr["tolerance_m"] else ""
    top.set(title="track from above" + tol, xlabel="east (m)", ylabel="north (m)")
    # equal scales, with the narrower axis widened to the other's span (a straight flight north
    # would otherwise squash the east axis to a sliver with overlapping tick labels)
    top.set_aspect("equal", adjustable="datalim")
    side.set(title="track from the side", xlabel="north (m)", ylabel="up (m)", aspect="equal")
    fig.legend(loc="outside lower center", fontsize="small", ncol=4)
    figs["track"] = fig

    # 2 altitude
    al = altitude_series(d)
    fig = Figure(figsize=(11, 3.5), layout="constrained")
    ax = fig.subplots()
    ax.plot(al["t"], al["altitude_m"], lw=1, label="vehicle (our log)")
    ax.plot(al["target_t"], al["target_altitude_m"], "k--", lw=1, label="hold target")
    if px4 is not None:
        ax.plot(px4.t_pos, -px4.pos[:, 2], label="PX4 estimator", **PX4_STYLE)
        if len(px4.sp):
            ax.plot(px4.t_sp, -px4.sp[:, 2], label="PX4 setpoint", **PX4_SP_STYLE)
    _mark_torn(ax, d)
    ax.set(title="altitude above home", xlabel="t (s)", ylabel="up (m)")
    ax.legend(loc="best", fontsize="small")
    figs["altitude"] = fig

    # 3 distance to the hold target
    hd = hold_distance_series(d)
    fig = Figure(figsize=(11, 3.5), layout="constrained")
    ax = fig.subplots()
    ax.plot(hd["t"], hd["distance_m"], lw=1, label="distance to the hold target")
    if hd["tolerance_m"]:
        ax.axhline(hd["tolerance_m"], color="grey", ls="--", lw=1, label=f"tolerance {hd['tolerance_m']:.2f} m")
    if px4 is not None and len(px4.sp):
        sp = np.column_stack([np.interp(px4.t_pos, px4.t_sp, px4.sp[:, i]) for i in range(3)])
        ax.plot(px4.t_pos, np.linalg.norm(px4.pos - sp, axis=1), label="PX4 estimator to PX4 setpoint", **PX4_STYLE)
    _mark_torn(ax, d)
    ax.set(title="distance to the hold target", xlabel="t (s)", ylabel="m", ylim=(0, None))
    ax.legend(loc="best", fontsize="small")
    figs["hold_distance"] = fig

    # 4 arm configuration
    ar = arm_series(d)
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(5, 1, sharex=True)
    for i, name in enumerate(ARM_AXES):
        if len(ar["t"]):
            axes[i].plot(ar["t"], ar["commanded"][:, i], "m--", lw=1, label="commanded")
            axes[i].plot(ar["t"], ar["measured"][:, i], "c-", lw=1, label="measured")
        axes[i].set_ylabel(name)
    axes[4].plot(ar["t"], ar["tracking_error_deg"], "k-", lw=1)
    axes[4].set(ylabel="track err (deg)", xlabel="t (s)")
    axes[0].legend(loc="best", fontsize="small")
    axes[0].set_title("arm: commanded vs measured configuration")
    for a in axes:
        _mark_torn(a, d)
    figs["arm"] = fig

    # 5 tip against the targets
    tp = tip_series(d)
    fig = Figure(figsize=(11, 5), layout="constrained")
    top, side = fig.subplots(1, 2)
    tip = tp["tip_ned"]
    if len(tip):
        top.plot(tip[:, 1], tip[:, 0], "c-", lw=1, label="tip")
        side.plot(tip[:, 0], -tip[:, 2], "c-", lw=1)
    if len(ned):
        top.plot(ned[:, 1], ned[:, 0], color="lightgrey", lw=1, label="vehicle")
        side.plot(ned[:, 0], -ned[:, 2], color="lightgrey", lw=1)
    for i, (tg, dr) in enumerate(zip(tp["targets_ned"], tp["directions_ned"], strict=True)):
        top.plot(tg[1], tg[0], "rx", ms=9, label="target (conduit)" if i == 0 else None)
        side.plot(tg[0], -tg[2], "rx", ms=9)
        if np.all(np.isfinite(dr)):
            axis = tg + 0.1 * dr
            top.plot([tg[1], axis[1]], [tg[0], axis[0]], "r-", lw=2)
            side.plot([tg[0], axis[0]], [-tg[2], -axis[2]], "r-", lw=2)
    for i, h in enumerate(tp["hover_ned"]):
        top.plot(h[1], h[0], "k+", ms=9, label="hover point" if i == 0 else None)
        side.plot(h[0], -h[2], "k+", ms=9)
    top.set(title="tip from above (conduit axis red)", xlabel="east (m)", ylabel="north (m)")
    top.set_aspect("equal", adjustable="datalim")
    side.set(title="tip from the side", xlabel="north (m)", ylabel="up (m)", aspect="equal")
    fig.legend(loc="outside lower center", fontsize="small", ncol=4)
    figs["tip"] = fig

    # 6 servos
    sv = servo_series(d)
    fig = Figure(figsize=(11, 6), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for role, s in sv.items():
        axes[0].plot(s["t"], s["current_ma"], lw=1, label=role)
        axes[1].plot(s["t"], s["temperature_c"], lw=1, label=role)
        axes[2].plot(s["t"], s["voltage_v"], lw=1, label=role)
    axes[0].set(ylabel="current (mA)", title="servos")
    axes[1].set(ylabel="temperature (°C)")
    axes[2].set(ylabel="voltage (V)", xlabel="t (s)")
    if sv:
        axes[0].legend(loc="best", fontsize="small", ncol=len(sv))
    for a in axes:
        _mark_torn(a, d)
    figs["servos"] = fig

    # 7 battery
    bt = battery_series(d)
    fig = Figure(figsize=(11, 3.5), layout="constrained")
    ax = fig.subplots()
    ax.plot(bt["t"], bt["remaining_pct"], "g-", lw=1, label="remaining (%)")
    ax.set(title="battery", xlabel="t (s)", ylabel="remaining (%)")
    ax2 = ax.twinx()
    ax2.plot(bt["t"], bt["voltage_v"], "b-", lw=1, label="voltage (V)")
    ax2.set_ylabel("voltage (V)")
    _mark_torn(ax, d)
    figs["battery"] = fig

    # 8 timeline
    items = timeline_items(d, px4)
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax = fig.subplots()
    for it in items:
        if math.isnan(it.t_s):
            continue
        row = ROW[it.kind]
        if it.kind == "step":
            end = it.end_s if it.end_s is not None else it.t_s
            ax.barh(
                row,
                max(end - it.t_s, 1e-3),
                left=it.t_s,
                height=0.6,
                color=STATUS_COLOUR.get(it.status, "grey"),
                edgecolor="k",
                lw=0.3,
            )
        else:
            colour = {"critical": "red", "error": "red", "warning": "orange"}.get(it.level, "tab:blue")
            ax.plot(it.t_s, row, "|", color=colour, ms=14, mew=2)
    _mark_torn(ax, d)
    ax.set_yticks(list(ROW.values()), [k if k != "event" else "warnings" for k in ROW])
    ax.set(title="timeline: steps (green done, red failed), operator, faults, safety, warnings, PX4", xlabel="t (s)")
    ax.invert_yaxis()
    figs["timeline"] = fig
    return figs


# ============================================================================ the page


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
