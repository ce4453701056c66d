"""The bench-top analysis: measured tip poses per held sample point, their references, the paper's
metrics per slice and per point (see :mod:`tiltx_mission.analysis.metrics` for the equations).

Measured poses, all in {U} (x forward, y left, z up, as the kinematics and the mocap import use):

* with motion capture: the pose of mocap {E} relative to mocap {U}, ``T_UE = T_MU⁻¹ · T_ME``, at
  every mocap frame inside a sample's hold window;
* without: ``tip_position_u_m`` (and ``tip_q_u`` if present) of every ``/manipulator/state``
  message inside the window (the forward kinematics of the measured servo angles — on a simulator
  log that is the simulated arm).

A hold window is ``[t_start_s + settle_s, t_end_s]`` of a ``BenchSample``; every measurement in it
is one sample ``i`` of the paper's equations.

References:

* ``condition == "propellers_off"`` (Exp 1): the model's pose of the sample
  (``model_tip_position_u_m``, ``model_tip_q_u``);
* any other condition (Exp 2–4, propellers on): the propellers-off mean of the *same point* —
  same ``slice``, ``point_id``, ``tilt_deg`` and ``extension_mm`` — over all its propellers-off
  measurements (all repeats): the arithmetic mean position and the Markley mean orientation.
  A point without a propellers-off baseline is reported and left out.

Groups: a *slice* row is (experiment, condition, tilt_deg, extension_mm, throttle, slice) over all
its points and repeats; a *point* row adds point_id.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.analysis.logio import LogData
from tiltx_mission.analysis.metrics import Stats, mean_std, orientation_errors_rad, position_errors_m
from tiltx_mission.messages import BenchSample

BASELINE = "propellers_off"


@dataclass
class Measured:
    """The measurements of one held sample point."""

    sample: BenchSample
    t_s: np.ndarray
    p_u_m: np.ndarray
    q_u: np.ndarray | None


def point_sort_key(point_id: str) -> tuple[int, str]:
    m = re.search(r"(\d+)", point_id)
    return (int(m.group(1)) if m else 1 << 30, point_id)


def measurements_from_track(
    samples: Sequence[BenchSample], t_s: np.ndarray, p_u_m: np.ndarray, q_u: np.ndarray | None, *, settle_s: float = 0.0
) -> list[Measured]:
    """Cut a tip track (in {U}) into the hold windows of ``samples``."""
    out = []
    t = np.asarray(t_s, dtype=float)
    for s in samples:
        sel = (t >= s.t_start_s + settle_s) & (t <= s.t_end_s)
        out.append(Measured(s, t[sel], np.asarray(p_u_m)[sel], None if q_u is None else np.asarray(q_u)[sel]))
    return out


def state_track(log: LogData) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The measured tip of ``/manipulator/state``: times, positions, and quaternions if every state
    with a position also has one."""
    st = [s for s in log.states if s.tip_position_u_m is not None]
    t = np.array([s.t_s for s in st], dtype=float)
    p = np.array([s.tip_position_u_m for s in st], dtype=float).reshape(-1, 3)
    q = None
    if st and all(s.tip_q_u is not None for s in st):
        q = np.array([s.tip_q_u for s in st], dtype=float)
    return t, p, q


GroupKey = tuple[str, str, float, float, float, int]
"""(experiment, condition, tilt_deg, extension_mm, throttle, slice)"""


def group_key(s: BenchSample) -> GroupKey:
    return (s.experiment, s.condition, float(s.tilt_deg), float(s.extension_mm), float(s.throttle), int(s.slice))


def _baseline_key(s: BenchSample) -> tuple[int, str, float, float]:
    return (int(s.slice), s.point_id, float(s.tilt_deg), float(s.extension_mm))


@dataclass
class GroupResult:
    key: GroupKey
    point_id: str | None
    reference: str  # "model" or "propellers_off_mean"
    position: Stats
    orientation_rad: Stats
    n_points: int
    n_holds: int
    measured_mean_u_m: tuple[float, float, float] | None = None
    measured_std_u_m: tuple[float, float, float] | None = None
    reference_u_m: tuple[float, float, float] | None = None

    @property
    def experiment(self) -> str:
        return self.key[0]

    @property
    def condition(self) -> str:
        return self.key[1]

    @property
    def tilt_deg(self) -> float:
        return self.key[2]

    @property
    def extension_mm(self) -> float:
        return self.key[3]

    @property
    def throttle(self) -> float:
        return self.key[4]

    @property
    def slice(self) -> int:
        return self.key[5]


@dataclass
class Results:
    slices: list[GroupResult] = field(default_factory=list)
    points: list[GroupResult] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    source: str = ""
    per_sample_position_errors_m: dict[tuple[GroupKey, str], np.ndarray] = field(default_factory=dict)


def _as3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def analyze(measured: Sequence[Measured], *, source: str = "") -> Results:
    """The paper's metrics for every slice and point of ``measured``."""
    res = Results(source=source)
    baseline_p: dict[tuple[int, str, float, float], list[np.ndarray]] = defaultdict(list)
    baseline_q: dict[tuple[int, str, float, float], list[np.ndarray]] = defaultdict(list)
    for m in measured:
        if m.sample.condition == BASELINE and len(m.t_s):
            baseline_p[_baseline_key(m.sample)].append(m.p_u_m)
            if m.q_u is not None:
                baseline_q[_baseline_key(m.sample)].append(m.q_u)
    base_mean_p = {k: np.concatenate(v).mean(axis=0) for k, v in baseline_p.items()}
    base_mean_q = {k: qt.markley_mean(np.concatenate(v)) for k, v in baseline_q.items() if v}

    # per point: errors, orientation errors, positions
    per_point: dict[tuple[GroupKey, str], dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    holds: dict[tuple[GroupKey, str], int] = defaultdict(int)
    ref_pos: dict[tuple[GroupKey, str], np.ndarray] = {}
    missing: set[tuple[GroupKey, str]] = set()
    empty: list[str] = []
    for m in measured:
        s = m.sample
        key = (group_key(s), s.point_id)
        if len(m.t_s) == 0:
            empty.append(f"{s.experiment}/{s.condition} slice {s.slice} {s.point_id} repeat {s.repeat}")
            continue
        if s.condition == BASELINE:
            rp = np.asarray(s.model_tip_position_u_m, dtype=float)
            rq: np.ndarray | None = np.asarray(s.model_tip_q_u, dtype=float)
        else:
            bk = _baseline_key(s)
            if bk not in base_mean_p:
                missing.add(key)
                continue
            rp = base_mean_p[bk]
            rq = base_mean_q.get(bk)
        d = per_point[key]
        d["e"].append(position_errors_m(m.p_u_m, rp))
        d["p"].append(m.p_u_m)
        if m.q_u is not None and rq is not None:
            d["o"].append(orientation_errors_rad(m.q_u, rq))
        holds[key] += 1
        ref_pos.setdefault(key, rp)
    for key in sorted(missing):
        res.notes.append(
            f"no propellers-off baseline for {key[0][0]}/{key[0][1]} tilt {key[0][2]:g}° extension "
            f"{key[0][3]:g} mm slice {key[0][5]} {key[1]}: left out"
        )
    if empty:
        res.notes.append(f"{len(empty)} hold(s) without measurements, e.g. {empty[0]}")

    slice_acc: dict[GroupKey, dict[str, list[np.ndarray]]] = defaultdict(lambda: defaultdict(list))
    slice_points: dict[GroupKey, set[str]] = defaultdict(set)
    slice_holds: dict[GroupKey, int] = defaultdict(int)
    for (gk, pid), d in sorted(per_point.items(), key=lambda kv: (kv[0][0], point_sort_key(kv[0][1]))):
        e = np.concatenate(d["e"])
        o = np.concatenate(d["o"]) if d["o"] else np.zeros(0)
        p = np.concatenate(d["p"])
        res.per_sample_position_errors_m[(gk, pid)] = e
        reference = "model" if gk[1] == BASELINE else "propellers_off_mean"
        res.points.append(
            GroupResult(
                gk,
                pid,
                reference,
                mean_std(e),
                mean_std(o),
                1,
                holds[(gk, pid)],
                measured_mean_u_m=_as3(p.mean(axis=0)),
                measured_std_u_m=_as3(p.std(axis=0)),
                reference_u_m=_as3(ref_pos[(gk, pid)]),
            )
        )
        slice_acc[gk]["e"].append(e)
        if len(o):
            slice_acc[gk]["o"].append(o)
        slice_points[gk].add(pid)
        slice_holds[gk] += holds[(gk, pid)]
    for gk in sorted(slice_acc):
        d = slice_acc[gk]
        res.slices.append(
            GroupResult(
                gk,
                None,
                "model" if gk[1] == BASELINE else "propellers_off_mean",
                mean_std(np.concatenate(d["e"])),
                mean_std(np.concatenate(d["o"]) if d["o"] else np.zeros(0)),
                len(slice_points[gk]),
                slice_holds[gk],
            )
        )
    return res


def _fmt(x: float, scale: float, digits: int) -> str:
    return "" if math.isnan(x) else f"{x * scale:.{digits}f}"


TABLE_COLUMNS = [
    "experiment",
    "condition",
    "tilt_deg",
    "extension_mm",
    "throttle",
    "slice",
    "point_id",
    "reference",
    "n_samples",
    "n_points",
    "n_holds",
    "pos_err_mean_mm",
    "pos_err_std_mm",
    "ori_err_mean_deg",
    "ori_err_std_deg",
]


def table_rows(groups: Sequence[GroupResult]) -> list[dict[str, str]]:
    rows = []
    for g in groups:
        rows.append(
            {
                "experiment": g.experiment,
                "condition": g.condition,
                "tilt_deg": f"{g.tilt_deg:g}",
                "extension_mm": f"{g.extension_mm:g}",
                "throttle": f"{g.throttle:g}",
                "slice": str(g.slice),
                "point_id": g.point_id or "",
                "reference": g.reference,
                "n_samples": str(g.position.n),
                "n_points": str(g.n_points),
                "n_holds": str(g.n_holds),
                "pos_err_mean_mm": _fmt(g.position.mean, 1e3, 3),
                "pos_err_std_mm": _fmt(g.position.std, 1e3, 3),
                "ori_err_mean_deg": _fmt(g.orientation_rad.mean, 180 / math.pi, 3),
                "ori_err_std_deg": _fmt(g.orientation_rad.std, 180 / math.pi, 3),
            }
        )
    return rows


def format_table(groups: Sequence[GroupResult]) -> str:
    """A fixed-width text table of the slice (or point) rows, for the terminal."""
    cols = [c for c in TABLE_COLUMNS if c not in ("n_points",)]
    if all(g.point_id is None for g in groups):
        cols.remove("point_id")
    rows = table_rows(groups)
    widths = {c: max(len(c), *(len(r[c]) for r in rows)) if rows else len(c) for c in cols}
    lines = ["  ".join(c.rjust(widths[c]) for c in cols)]
    lines += ["  ".join(r[c].rjust(widths[c]) for c in cols) for r in rows]
    return "\n".join(lines)
