"""PX4's own log (ULog, read with pyulog, the PX4 project's reader) beside ours, for `log report --ulog`.

What is taken from the ULog (:func:`read_px4`): the estimator's position (``vehicle_local_position``
x, y, z), the position setpoint (``vehicle_local_position_setpoint``, else
``trajectory_setpoint``), the navigation state and failsafe flag (``vehicle_status``), the
failsafe flags that were ever raised (``failsafe_flags``), and the GPS receiver's UTC time
(``vehicle_gps_position``, else ``sensor_gps``: ``time_utc_usec``).

**Time alignment** (:func:`align`). ULog timestamps are microseconds since PX4 booted; our
records carry the wall clock (Unix) when written. Two methods:

1. ``gps_time``: PX4's GPS messages carry both their boot timestamp and the receiver's UTC time,
   so ``unix = boot + median(time_utc - timestamp)`` (the median over all fixes with a time; SIH
   and real receivers both fill it). This is used when the ULog has it.
2. ``altitude_xcorr``: otherwise (no GPS, or no fix with a time) the offset that maximises the
   normalised cross-correlation of the altitude — ours (−D of ``/vehicle/state``, which is PX4's
   own estimate as MAVLink delivered it) against PX4's ``vehicle_local_position`` −z — both
   resampled at 20 Hz, mean removed, searched over every lag with an FFT and refined to the
   sample. It needs the altitude to change (a takeoff or a landing); a flat trace is refused.

When both are possible the report gives both and their difference (``check_s``): on the SITL
wall-inspection run they agreed within a few tens of milliseconds, about MAVLink's telemetry
latency plus the 50 ms resampling grid.

**Frames.** Our NED is relative to home latched at arming; PX4's local NED to its EKF origin. The
offset between the two (:attr:`Px4Overlay.frame_offset_ned_m`, the median of ours − PX4's over
the aligned samples) is removed before PX4's traces are drawn in our frame, and reported.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tiltx_mission.errors import UserError

NAV_STATES: dict[int, str] = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    6: "POSITION_SLOW",
    8: "ALTITUDE_CRUISE",
    10: "ACRO",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
    22: "AUTO_VTOL_TAKEOFF",
}
"""PX4's ``vehicle_status.nav_state`` values (``NAVIGATION_STATE_*`` of PX4 main); AUTO_LOITER is
the Hold mode."""

TOPICS = (
    "vehicle_local_position",
    "vehicle_local_position_setpoint",
    "trajectory_setpoint",
    "vehicle_status",
    "failsafe_flags",
    "vehicle_gps_position",
    "sensor_gps",
)
RESAMPLE_HZ = 20.0
MIN_ALTITUDE_SPAN_M = 0.5
"""The altitude must change by at least this much for the cross-correlation to be meaningful."""


class UlogError(UserError):
    """A ULog that cannot be read or aligned (one line on the command line)."""


@dataclass
class Px4Log:
    """What the report takes from a ULog; times in seconds since PX4 booted."""

    path: str
    t_pos: np.ndarray
    pos: np.ndarray  # (n, 3) PX4 local NED, m
    t_sp: np.ndarray
    sp: np.ndarray  # (m, 3); NaN where PX4 does not control that axis
    setpoint_topic: str | None
    t_status: np.ndarray
    nav_state: np.ndarray  # int
    failsafe: np.ndarray  # bool
    flags: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """failsafe_flags fields that were ever true: name → (times, bool values)."""
    t_gps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    utc_gps_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass
class Alignment:
    method: str  # gps_time | altitude_xcorr
    offset_s: float  # unix time = PX4 boot time + offset_s
    detail: str
    xcorr_offset_s: float | None = None
    xcorr_peak: float | None = None
    gps_offset_s: float | None = None

    @property
    def check_s(self) -> float | None:
        """GPS-time offset − cross-correlation offset, when both exist."""
        if self.gps_offset_s is None or self.xcorr_offset_s is None:
            return None
        return self.gps_offset_s - self.xcorr_offset_s


def _field(d: Any, name: str) -> np.ndarray:
    return np.asarray(d.data[name], dtype=float)


def read_px4(path: str | os.PathLike[str]) -> Px4Log:
    """The ULog at ``path``; UlogError when it is missing, not a ULog or has no local position."""
    p = Path(path)
    if not p.is_file():
        raise UlogError(f"--ulog {p}: no such file")
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise UlogError(f"--ulog needs pyulog ({exc})") from None
    try:
        ulog = ULog(str(p), list(TOPICS))
    except Exception as exc:  # pyulog raises plain exceptions on garbage
        raise UlogError(f"--ulog {p}: not a readable ULog file ({type(exc).__name__}: {exc})") from None
    data: dict[str, Any] = {}
    for d in ulog.data_list:
        if d.multi_id == 0 or d.name not in data:
            data[d.name] = d
    lp = data.get("vehicle_local_position")
    if lp is None or len(lp.data["timestamp"]) == 0:
        raise UlogError(f"--ulog {p}: no vehicle_local_position in the log (is it PX4's ULog of a flight?)")
    t_pos = _field(lp, "timestamp") / 1e6
    pos = np.column_stack([_field(lp, "x"), _field(lp, "y"), _field(lp, "z")])
    sp_topic = None
    t_sp, sp = np.zeros(0), np.zeros((0, 3))
    lps = data.get("vehicle_local_position_setpoint")
    ts = data.get("trajectory_setpoint")
    if lps is not None and len(lps.data["timestamp"]):
        sp_topic = "vehicle_local_position_setpoint"
        t_sp = _field(lps, "timestamp") / 1e6
        sp = np.column_stack([_field(lps, "x"), _field(lps, "y"), _field(lps, "z")])
    elif ts is not None and len(ts.data["timestamp"]):
        sp_topic = "trajectory_setpoint"
        t_sp = _field(ts, "timestamp") / 1e6
        sp = np.column_stack([_field(ts, f"position[{i}]") for i in range(3)])
    st = data.get("vehicle_status")
    if st is not None:
        t_status = _field(st, "timestamp") / 1e6
        nav = np.asarray(st.data["nav_state"], dtype=int)
        fs = np.asarray(st.data["failsafe"], dtype=bool) if "failsafe" in st.data else np.zeros(len(nav), bool)
    else:
        t_status, nav, fs = np.zeros(0), np.zeros(0, int), np.zeros(0, bool)
    flags: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    ff = data.get("failsafe_flags")
    if ff is not None:
        t_ff = _field(ff, "timestamp") / 1e6
        for name, values in ff.data.items():
            if name == "timestamp" or name.startswith("mode_req_"):
                continue
            v = np.asarray(values)
            if v.dtype.kind in "bui" and v.size and v.max() == 1 and v.min() == 0 and np.any(v):
                flags[name] = (t_ff, v.astype(bool))
    t_gps, utc = np.zeros(0), np.zeros(0)
    gps = data.get("vehicle_gps_position") or data.get("sensor_gps")
    if gps is not None and "time_utc_usec" in gps.data:
        utc_us = np.asarray(gps.data["time_utc_usec"], dtype=float)
        ok = utc_us > 0
        t_gps = _field(gps, "timestamp")[ok] / 1e6
        utc = utc_us[ok] / 1e6
    return Px4Log(str(p), t_pos, pos, t_sp, sp, sp_topic, t_status, nav, fs, flags, t_gps, utc)


def _resample(t: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.interp(grid, t, y)


def xcorr_offset(
    t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray, hz: float = RESAMPLE_HZ
) -> tuple[float, float]:
    """The shift ``s`` with ``a(t) ≈ b(t - s)`` (times of ``b`` plus ``s`` are times of ``a``),
    by normalised cross-correlation of the two series resampled at ``hz``; and its peak (-1..1).

    Searched over every lag where the traces overlap by at least half of the shorter one."""
    t_a, a, t_b, b = (np.asarray(x, dtype=float) for x in (t_a, a, t_b, b))
    if len(t_a) < 4 or len(t_b) < 4:
        raise UlogError("cannot align the logs: too few altitude samples")
    dt = 1.0 / hz
    ga = np.arange(t_a[0], t_a[-1], dt)
    gb = np.arange(t_b[0], t_b[-1], dt)
    ya = _resample(t_a, a, ga)
    yb = _resample(t_b, b, gb)
    if np.ptp(ya) < MIN_ALTITUDE_SPAN_M or np.ptp(yb) < MIN_ALTITUDE_SPAN_M:
        raise UlogError(
            f"cannot align the logs by altitude: it changes by less than {MIN_ALTITUDE_SPAN_M} m "
            "(no takeoff or landing in one of them) and the ULog has no GPS time"
        )
    ya = ya - ya.mean()
    yb = yb - yb.mean()
    n = len(ya) + len(yb) - 1
    nfft = 1 << (n - 1).bit_length()
    corr = np.fft.irfft(np.fft.rfft(ya, nfft) * np.conj(np.fft.rfft(yb, nfft)), nfft)
    # corr[k] = sum_i ya[i + k] yb[i] for lag k (negative lags wrap to the end)
    lags = np.concatenate([np.arange(0, len(ya)), np.arange(-(len(yb) - 1), 0)])
    vals = np.concatenate([corr[: len(ya)], corr[nfft - (len(yb) - 1) :]])
    # normalise by the overlapping energy, so a short overlap cannot win by chance
    ca = np.concatenate([[0.0], np.cumsum(ya**2)])
    cb = np.concatenate([[0.0], np.cumsum(yb**2)])
    i0 = np.maximum(lags, 0)
    j0 = np.maximum(-lags, 0)
    m = np.minimum(len(ya) - i0, len(yb) - j0)
    ea = ca[i0 + m] - ca[i0]
    eb = cb[j0 + m] - cb[j0]
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = vals / np.sqrt(ea * eb)
    norm[(m < min(len(ya), len(yb)) // 2) | ~np.isfinite(norm)] = -np.inf
    k = int(np.argmax(norm))
    lag = int(lags[k])
    # ya[i + lag] ~ yb[i]: time ga[0] + (i + lag) dt matches gb[0] + i dt
    shift = ga[0] + lag * dt - gb[0]
    return float(shift), float(norm[k])


def align(px4: Px4Log, our_wall_s: np.ndarray, our_down_m: np.ndarray) -> Alignment:
    """PX4 boot time → Unix time: GPS time when the ULog has it, else the altitude
    cross-correlation (module docstring); both are computed when they can be."""
    xc_off = xc_peak = None
    xc_error = None
    ok = np.isfinite(our_down_m)
    try:
        xc_off, xc_peak = xcorr_offset(our_wall_s[ok], -our_down_m[ok], px4.t_pos, -px4.pos[:, 2])
    except UlogError as exc:
        xc_error = str(exc)
    gps_off = None
    if len(px4.t_gps):
        gps_off = float(np.median(px4.utc_gps_s - px4.t_gps))
        detail = f"GPS time: unix = PX4 boot time + {gps_off:.3f} s (median over {len(px4.t_gps)} fixes)"
        if xc_off is not None:
            detail += (
                f"; altitude cross-correlation gives {xc_off:.3f} s (peak {xc_peak:.3f}), "
                f"{(gps_off - xc_off) * 1000:+.0f} ms from it"
            )
        return Alignment("gps_time", gps_off, detail, xc_off, xc_peak, gps_off)
    if xc_off is None:
        raise UlogError(xc_error or "cannot align the logs")
    detail = f"altitude cross-correlation: unix = PX4 boot time + {xc_off:.3f} s (peak {xc_peak:.3f}; no GPS time)"
    return Alignment("altitude_xcorr", xc_off, detail, xc_off, xc_peak, None)


@dataclass
class Px4Overlay:
    """PX4's view on our time axis (supervisor ``t_s``) and in our NED frame."""

    alignment: Alignment
    frame_offset_ned_m: np.ndarray
    t_pos: np.ndarray
    pos: np.ndarray
    t_sp: np.ndarray
    sp: np.ndarray
    setpoint_topic: str | None
    t_status: np.ndarray
    nav_state: np.ndarray
    failsafe: np.ndarray
    flags: dict[str, tuple[np.ndarray, np.ndarray]]

    def nav_changes(self) -> list[tuple[float, str]]:
        """(t_s, state name) at each change of PX4's navigation state."""
        out: list[tuple[float, str]] = []
        last = None
        for t, s in zip(self.t_status, self.nav_state, strict=True):
            if s != last:
                out.append((float(t), NAV_STATES.get(int(s), f"nav_state {int(s)}")))
                last = s
        return out

    def failsafe_changes(self) -> list[tuple[float, str, bool]]:
        """(t_s, flag, raised) at each change of ``vehicle_status.failsafe`` and of the
        failsafe flags that were ever raised."""
        out: list[tuple[float, str, bool]] = []
        series = {"vehicle_status.failsafe": (self.t_status, self.failsafe)}
        series.update({f"failsafe_flags.{k}": v for k, v in self.flags.items()})
        for name, (t, v) in series.items():
            last = False
            for ti, vi in zip(t, v, strict=True):
                if bool(vi) != last:
                    out.append((float(ti), name, bool(vi)))
                    last = bool(vi)
        return sorted(out)


def overlay(
    px4: Px4Log,
    our_wall_s: np.ndarray,
    our_t_s: np.ndarray,
    our_pos: np.ndarray,
) -> Px4Overlay:
    """PX4's traces mapped onto our time axis and frame: align the clocks (:func:`align`), map
    Unix time to the supervisor's ``t_s`` by the straight line fitted to our vehicle records
    (``t_s`` runs at the mission clock's rate), and shift PX4's NED by the median offset."""
    if len(our_wall_s) < 2:
        raise UlogError("cannot align the logs: our log has fewer than two vehicle states")
    al = align(px4, our_wall_s, our_pos[:, 2])
    rate, t0 = np.polyfit(our_wall_s - our_wall_s[0], our_t_s, 1)

    def to_t(boot_s: np.ndarray) -> np.ndarray:
        return np.asarray(rate * (boot_s + al.offset_s - our_wall_s[0]) + t0, dtype=float)

    t_pos = to_t(px4.t_pos)
    inside = (t_pos >= our_t_s[0]) & (t_pos <= our_t_s[-1])
    offset = np.zeros(3)
    if np.any(inside):
        ours = np.column_stack([np.interp(t_pos[inside], our_t_s, our_pos[:, i]) for i in range(3)])
        ok = np.all(np.isfinite(ours), axis=1)
        if np.any(ok):
            offset = np.median(ours[ok] - px4.pos[inside][ok], axis=0)
    return Px4Overlay(
        alignment=al,
        frame_offset_ned_m=offset,
        t_pos=t_pos,
        pos=px4.pos + offset,
        t_sp=to_t(px4.t_sp),
        sp=px4.sp + offset,
        setpoint_topic=px4.setpoint_topic,
        t_status=to_t(px4.t_status),
        nav_state=px4.nav_state,
        failsafe=px4.failsafe,
        flags={k: (to_t(t), v) for k, (t, v) in px4.flags.items()},
    )
