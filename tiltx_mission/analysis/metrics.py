"""The paper's bench-top metrics (section "Experiments", eq pos_error, pos_mean, pos_std).

For a group k (a slice, or one sample point, under one condition) with N_k measured samples
``p_{k,i}`` and a reference ``p̄_k`` (the model's tip position for Exp 1; the propellers-off mean
position of the same point for the downwash cases):

* eq pos_error: ``e_{k,i} = ‖p_{k,i} − p̄_k‖`` (Euclidean, metres here);
* eq pos_mean: ``μ_k = (1/N_k) Σ e_{k,i}``;
* eq pos_std: ``σ_k = sqrt((1/N_k) Σ (e_{k,i} − μ_k)²)`` — the population standard deviation (1/N,
  not 1/(N−1)), as the paper writes it.

Orientation: ``θ_{k,i}`` is the rotation angle between the measured quaternion and the reference
one (:func:`~tiltx_mission.analysis.quaternion.angle_between_rad`), with the same mean and
population standard deviation. Mean orientations (the propellers-off reference) are Markley
averages (:func:`~tiltx_mission.analysis.quaternion.markley_mean`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tiltx_mission.analysis.quaternion import angle_between_rad


def position_errors_m(measured_m: ArrayLike, reference_m: ArrayLike) -> NDArray[np.float64]:
    """eq pos_error: Euclidean distance of each measured position (N, 3) to the reference
    ((3,) for one reference, or (N, 3) for one per sample)."""
    p = np.atleast_2d(np.asarray(measured_m, dtype=float))
    ref = np.asarray(reference_m, dtype=float)
    if p.shape[-1] != 3 or ref.shape[-1] != 3:
        raise ValueError("positions must have 3 components")
    return np.asarray(np.linalg.norm(p - ref, axis=-1), dtype=float)


def orientation_errors_rad(measured_q: ArrayLike, reference_q: ArrayLike) -> NDArray[np.float64]:
    """Rotation angle of each measured quaternion (N, 4) relative to the reference ((4,) or (N, 4))."""
    return np.atleast_1d(angle_between_rad(reference_q, measured_q))


@dataclass(frozen=True)
class Stats:
    n: int
    mean: float
    std: float
    """population standard deviation (eq pos_std, 1/N)"""


def mean_std(errors: ArrayLike) -> Stats:
    """eq pos_mean and eq pos_std (population, 1/N). An empty input gives NaNs and n = 0."""
    e = np.asarray(errors, dtype=float).ravel()
    if e.size == 0:
        return Stats(0, float("nan"), float("nan"))
    mu = float(e.mean())
    return Stats(int(e.size), mu, float(np.sqrt(np.mean((e - mu) ** 2))))
