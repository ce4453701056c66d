"""The audit's view of a log record (:class:`_Rec`: index, topic, log time, supervisor time,
data), made from any record the readers return (:func:`_as_rec`); the one-line summary of a
record and the :class:`~tiltx_mission.flightlog.audit_results.Evidence` made of it
(:meth:`_Rec.evidence`); and the small helpers that read numbers and vectors out of record data
and print times and heights."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tiltx_mission.flightlog.audit_results import Evidence

SKIP_DATA_KEYS = ("servos", "steps")  # bulky fields left out of the evidence's data


@dataclass(frozen=True)
class _Rec:
    i: int
    topic: str
    log_time_ns: int
    t_s: float | None
    data: Mapping[str, Any]

    @property
    def wall_s(self) -> float:
        return self.log_time_ns / 1e9

    @property
    def kind(self) -> str:
        return str(self.data.get("kind", ""))

    @property
    def ddata(self) -> Mapping[str, Any]:
        d = self.data.get("data")
        return d if isinstance(d, Mapping) else {}

    def did_not_happen(self) -> bool:
        d = self.ddata
        return d.get("refused") is True or d.get("accepted") is False

    def evidence(self) -> Evidence:
        """This record as the evidence of a violation: its place, summary and data (without the
        bulky fields)."""
        data = {k: v for k, v in self.data.items() if k not in SKIP_DATA_KEYS}
        return Evidence(self.i, self.topic, self.t_s, self.log_time_ns, _summary(self), data)


def _as_rec(i: int, r: Any) -> _Rec:
    data = getattr(r, "data", None)
    if data is None:
        msg = getattr(r, "msg", None)
        data = msg.model_dump(mode="json") if msg is not None else {}
    if not isinstance(data, Mapping):
        data = {}
    t = getattr(r, "t_s", None)
    if not isinstance(t, int | float):
        t = data.get("t_s", data.get("t_end_s"))
    return _Rec(i, str(r.topic), int(r.log_time_ns), float(t) if isinstance(t, int | float) else None, data)


def _at(t: float | None) -> str:
    return "t=?" if t is None else f"t={t:.3f} s"


def _height(h: float, where: str) -> str:
    return f"{h:.3f} m above the {where}" if h >= 0 else f"{-h:.3f} m below the {where}"


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


def _vec(x: Any) -> tuple[float, float, float] | None:
    if isinstance(x, list | tuple) and len(x) == 3:
        v = [_num(a) for a in x]
        if all(a is not None for a in v):
            return (v[0], v[1], v[2])  # type: ignore[return-value]
    return None


def _summary(r: _Rec) -> str:
    d = r.data
    if r.topic == "/mission/events":
        extra = ""
        dd = r.ddata
        if r.kind == "manipulator_move_started":
            extra = (
                f" (in_air {dd.get('in_air')}, stable {dd.get('stable')}, hold distance "
                f"{_fmt(dd.get('hold_distance_m'))} m, tolerance {_fmt(dd.get('hold_tolerance_m'))} m)"
            )
        return f"{r.kind}: {d.get('message', '')}{extra}"
    if r.topic == "/safety/decisions":
        acts = ", ".join(str(a) for a in d.get("actions") or []) or "no action"
        return f"{d.get('rule')}: {d.get('reason')} -> {acts}"
    if r.topic == "/manipulator/state":
        cmd = d.get("commanded") or {}
        tip = _vec(d.get("tip_position_ned_m"))
        tilt = _num(cmd.get("tilt_rad")) if isinstance(cmd, Mapping) else None
        return (
            f"status {d.get('status')}, move {d.get('move')}, stowed {d.get('stowed')}"
            + ("" if tilt is None else f", commanded tilt {math.degrees(tilt):.1f} deg")
            + ("" if tip is None else f", tip D {tip[2]:.3f} m")
        )
    if r.topic == "/vehicle/state":
        p = _vec(d.get("position_ned_m"))
        return f"mode {d.get('flight_mode')}, armed {d.get('armed')}, in_air {d.get('in_air')}" + (
            "" if p is None else f", NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m"
        )
    if r.topic == "/operator/commands":
        return f"{d.get('command')} by {d.get('operator')}"
    return ", ".join(f"{k}={v}" for k, v in list(d.items())[:4])


def _fmt(x: Any) -> str:
    v = _num(x)
    return "?" if v is None else f"{v:.3f}"


def _num_text(x: Any) -> float | None:
    try:
        return None if x is None else _num(float(x))
    except (TypeError, ValueError):
        return None
