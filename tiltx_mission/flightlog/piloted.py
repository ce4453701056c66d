"""Figures of a piloted flight from its flight log (docs/piloted.md, README): how long from the
pilot's stable hover to the arm moving, and how well the pilot held the hover point while the arm
was inserted (the distance of the vehicle from the hold target, 3-D, from ``/vehicle/state``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class PilotedFigures:
    hover_to_arm_s: float | None
    """From ``pilot_hover_stable`` to the first ``manipulator_move_started`` (mission s; the
    operator's confirm is in it)."""
    insertion_max_m: float | None
    insertion_rms_m: float | None
    insertion_samples: int
    """The vehicle's distance from the hold target during the ``insert`` steps."""


def piloted_figures(records: list[Any]) -> PilotedFigures:
    """``records``: a log's typed records (:func:`tiltx_mission.flightlog.read_typed`)."""
    events = [r.msg for r in records if r.topic == "/mission/events"]
    stable = next((e for e in events if e.kind == "pilot_hover_stable"), None)
    move = next(
        (e for e in events if e.kind == "manipulator_move_started" and stable is not None and e.t_s >= stable.t_s), None
    )
    hover_to_arm = None if stable is None or move is None else move.t_s - stable.t_s
    target = None if stable is None else stable.data.get("hold_target_ned_m")
    spans: list[tuple[float, float]] = []
    start: float | None = None
    for e in events:
        if e.data.get("kind") != "insert":
            continue
        if e.kind == "step_started":
            start = e.t_s
        elif e.kind in ("step_done", "step_failed", "step_aborted") and start is not None:
            spans.append((start, e.t_s))
            start = None
    dists: list[float] = []
    if target is not None:
        for r in records:
            if r.topic != "/vehicle/state" or r.msg.position_ned_m is None:
                continue
            if any(a <= r.msg.t_s <= b for a, b in spans):
                dists.append(math.dist(r.msg.position_ned_m, target))
    return PilotedFigures(
        hover_to_arm,
        max(dists) if dists else None,
        math.sqrt(sum(d * d for d in dists) / len(dists)) if dists else None,
        len(dists),
    )


def piloted_figures_of(log: str | Path) -> PilotedFigures:
    from tiltx_mission.flightlog import read_typed

    return piloted_figures(list(read_typed(Path(log))))
