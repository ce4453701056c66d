"""Mocap poses relative to {U}, and the constant time offset between a Motive take and a flight log.

Model: ``t_log = t_mocap + offset_s`` (one offset for the whole take; Motive's and the companion's
clocks drift by far less than a sample over a bench session).

Estimate (:func:`estimate_offset_s`): both sides give a track of the tip in {U} — from mocap,
``p_UE(t)`` (:func:`relative_track`); from the log, the measured tip of ``/manipulator/state`` or,
without it, the model tip of each ``/bench/samples`` hold (:func:`log_tip_track`). Each track is
resampled on a uniform grid (``dt_s``), its mean removed, and the offset is the lag that maximises
the normalised cross-correlation (Pearson's r over the overlap at each lag, pooled over x, y, z,
computed with FFTs), refined
to below a grid step by a parabola through the peak. It needs motion: a take in which the tip
never moves has no offset to find (:class:`AlignmentError`). If the offset is known (e.g. Motive
and the companion share a clock, or a sync event was logged), pass it instead of estimating.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.errors import UserError
from tiltx_mission.messages import BenchSample, ManipulatorState, MocapPose


class AlignmentError(UserError):
    """The offset cannot be estimated from these data."""


def relative_track(
    poses: Sequence[MocapPose], parent: str = "U", child: str = "E", *, max_dt_s: float = 0.005
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s (N,), p (N,3), q (N,4))``: the child frame's pose in the parent frame at each child
    pose that has a parent pose within ``max_dt_s`` (the nearest one). Invalid poses are dropped."""
    par = sorted((p for p in poses if p.frame == parent and p.tracking_valid), key=lambda p: p.t_s)
    chi = sorted((p for p in poses if p.frame == child and p.tracking_valid), key=lambda p: p.t_s)
    if not par or not chi:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
    tp = np.array([p.t_s for p in par])
    tc = np.array([p.t_s for p in chi])
    idx = np.clip(np.searchsorted(tp, tc), 1, len(tp) - 1) if len(tp) > 1 else np.zeros(len(tc), dtype=int)
    if len(tp) > 1:
        left = idx - 1
        choose_left = np.abs(tc - tp[left]) <= np.abs(tp[idx] - tc)
        idx = np.where(choose_left, left, idx)
    ok = np.abs(tp[idx] - tc) <= max_dt_s
    if not np.any(ok):
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
    pp = np.array([par[i].position_m for i in idx[ok]])
    pq = np.array([par[i].q for i in idx[ok]])
    cc = [c for c, k in zip(chi, ok, strict=True) if k]
    cp = np.array([c.position_m for c in cc])
    cq = np.array([c.q for c in cc])
    p, q = qt.relative_pose(pp, pq, cp, cq)
    return tc[ok], p, q


def log_tip_track(states: Sequence[ManipulatorState], samples: Sequence[BenchSample]) -> tuple[np.ndarray, np.ndarray]:
    """The tip in {U} over time from the log: measured (``tip_position_u_m``) where the states have
    it, else the model tip held over each sample's ``[t_start_s, t_end_s]``."""
    st = [(s.t_s, s.tip_position_u_m) for s in states if s.tip_position_u_m is not None]
    if len(st) >= 2:
        return np.array([t for t, _ in st]), np.array([p for _, p in st], dtype=float)
    t: list[float] = []
    p: list[tuple[float, float, float]] = []
    for s in sorted(samples, key=lambda s: s.t_start_s):
        t += [s.t_start_s, s.t_end_s]
        p += [s.model_tip_position_u_m, s.model_tip_position_u_m]
    return np.array(t), np.array(p, dtype=float).reshape(-1, 3)


def _resample(t: np.ndarray, x: np.ndarray, dt: float) -> tuple[float, np.ndarray]:
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    out = np.column_stack([np.interp(grid, t, x[:, k]) for k in range(x.shape[1])])
    return float(grid[0]), out - out.mean(axis=0)


def _xcorr_full(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``c[k + len(b) - 1] = Σ_n a[n + k] · b[n]`` for k in −(len(b)−1) … len(a)−1 (1-D, via FFT)."""
    n = len(a) + len(b) - 1
    size = 1 << (n - 1).bit_length()
    fa = np.fft.rfft(a, size)
    fb = np.fft.rfft(b[::-1], size)
    return np.fft.irfft(fa * fb, size)[:n]


def estimate_offset_s(
    mocap_t_s: np.ndarray,
    mocap_p: np.ndarray,
    log_t_s: np.ndarray,
    log_p: np.ndarray,
    *,
    dt_s: float = 0.02,
    min_overlap: float = 0.5,
) -> float:
    """Offset ``o`` with ``t_log = t_mocap + o`` maximising the correlation of the two tip tracks."""
    if len(mocap_t_s) < 2 or len(log_t_s) < 2:
        raise AlignmentError("cannot align mocap to the log: one of the tip tracks has fewer than two points")
    order_m, order_l = np.argsort(mocap_t_s), np.argsort(log_t_s)
    m0, m = _resample(np.asarray(mocap_t_s)[order_m], np.asarray(mocap_p, dtype=float)[order_m], dt_s)
    r0, r = _resample(np.asarray(log_t_s)[order_l], np.asarray(log_p, dtype=float)[order_l], dt_s)
    if not (np.any(np.std(m, axis=0) > 1e-6) and np.any(np.std(r, axis=0) > 1e-6)):
        raise AlignmentError(
            "cannot align mocap to the log: the tip does not move in one of them; give --mocap-offset-s"
        )
    # normalised cross-correlation (Pearson over the overlap of each lag), pooled over x, y, z
    one_r, one_m = np.ones(len(r)), np.ones(len(m))
    n = np.rint(_xcorr_full(one_r, one_m))
    num = np.zeros(len(n))
    var_r = np.zeros(len(n))
    var_m = np.zeros(len(n))
    nn = np.maximum(n, 1.0)
    for k in range(3):
        sr, sm = _xcorr_full(r[:, k], one_m), _xcorr_full(one_r, m[:, k])
        num += _xcorr_full(r[:, k], m[:, k]) - sr * sm / nn
        var_r += _xcorr_full(r[:, k] ** 2, one_m) - sr**2 / nn
        var_m += _xcorr_full(one_r, m[:, k] ** 2) - sm**2 / nn
    need = max(2, int(min_overlap * min(len(r), len(m))))
    den = np.sqrt(np.clip(var_r, 0.0, None) * np.clip(var_m, 0.0, None))
    valid = (n >= need) & (den > 1e-12 * max(1.0, float(den.max())))
    score = np.where(valid, num / np.where(valid, den, 1.0), -np.inf)
    i = int(np.argmax(score))
    frac = 0.0
    if 0 < i < len(score) - 1 and np.isfinite(score[i - 1]) and np.isfinite(score[i + 1]):
        y0, y1, y2 = score[i - 1], score[i], score[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            frac = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    lag = (i - (len(m) - 1)) + frac
    return float(r0 - m0 + lag * dt_s)


def shift(poses: Sequence[MocapPose], offset_s: float) -> list[MocapPose]:
    """The poses with ``t_s + offset_s``."""
    return [p.model_copy(update={"t_s": p.t_s + offset_s}) for p in poses]
