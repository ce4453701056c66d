"""The flight review's data: :func:`collect` reads a log once (streaming, torn logs too) into a
:class:`FlightData` of numpy arrays and lists, one group per topic (vehicle, mission progress,
manipulator, servos, events, decisions, operator commands, faults); and the helpers that read
vectors, numbers and configurations out of record data. Step 1 of the pipeline in
:mod:`tiltx_mission.flightlog.report`."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltx_mission.flightlog.reader import read_log
from tiltx_mission.profile import SERVO_ROLES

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
