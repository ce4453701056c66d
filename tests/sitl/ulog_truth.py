"""PX4's estimate against SIH's ground truth, from PX4's own ULog (issue #25): is what the pilot
sees (the estimate, which our guidance is computed from) off, or does the vehicle really move?

SIH logs its truth beside the estimate (``vehicle_local_position_groundtruth``,
``vehicle_attitude_groundtruth``). :func:`estimate_vs_truth` compares them while in the air:
the velocity and tilt errors of PX4's EKF, the position error (after the constant offset of the
two local frames' origins), and how far the true vehicle wandered from PX4's position setpoint
while the pilot held the sticks centred (the position lock: what the vehicle itself did).
Standalone: ``python tests/sitl/ulog_truth.py LOG.ulg``."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TOPICS = [
    "vehicle_local_position",
    "vehicle_local_position_groundtruth",
    "vehicle_attitude",
    "vehicle_attitude_groundtruth",
    "trajectory_setpoint",
    "manual_control_setpoint",
]


@dataclass(frozen=True)
class EstimateVsTruth:
    in_air_s: float
    vel_err_rms_m_s: float  # horizontal velocity, estimate - truth
    vel_err_max_m_s: float
    pos_err_rms_m: float  # horizontal position, estimate - truth, less the frames' offset
    pos_err_max_m: float
    tilt_err_max_deg: float
    yaw_err_max_deg: float
    lock_wander_max_m: float | None  # true position from PX4's position setpoint, sticks centred

    def __str__(self) -> str:
        lock = "n/a" if self.lock_wander_max_m is None else f"{self.lock_wander_max_m:.2f} m"
        return (
            f"PX4 estimate vs SIH truth over {self.in_air_s:.0f} s in the air: horizontal velocity error "
            f"rms {self.vel_err_rms_m_s:.2f} max {self.vel_err_max_m_s:.2f} m/s, position error rms "
            f"{self.pos_err_rms_m:.2f} max {self.pos_err_max_m:.2f} m, tilt error max {self.tilt_err_max_deg:.1f} deg, "
            f"yaw error max {self.yaw_err_max_deg:.1f} deg; the true vehicle from PX4's position lock (sticks "
            f"centred) at most {lock}"
        )


def _euler(d: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w, x, y, z = (d[f"q[{i}]"] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def estimate_vs_truth(ulg: str | Path) -> EstimateVsTruth:
    from pyulog import ULog

    u = ULog(str(ulg), TOPICS)
    d = {x.name: x.data for x in u.data_list}
    est, gt = d["vehicle_local_position"], d["vehicle_local_position_groundtruth"]
    tg = gt["timestamp"] / 1e6
    te = est["timestamp"] / 1e6
    air = gt["z"] < gt["z"][0] - 0.5  # truth: more than 0.5 m above the start
    if not air.any():
        raise ValueError(f"{ulg}: the vehicle never left the ground")
    tga = tg[air]

    def e(k: str) -> np.ndarray:
        return np.interp(tga, te, est[k])

    dvx, dvy = e("vx") - gt["vx"][air], e("vy") - gt["vy"][air]
    dv = np.hypot(dvx, dvy)
    dx, dy = e("x") - gt["x"][air], e("y") - gt["y"][air]
    dx, dy = dx - np.median(dx), dy - np.median(dy)
    dp = np.hypot(dx, dy)
    att, attg = d["vehicle_attitude"], d["vehicle_attitude_groundtruth"]
    ta, tag = att["timestamp"] / 1e6, attg["timestamp"] / 1e6
    sel = (ta >= tga[0]) & (ta <= tga[-1])
    r, p, y = _euler(att)
    rg, pg, yg = _euler(attg)

    def err(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        diff = a[sel] - np.interp(ta[sel], tag, np.unwrap(b))
        return np.degrees(np.abs((diff + math.pi) % (2 * math.pi) - math.pi))

    tilt = np.maximum(err(r, rg), err(p, pg))
    # the position lock: PX4's position setpoint (finite while the sticks are centred), the truth
    # put in the estimate's frame by the frames' offset
    sp = d["trajectory_setpoint"]
    ts = sp["timestamp"] / 1e6
    off_x = float(np.median(e("x") - gt["x"][air]))
    off_y = float(np.median(e("y") - gt["y"][air]))
    i = np.clip(np.searchsorted(ts, tga) - 1, 0, len(ts) - 1)
    spx, spy = sp["position[0]"][i], sp["position[1]"][i]
    locked = np.isfinite(spx) & np.isfinite(spy)
    wander = np.hypot(gt["x"][air] + off_x - spx, gt["y"][air] + off_y - spy)[locked]
    return EstimateVsTruth(
        in_air_s=float(tga[-1] - tga[0]),
        vel_err_rms_m_s=float(np.sqrt(np.mean(dv * dv))),
        vel_err_max_m_s=float(dv.max()),
        pos_err_rms_m=float(np.sqrt(np.mean(dp * dp))),
        pos_err_max_m=float(dp.max()),
        tilt_err_max_deg=float(tilt.max()),
        yaw_err_max_deg=float(err(y, yg).max()),
        lock_wander_max_m=float(wander.max()) if wander.size else None,
    )


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(f"{arg}: {estimate_vs_truth(arg)}")
