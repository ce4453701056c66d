"""The flight review's series: one function per figure that returns exactly what its figure
draws, in the report's units (:func:`track_series`, :func:`altitude_series`,
:func:`hold_distance_series`, :func:`arm_series`, :func:`tip_series`, :func:`servo_series`,
:func:`battery_series`), and the timeline (:class:`TimelineItem`, :func:`timeline_items`, with
PX4's mode changes and failsafe flags when a ULog is given). Step 2 of the pipeline in
:mod:`tiltx_mission.flightlog.report`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.flightlog.report_data import FlightData, _f, _vec

if TYPE_CHECKING:
    from tiltx_mission.flightlog.ulog import Px4Overlay


@dataclass
class TimelineItem:
    t_s: float
    kind: str  # step, command, fault, safety, event, px4
    text: str
    end_s: float | None = None  # steps
    status: str = ""
    level: str = "info"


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
