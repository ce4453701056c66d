"""Quaternion helpers and Markley averaging: known cases and the sign ambiguity q ≡ −q."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.analysis import quaternion as qt

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def rz(deg: float) -> np.ndarray:
    return qt.from_axis_angle([0, 0, 1], math.radians(deg))


def test_markley_mean_of_two_rotations_about_one_axis_is_the_bisector() -> None:
    m = qt.markley_mean([rz(10), rz(30)])
    np.testing.assert_allclose(m, rz(20), atol=1e-12)


def test_markley_mean_weights() -> None:
    # weights 3:1 on rotations about one axis by 0° and 90°: the dominant eigenvector of
    # 3 e0 e0ᵀ + q qᵀ, q = (cos45°, 0, 0, sin45°), is at angle ψ with tan 2ψ = 2·(c s)/(3 + c² − s²)
    c = s = math.cos(math.radians(45))
    psi = 0.5 * math.atan2(2 * c * s, 3 + c * c - s * s)
    m = qt.markley_mean([rz(0), rz(90)], weights=[3, 1])
    np.testing.assert_allclose(m, [math.cos(psi), 0, 0, math.sin(psi)], atol=1e-12)


def test_markley_mean_ignores_signs_where_a_naive_mean_fails() -> None:
    rng = np.random.default_rng(4)
    centre = qt.normalize([0.3, -0.5, 0.6, 0.2])
    qs = []
    for _ in range(50):
        ax = rng.normal(size=3)
        q = qt.multiply(centre, qt.from_axis_angle(ax, math.radians(2.0)))
        qs.append(q)
        qs.append(qt.multiply(centre, qt.from_axis_angle(-ax, math.radians(2.0))))
    qs_arr = np.array(qs)
    flipped = qs_arr * np.where(np.arange(len(qs_arr)) % 2 == 0, 1.0, -1.0)[:, None]
    m1 = qt.markley_mean(qs_arr)
    m2 = qt.markley_mean(flipped)
    np.testing.assert_allclose(m1, qt.canonical(centre), atol=1e-12)
    np.testing.assert_allclose(m2, m1, atol=1e-12)
    # the naive component-wise mean of the flipped set is nowhere near (this is what the sign
    # ambiguity breaks), so the test above is not vacuous
    naive = flipped.mean(axis=0)
    assert np.linalg.norm(naive) < 0.2


def test_markley_mean_of_one_quaternion_is_it_with_positive_w() -> None:
    q = qt.normalize([-0.5, 0.5, 0.5, -0.5])
    np.testing.assert_allclose(qt.markley_mean([q]), -q, atol=1e-12)


def test_markley_mean_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        qt.markley_mean(np.zeros((0, 4)))
    with pytest.raises(ValueError):
        qt.markley_mean([rz(0)], weights=[-1])


def test_angle_between_is_sign_blind_and_accurate_for_small_angles() -> None:
    a = rz(5)
    for deg in (1e-6, 0.01, 3.0, 90.0, 179.0):
        b = qt.multiply(a, qt.from_axis_angle([1, 2, 3], math.radians(deg)))
        assert qt.angle_between_rad(a, b) == pytest.approx(math.radians(deg), rel=1e-9)
        assert qt.angle_between_rad(a, -b) == pytest.approx(math.radians(deg), rel=1e-9)


def test_matrix_round_trip_and_hamilton_convention() -> None:
    # rotating x by +90° about z gives y (child→parent, Hamilton)
    np.testing.assert_allclose(qt.rotate(rz(90), [1, 0, 0]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(qt.to_matrix(qt.multiply(rz(30), rz(60))), qt.to_matrix(rz(90)), atol=1e-15)
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = qt.canonical(rng.normal(size=4))
        np.testing.assert_allclose(qt.from_matrix(qt.to_matrix(q)), q, atol=1e-12)


def test_relative_pose_inverts_compose() -> None:
    p_wa, q_wa = np.array([1.0, 2.0, 3.0]), qt.normalize([0.9, 0.1, -0.3, 0.2])
    p_ab, q_ab = np.array([0.1, -0.2, 0.05]), qt.normalize([0.7, 0.2, 0.1, -0.6])
    p_wb, q_wb = qt.compose(p_wa, q_wa, p_ab, q_ab)
    p, q = qt.relative_pose(p_wa, q_wa, p_wb, q_wb)
    np.testing.assert_allclose(p, p_ab, atol=1e-14)
    assert qt.angle_between_rad(q, q_ab) < 1e-7


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 12), spread_deg=st.floats(0.1, 40.0))
def test_markley_mean_is_sign_blind_and_rotation_equivariant(seed: int, n: int, spread_deg: float) -> None:
    rng = np.random.default_rng(seed)
    centre = qt.normalize(rng.normal(size=4))
    qs = np.array(
        [
            qt.multiply(centre, qt.from_axis_angle(rng.normal(size=3), math.radians(spread_deg) * rng.random()))
            for _ in range(n)
        ]
    )
    m = qt.markley_mean(qs)
    signs = rng.choice([-1.0, 1.0], size=n)
    assert qt.angle_between_rad(qt.markley_mean(qs * signs[:, None]), m) < 1e-6
    # rotating every input by r rotates the mean by r
    r = qt.normalize(rng.normal(size=4))
    assert qt.angle_between_rad(qt.markley_mean(qt.multiply(r, qs)), qt.multiply(r, m)) < 1e-6
    # and the mean is within the spread of the inputs
    assert float(np.max(qt.angle_between_rad(m, qs))) <= 2 * math.radians(spread_deg) + 1e-9
