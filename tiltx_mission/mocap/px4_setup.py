"""The PX4 parameters a motion-capture setup needs, read from and set on a vehicle.

:func:`wanted_params` is the table (pure): each parameter, the value a mocap setup wants, whether
PX4 applies it only after a reboot (module.yaml ``reboot_required``), and why. :func:`check` turns
the vehicle's values into rows with what differs. :func:`read_params`, :func:`set_params` and
:func:`reboot` talk to PX4 through MAVSDK's Param and Action plugins (a connected ``System``).

Why these values (PX4 main, ``src/modules/ekf2/params_*.yaml``; docs.px4.io "Using Vision or
Motion Capture Systems"):

* ``EKF2_EV_CTRL`` 11: fuse EV horizontal position (bit 0), vertical position (1) and yaw (3);
  the bridge sends no velocity (bit 2 would be unused). Yaw from the mocap makes PX4's heading
  the arena's (the bridge's LOCAL_FRD frame).
* ``EKF2_HGT_REF`` 3: vision is the height reference (the barometer drifts indoors, and in the
  propellers' wash). Reboot.
* ``EKF2_GPS_CTRL`` 0: no GNSS indoors (a GPS fix seen through a window would fight the mocap).
* ``EKF2_MAG_TYPE`` 5 (none): indoors the field is disturbed; the heading comes from EV yaw. Reboot.
* ``EKF2_EV_NOISE_MD`` 0 with ``EKF2_EVP_NOISE`` 0.01 m and ``EKF2_EVA_NOISE`` 0.05 rad (PX4's
  minimums): use the variance the bridge sends (millimetres), not PX4's 0.1 m default floor.
* ``EKF2_EV_DELAY``: PX4 stamps each EV sample at arrival (MAVSDK 4.1 runs no timesync), so the
  delay is the bridge's measured capture-to-send latency, rounded up to a millisecond. Reboot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class WantedParam:
    name: str
    value: float
    integer: bool
    reboot: bool
    why: str


@dataclass(frozen=True)
class ParamRow:
    wanted: WantedParam
    current: float | None
    """The vehicle's value (None: not read, or PX4 has no such parameter)."""

    @property
    def ok(self) -> bool:
        return self.current is not None and math.isclose(self.current, self.wanted.value, rel_tol=1e-6, abs_tol=1e-6)


def wanted_params(ev_delay_ms: float = 0.0) -> list[WantedParam]:
    delay = float(max(0, math.ceil(ev_delay_ms))) if math.isfinite(ev_delay_ms) else 0.0
    return [
        WantedParam("EKF2_EV_CTRL", 11, True, False, "fuse EV horizontal position, vertical position and yaw"),
        WantedParam("EKF2_HGT_REF", 3, True, True, "vision is the height reference"),
        WantedParam("EKF2_GPS_CTRL", 0, True, False, "no GNSS indoors"),
        WantedParam("EKF2_MAG_TYPE", 5, True, True, "no magnetometer indoors: the heading is the mocap's"),
        WantedParam("EKF2_EV_NOISE_MD", 0, True, False, "use the variance the bridge sends"),
        WantedParam("EKF2_EVP_NOISE", 0.01, False, False, "lowest position noise floor (m), not 0.1"),
        WantedParam("EKF2_EVA_NOISE", 0.05, False, False, "lowest attitude noise floor (rad)"),
        WantedParam("EKF2_EV_DELAY", delay, False, True, "the bridge's measured latency (ms): PX4 stamps at arrival"),
    ]


def check(values: dict[str, float | None], wanted: Sequence[WantedParam]) -> list[ParamRow]:
    return [ParamRow(w, values.get(w.name)) for w in wanted]


def _fmt(v: float | None, integer: bool) -> str:
    if v is None:
        return "-"
    return str(round(v)) if integer else f"{v:g}"


def format_table(rows: Sequence[ParamRow], *, with_current: bool) -> str:
    head = f"{'parameter':<18} {'wanted':>7}" + (f" {'now':>7}  " if with_current else "  ") + "reboot  why"
    lines = [head]
    for r in rows:
        w = r.wanted
        cur = ""
        if with_current:
            mark = "ok" if r.ok else "SET"
            cur = f" {_fmt(r.current, w.integer):>7} {mark:>3}"
        lines.append(f"{w.name:<18} {_fmt(w.value, w.integer):>7}{cur}  {'yes' if w.reboot else 'no':<6}  {w.why}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- MAVSDK I/O


async def read_params(system: Any, names: Sequence[str]) -> dict[str, float | None]:
    """Each parameter's value through MAVSDK's Param plugin (None when PX4 does not have it)."""
    from mavsdk.asyncio.plugins.param import ParamAsync

    param = ParamAsync(system)
    out: dict[str, float | None] = {}
    for n in names:
        try:
            out[n] = float(await param.get_param_int(n))
        except Exception:
            try:
                out[n] = float(await param.get_param_float(n))
            except Exception:
                out[n] = None
    return out


async def set_params(system: Any, rows: Sequence[ParamRow]) -> list[str]:
    """Set every row that differs; the names set."""
    from mavsdk.asyncio.plugins.param import ParamAsync

    param = ParamAsync(system)
    done = []
    for r in rows:
        if r.ok:
            continue
        w = r.wanted
        if w.integer:
            await param.set_param_int(w.name, round(w.value))
        else:
            await param.set_param_float(w.name, float(w.value))
        done.append(w.name)
    return done


async def reboot(system: Any) -> None:
    """PX4's reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN): refused by PX4 while armed."""
    from mavsdk.asyncio.plugins.action import ActionAsync

    await ActionAsync(system).reboot()


__all__ = ["ParamRow", "WantedParam", "check", "format_table", "read_params", "reboot", "set_params", "wanted_params"]
