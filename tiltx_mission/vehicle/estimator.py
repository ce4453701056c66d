"""What PX4's estimator fuses: the vehicle part that reads it, and the pure judgement of it.

A mission declares its positioning (``vehicle.positioning``: ``gps``, ``rtk`` or
``mocap-vision``); preflight checks that against PX4 itself, so that a mission written for
motion capture that meets a GPS-configured PX4 is refused in seconds, naming the parameter, its
value and the value wanted, instead of failing on a hold that never settles.

:class:`Estimator` (the part) holds the :class:`~tiltx_mission.vehicle.connection.Connection`'s
Param plugin and MavlinkDirect subscription: it reads EKF2's parameters (:data:`EKF2_PARAMS`) and
keeps PX4's last ESTIMATOR_STATUS flags. :func:`judge_params` and :func:`judge_estimate` are pure.

What is wanted (PX4 main ``src/modules/ekf2/params_*.yaml``; ``tiltx-mission mocap px4-params``
prints and sets a full mocap setup):

* **mocap-vision**: ``EKF2_EV_CTRL`` bit 0 (horizontal position) and bit 1 (vertical position) —
  without bit 0 EKF2 never fuses the bridge's pose; ``EKF2_HGT_REF`` 3 (vision: the barometer
  drifts indoors and in the propellers' wash); ``EKF2_GPS_CTRL`` bit 0 clear (a GNSS position beside
  an arena frame that is not north-aligned fights the mocap). Then the estimate: ESTIMATOR_STATUS
  with a relative horizontal position (``POS_HORIZ_REL``; its ``CONST_POS_MODE`` is not judged:
  PX4 main sets it for a vehicle at rest, ``ekf_helper.cpp``), and,
  when the bridge runs, the bridge tracking the vehicle. ``EKF2_EV_DELAY`` far from the latency the
  bridge measures is a warning, not a refusal.
* **gps** / **rtk**: ``EKF2_GPS_CTRL`` bit 0; a 3D fix (``rtk``: an RTK float or fixed one);
  ESTIMATOR_STATUS with an absolute horizontal position (``POS_HORIZ_ABS``).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tiltx_mission.vehicle.connection import Connection

EKF2_PARAMS = ("EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_GPS_CTRL", "EKF2_EV_DELAY")
"""The EKF2 parameters preflight reads."""

HGT_REF_NAMES = {0: "baro", 1: "GNSS", 2: "range", 3: "vision"}

# MAVLink ESTIMATOR_STATUS_FLAGS
POS_HORIZ_REL = 8
POS_HORIZ_ABS = 16
CONST_POS_MODE = 128
"""(PX4 main: also set while the vehicle is at rest, with or without EV: not judged.)"""

GPS_3D_FIXES = frozenset({"FIX_3D", "FIX_DGPS", "RTK_FLOAT", "RTK_FIXED"})
RTK_FIXES = frozenset({"RTK_FLOAT", "RTK_FIXED"})
EV_DELAY_WARN_MS = 20.0
"""``EKF2_EV_DELAY`` this far from the bridge's measured latency: a warning."""


@dataclass(frozen=True)
class Finding:
    """One thing preflight found about the positioning. ``parameter`` with its ``value`` and the
    ``wanted`` value when a parameter is the cause; ``refuse``: the mission must not fly."""

    message: str
    refuse: bool = True
    parameter: str | None = None
    value: float | None = None
    wanted: str | None = None


def _bit(v: float | None, bit: int) -> bool | None:
    if v is None or not math.isfinite(v):
        return None
    return (int(v) >> bit) & 1 == 1


def _int(v: float | None) -> str:
    return "-" if v is None else (str(int(v)) if math.isfinite(v) and v == int(v) else f"{v:g}")


def judge_params(
    positioning: str, params: dict[str, float | None], *, latency_ms: float | None = None
) -> list[Finding]:
    """The parameter findings for a mission's positioning (pure). A parameter PX4 does not have
    (None) is a refusal only where the positioning needs it."""
    out: list[Finding] = []
    ev, hgt, gps, delay = (params.get(n) for n in EKF2_PARAMS)
    if positioning == "mocap-vision":
        if ev is None:
            out.append(
                Finding(
                    "PX4 has no EKF2_EV_CTRL (no EKF2, or not read): cannot check that it fuses external vision",
                    parameter="EKF2_EV_CTRL",
                    wanted="11",
                )
            )
        else:
            missing = [
                name for bit, name in ((0, "horizontal position"), (1, "vertical position")) if not _bit(ev, bit)
            ]
            if missing:
                out.append(
                    Finding(
                        f"EKF2_EV_CTRL is {_int(ev)}: PX4 does not fuse external vision {' and '.join(missing)} "
                        f"(wanted 11: bits 0, 1 and 3, horizontal and vertical position and yaw)",
                        parameter="EKF2_EV_CTRL", value=ev, wanted="11",
                    )
                )  # fmt: skip
        if hgt is not None and int(hgt) != 3:
            out.append(
                Finding(
                    f"EKF2_HGT_REF is {_int(hgt)} ({HGT_REF_NAMES.get(int(hgt), '?')}): wanted 3 (vision) for a "
                    "mocap-vision mission (reboot PX4 after setting it)",
                    parameter="EKF2_HGT_REF", value=hgt, wanted="3",
                )
            )  # fmt: skip
        if _bit(gps, 0):
            out.append(
                Finding(
                    f"EKF2_GPS_CTRL is {_int(gps)}: PX4 fuses GNSS position beside the motion capture; wanted 0 "
                    "for a mocap-vision mission",
                    parameter="EKF2_GPS_CTRL", value=gps, wanted="0",
                )
            )  # fmt: skip
        if delay is not None and latency_ms is not None and abs(delay - latency_ms) > EV_DELAY_WARN_MS:
            out.append(
                Finding(
                    f"EKF2_EV_DELAY is {delay:g} ms but the bridge measures {latency_ms:.0f} ms from capture to PX4 "
                    f"(set it with `tiltx-mission mocap px4-params --ev-delay-ms {math.ceil(latency_ms)}`)",
                    refuse=False, parameter="EKF2_EV_DELAY", value=delay, wanted=f"{math.ceil(latency_ms)}",
                )
            )  # fmt: skip
    else:
        if gps is None:
            out.append(
                Finding(
                    "PX4 has no EKF2_GPS_CTRL (not read): cannot check that it fuses GNSS",
                    parameter="EKF2_GPS_CTRL",
                    wanted="7",
                )
            )
        elif not _bit(gps, 0):
            out.append(
                Finding(
                    f"EKF2_GPS_CTRL is {_int(gps)}: PX4 does not fuse GNSS position (wanted bit 0 set, e.g. 7) "
                    f"for a {positioning} mission",
                    parameter="EKF2_GPS_CTRL", value=gps, wanted="7",
                )
            )  # fmt: skip
    return out


def judge_estimate(
    positioning: str, flags: int | None, *, gps_fix: str | None = None, vision: tuple[str, str] | None = None
) -> list[Finding]:
    """The estimate's findings (pure): PX4's ESTIMATOR_STATUS ``flags`` (None: none received),
    the GPS fix type (MAVSDK's name), the bridge's (state, reason) when it runs."""
    out: list[Finding] = []
    if positioning == "mocap-vision":
        if vision is not None and vision[0] != "tracking":
            out.append(Finding(f"the motion capture does not track the vehicle ({vision[0]}: {vision[1]})"))
        if flags is None:
            out.append(Finding("PX4 sent no ESTIMATOR_STATUS: cannot check its position estimate"))
        elif not flags & POS_HORIZ_REL:
            out.append(
                Finding(
                    f"PX4's estimator has no horizontal position (ESTIMATOR_STATUS flags 0x{flags:x}): it does not fuse the vision"
                )
            )
    else:
        wanted = RTK_FIXES if positioning == "rtk" else GPS_3D_FIXES
        if gps_fix not in wanted:
            need = "an RTK fix" if positioning == "rtk" else "a 3D fix"
            out.append(Finding(f"GPS fix {gps_fix or 'unknown'}: a {positioning} mission needs {need}"))
        if flags is not None and not flags & POS_HORIZ_ABS:
            out.append(
                Finding(f"PX4's estimator has no absolute horizontal position (ESTIMATOR_STATUS flags 0x{flags:x})")
            )
    return out


class Estimator:
    """PX4's estimator as the vehicle sees it: EKF2's parameters (read on request) and the last
    ESTIMATOR_STATUS flags (MavlinkDirect, MAVSDK's thread: one store)."""

    def __init__(self, connection: Connection) -> None:
        self._param = connection.param
        self._flags: int | None = None
        self._flags_wall: float | None = None
        connection.subscribe_message("ESTIMATOR_STATUS", self._on_status)

    def _on_status(self, msg: Any) -> None:
        try:
            flags = int(json.loads(msg.fields_json)["flags"])
        except (ValueError, TypeError, KeyError, AttributeError):
            return
        self._flags, self._flags_wall = flags, time.monotonic()

    def flags(self, max_age_s: float = 3.0) -> int | None:
        """PX4's last ESTIMATOR_STATUS flags, None if none within ``max_age_s`` (wall)."""
        t = self._flags_wall
        if t is None or time.monotonic() - t > max_age_s:
            return None
        return self._flags

    async def read_params(self, names: Sequence[str] = EKF2_PARAMS, timeout_s: float = 2.0) -> dict[str, float | None]:
        """Each parameter's value (int or float, as PX4 has it), None when PX4 does not answer or
        has no such parameter."""
        out: dict[str, float | None] = {}
        for n in names:
            out[n] = None
            for get in (self._param.get_param_int, self._param.get_param_float):
                try:
                    out[n] = float(await asyncio.wait_for(get(n), timeout_s))
                    break
                except Exception:  # the wrong type, no such parameter, no answer: try the other / None
                    continue
        return out


__all__ = ["EKF2_PARAMS", "Estimator", "Finding", "judge_estimate", "judge_params"]
