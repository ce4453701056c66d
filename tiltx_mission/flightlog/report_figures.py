"""The flight review's figures: :func:`make_figures` draws one matplotlib figure (Agg) per name
of :data:`FIGURES` from the series, with PX4's own view added when a ULog is given; the styles
and colours they share. Step 3 of the pipeline in :mod:`tiltx_mission.flightlog.report`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.flightlog.report_data import FlightData
from tiltx_mission.flightlog.report_series import (
    ARM_AXES,
    altitude_series,
    arm_series,
    battery_series,
    hold_distance_series,
    servo_series,
    timeline_items,
    tip_series,
    track_series,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from tiltx_mission.flightlog.ulog import Px4Overlay

FIGURES = ("track", "altitude", "hold_distance", "arm", "tip", "servos", "battery", "timeline")
"""The figures, in page order (PNG files ``01-track.png`` ... ``08-timeline.png``)."""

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
