"""Guidance to the pilot in piloted flight: where the precomputed hover point is, seen from the
vehicle (pure functions, no clock, no I/O).

Frames. Positions are PX4 local NED (m). The offset is the vector from the vehicle to the hover
point expressed in the vehicle's own frame, **body FRD rotated by the yaw only** (the pilot's
sticks in position mode act in that frame: pitch forward, roll right, throttle up, yaw right):

* ``forward_m = cos(yaw) * dN + sin(yaw) * dE``
* ``right_m = -sin(yaw) * dN + cos(yaw) * dE``
* ``down_m = dD`` (positive: the hover point is below, descend)

``yaw_error_rad`` is the hover yaw minus the vehicle's yaw, wrapped to [-pi, pi): positive means
turn right (clockwise seen from above, as NED yaw grows). Roll and pitch are left out on purpose:
a multirotor tilts to move, and the pilot's frame is the heading.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from tiltx_mission.messages import FlightMode, GuidanceCue, PilotGuidance

Vec = Sequence[float]


def wrap_pi(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def body_offset(vehicle_ned_m: Vec, yaw_rad: float, target_ned_m: Vec) -> tuple[float, float, float]:
    """The target relative to the vehicle in the vehicle's yaw-only body FRD frame (forward,
    right, down; m)."""
    dn = float(target_ned_m[0]) - float(vehicle_ned_m[0])
    de = float(target_ned_m[1]) - float(vehicle_ned_m[1])
    dd = float(target_ned_m[2]) - float(vehicle_ned_m[2])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dn + s * de, -s * dn + c * de, dd


def _axis(value: float, plus: str, minus: str) -> str:
    return f"{plus if value >= 0 else minus} {abs(value):.2f} m"


def offset_text(forward_m: float, right_m: float, down_m: float, yaw_error_rad: float | None) -> str:
    """The offsets as a pilot reads them: the largest first, e.g. 'FORWARD 0.42 m  LEFT 0.10 m
    UP 0.05 m  YAW RIGHT 12 deg'."""
    parts = [
        (abs(forward_m), _axis(forward_m, "FORWARD", "BACK")),
        (abs(right_m), _axis(right_m, "RIGHT", "LEFT")),
        (abs(down_m), _axis(down_m, "DOWN", "UP")),
    ]
    text = "  ".join(t for _, t in sorted(parts, key=lambda p: -p[0]))
    if yaw_error_rad is not None:
        deg = math.degrees(yaw_error_rad)
        text += f"  YAW {'RIGHT' if deg >= 0 else 'LEFT'} {abs(deg):.0f} deg"
    return text


def guide(
    t_s: float,
    position_ned_m: Vec | None,
    yaw_rad: float | None,
    hover_ned_m: Vec,
    yaw_target_rad: float | None,
    *,
    tolerance_m: float,
    yaw_tolerance_rad: float,
    target: str | None = None,
    held_s: float = 0.0,
    stable_s: float = 0.0,
    flight_mode: FlightMode = FlightMode.unknown,
    message: str | None = None,
) -> PilotGuidance:
    """The guidance to ``hover_ned_m`` (and ``yaw_target_rad``; None: any heading) from the
    vehicle at ``position_ned_m`` heading ``yaw_rad``: ``hold_here`` within ``tolerance_m`` (3-D)
    and ``yaw_tolerance_rad``, else ``fly_to`` with the offsets. Without a position or a yaw the
    offsets are unknown (None) and the text says so."""
    hover = (float(hover_ned_m[0]), float(hover_ned_m[1]), float(hover_ned_m[2]))
    common = {
        "t_s": t_s,
        "target": target,
        "hover_ned_m": hover,
        "yaw_target_rad": yaw_target_rad,
        "tolerance_m": tolerance_m,
        "yaw_tolerance_rad": yaw_tolerance_rad,
        "held_s": held_s,
        "stable_s": stable_s,
        "flight_mode": flight_mode,
        "message": message,
    }
    if position_ned_m is None or yaw_rad is None:
        return PilotGuidance(cue=GuidanceCue.fly_to, text="NO POSITION: hold, wait for the estimate", **common)
    f, r, d = body_offset(position_ned_m, yaw_rad, hover)
    dist = math.sqrt(f * f + r * r + d * d)
    yaw_err = None if yaw_target_rad is None else wrap_pi(yaw_target_rad - yaw_rad)
    within = dist <= tolerance_m and (yaw_err is None or abs(yaw_err) <= yaw_tolerance_rad)
    text = "HOLD HERE" if within else offset_text(f, r, d, yaw_err)
    return PilotGuidance(
        cue=GuidanceCue.hold_here if within else GuidanceCue.fly_to,
        text=text,
        forward_m=f,
        right_m=r,
        down_m=d,
        yaw_error_rad=yaw_err,
        distance_m=dist,
        within_tolerance=within,
        **common,
    )
