"""Inverse kinematics: IK ∘ FK, the least-bending policy, fixed tilt/extension, unreachable targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.kinematics import ArmModel, IKSolution, Unreachable

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = ArmModel()
HALF_PI = math.pi / 2
TOL = 1e-8  # metres; the requirement is 1e-5 (0.01 mm)

tilts = st.floats(0.0, HALF_PI)
exts = st.floats(0.0, 0.075)
kappas = st.floats(0.0, 7.5)
phis = st.floats(-math.pi, math.pi)


def _random_configs(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(0, HALF_PI, n),
        rng.uniform(0, 0.075, n),
        rng.uniform(0, 7.5, n),
        rng.uniform(-math.pi, math.pi, n),
    )


@settings(max_examples=150, deadline=None)
@given(tilts, exts, kappas, phis)
def test_ik_of_fk_free_is_least_bending(a: float, b: float, k: float, p: float) -> None:
    target = M.tip_position_u(a, b, k, p)
    sol = M.ik(target)
    assert sol.error_m < TOL and bool(sol.reachable)
    np.testing.assert_allclose(M.tip_position_u(*sol.config()), target, atol=TOL)
    assert M.limit_violations(*sol.config()) == []
    # the generating configuration reaches with κ, so the least-bending one needs no more
    assert sol.kappa_per_m <= k + 1e-9


@settings(max_examples=100, deadline=None)
@given(tilts, exts, kappas, phis)
def test_ik_with_tilt_and_extension_fixed_recovers_the_bend(a: float, b: float, k: float, p: float) -> None:
    target = M.tip_position_u(a, b, k, p)
    sol = M.ik(target, tilt_rad=a, extension_m=b)
    assert sol.error_m < TOL
    assert sol.tilt_rad == a and sol.extension_m == b
    assert sol.kappa_per_m == pytest.approx(k, abs=1e-7)
    if k > 1e-3:
        assert abs((float(sol.phi_rad) - p + math.pi) % (2 * math.pi) - math.pi) < 1e-6


@settings(max_examples=80, deadline=None)
@given(tilts, exts, kappas, phis)
def test_ik_with_one_variable_fixed(a: float, b: float, k: float, p: float) -> None:
    target = M.tip_position_u(a, b, k, p)
    s1 = M.ik(target, tilt_rad=a)
    assert s1.error_m < TOL and s1.tilt_rad == a
    s2 = M.ik(target, extension_m=b)
    assert s2.error_m < TOL and s2.extension_m == b
    for s in (s1, s2):
        assert M.limit_violations(*s.config()) == []


def test_batched_ik_matches_and_keeps_shape() -> None:
    cfg = _random_configs(3000, seed=1)
    target = M.tip_position_u(*cfg).reshape(30, 100, 3)
    sol = M.ik(target)
    assert isinstance(sol, IKSolution)
    assert sol.tilt_rad.shape == (30, 100) and sol.tip_u.shape == (30, 100, 3)
    assert sol.error_m.max() < TOL and sol.reachable.all()
    np.testing.assert_allclose(sol.tip_u, target, atol=TOL)
    assert np.all(sol.kappa_per_m <= cfg[2].reshape(30, 100) + 1e-9)
    one = M.ik(target[3, 7])
    assert one.tilt_rad.shape == () and one.tip_u.shape == (3,)
    assert float(one.tilt_rad) == pytest.approx(float(sol.tilt_rad[3, 7]), abs=1e-9)
    np.testing.assert_allclose(one.tip_u, sol.tip_u[3, 7], atol=1e-12)


def test_frames_u_and_h_agree() -> None:
    cfg = _random_configs(50, seed=2)
    t_u = M.tip_position_u(*cfg)
    t_h = M.fk_hinge(*cfg)[..., :3, 3]
    a = M.ik(t_u, frame="U")
    b = M.ik(t_h, frame="H")
    np.testing.assert_allclose(a.tilt_rad, b.tilt_rad, atol=1e-12)
    np.testing.assert_allclose(a.tip_u, b.tip_u, atol=1e-12)


def test_straight_target_in_the_tilt_plane_needs_no_bending() -> None:
    tip = M.tip_position_u(0.6, 0.04, 0.0, 0.0)
    sol = M.ik(tip)
    assert sol.kappa_per_m == pytest.approx(0.0, abs=1e-9)
    assert sol.tilt_rad == pytest.approx(0.6, abs=1e-9) and sol.extension_m == pytest.approx(0.04, abs=1e-9)


def test_target_closer_than_the_retracted_arm_bends_just_enough() -> None:
    tip = M.tip_position_u(0.6, 0.0, 4.0, 0.0)  # in the tilt plane, bent, not extended
    sol = M.ik(tip)
    # with β = β_min fixed by the distance, the bending is the original one
    assert sol.extension_m == pytest.approx(0.0, abs=1e-9)
    assert sol.kappa_per_m == pytest.approx(4.0, abs=1e-7)


def test_ties_go_to_the_smaller_tilt() -> None:
    tip = M.tip_position_u(0.6, 0.0, 6.0, math.pi / 2)  # bent sideways: two tilts reach it
    sol = M.ik(tip)
    assert sol.error_m < TOL
    assert sol.tilt_rad <= 0.6 + 1e-9


def _dense_workspace(n: int, tilt: float | None = None, ext: float | None = None) -> np.ndarray:
    rng = np.random.default_rng(5)
    a = rng.uniform(0, HALF_PI, n) if tilt is None else np.full(n, tilt)
    b = rng.uniform(0, 0.075, n) if ext is None else np.full(n, ext)
    k = 7.5 * np.sqrt(rng.uniform(0, 1, n))
    p = rng.uniform(-math.pi, math.pi, n)
    return M.tip_position_u(a, b, k, p)


@pytest.mark.parametrize(
    "target,tilt,ext",
    [
        ((1.0, 0.0, 0.0), None, None),  # far ahead
        ((0.1, 0.0, -0.2), None, None),  # too close to the hinge
        ((-0.3, 0.1, -0.2), None, None),  # behind the vehicle
        ((0.3, 0.25, -0.1), None, None),  # far to the side
        ((0.3, 0.0, -0.3), 0.2, None),  # off the reachable set at a fixed tilt
        ((0.2, 0.05, -0.3), 0.3, 0.02),  # off the surface at fixed tilt and extension
    ],
)
def test_unreachable_reports_the_nearest_point(
    target: tuple[float, float, float], tilt: float | None, ext: float | None
) -> None:
    with pytest.raises(Unreachable) as ei:
        M.ik(target, tilt_rad=tilt, extension_m=ext)
    e = ei.value
    assert isinstance(e, LimitError)
    assert "unreachable" in str(e) and "mm away" in str(e)
    sol = e.solution
    assert M.limit_violations(*sol.config()) == []
    if tilt is not None:
        assert sol.tilt_rad == tilt
    if ext is not None:
        assert sol.extension_m == ext
    np.testing.assert_allclose(e.nearest, M.tip_position_u(*sol.config()), atol=1e-12)
    assert float(e.distance_m) == pytest.approx(float(np.linalg.norm(np.array(target) - e.nearest)), abs=1e-12)
    # nothing in a dense sample of the (constrained) workspace is nearer
    cloud = _dense_workspace(200_000, tilt, ext)
    best = np.linalg.norm(cloud - np.array(target), axis=-1).min()
    assert float(e.distance_m) <= best + 1e-6


def test_batch_with_unreachable_targets() -> None:
    cfg = _random_configs(20, seed=3)
    targets = M.tip_position_u(*cfg)
    targets[[2, 11]] = [[1.0, 0, 0], [0.0, 0.0, 0.5]]
    with pytest.raises(Unreachable) as ei:
        M.ik(targets)
    assert ei.value.mask.tolist() == [i in (2, 11) for i in range(20)]
    assert "2 of 20 targets unreachable" in str(ei.value)
    assert ei.value.distance_m[0] == 0.0 and ei.value.distance_m[2] > 0.5
    sol = M.ik(targets, raise_unreachable=False)
    assert sol.reachable.tolist() == [i not in (2, 11) for i in range(20)]
    assert sol.error_m[sol.reachable].max() < TOL


def test_bad_ik_input_is_a_user_error() -> None:
    with pytest.raises(UserError, match="frame"):
        M.ik([0.1, 0, -0.3], frame="X")  # type: ignore[arg-type]
    with pytest.raises(UserError, match="3 components"):
        M.ik([0.1, 0])
    with pytest.raises(UserError, match="finite"):
        M.ik([math.nan, 0, 0])
    with pytest.raises(LimitError, match=r"tilt 100\.0 deg outside the range 0\.0\.\.90\.0 deg"):
        M.ik([0.1, 0, -0.3], tilt_rad=math.radians(100))
    with pytest.raises(LimitError, match="extension"):
        M.ik([0.1, 0, -0.3], extension_m=0.2)


def test_extension_rises_with_bending_at_fixed_distance() -> None:
    """The free-policy argument needs β(θ) increasing at a fixed hinge distance (default profile)."""
    from tiltx_mission.kinematics.inverse import _f_s

    theta = np.linspace(0, 7.5 * M.length, 400)
    f, s = _f_s(theta)
    for big_r in np.linspace(0.2, 0.45, 11):
        r = M.length * f
        ok = big_r > r
        beta = np.sqrt(big_r**2 - r[ok] ** 2) - M.s - M.length * s[ok]
        assert np.all(np.diff(beta) > 0)


@settings(max_examples=25, deadline=None)
@given(tilts, exts, st.floats(0.0, 7.5), phis, st.lists(st.floats(-1, 1), min_size=3, max_size=3))
@example(a=0.03738199173633628, b=0.04775648924531238, k=0.0, p=0.0, app=[1.0, 0.0, 0.0])  # tilt bound binds
def test_approach_direction_picks_the_best_member_of_the_family(
    a: float, b: float, k: float, p: float, app: list[float]
) -> None:
    if np.linalg.norm(app) < 0.1:
        return
    d = np.array(app) / np.linalg.norm(app)
    target = M.tip_position_u(a, b, k, p)
    sol = M.ik(target, approach=d)
    assert sol.error_m < TOL and M.limit_violations(*sol.config()) == []
    tangent = M.fk(*sol.config())[:3, 2]
    angle = math.atan2(float(np.linalg.norm(np.cross(tangent, d))), float(tangent @ d))
    assert float(sol.approach_error_rad) == pytest.approx(angle, abs=1e-12)
    # every other solution for this target (extension swept, tilt following; the generating
    # configuration too) points no closer to the approach direction
    others = [M.fk(a, b, k, p)[:3, 2]]
    p_h = M.fk_hinge(a, b, k, p)[:3, 3][None, :]
    for beta in np.linspace(0.0, 0.075, 40):
        cfg = M._ik.solve_h(p_h, None, float(beta))  # the extension-given closed form, no fallback
        if np.linalg.norm(M.fk_hinge(*cfg)[0, :3, 3] - p_h[0]) < TOL and M.within_limits(*cfg)[0]:
            others.append(M.fk(*cfg)[0, :3, 2])
    best_other = max(float(t @ d) for t in others)
    assert float(tangent @ d) >= best_other - 1e-6


def test_approach_is_reported_but_does_not_change_a_unique_solution() -> None:
    target = M.tip_position_u(0.5, 0.02, 3.0, 1.0)
    s = M.ik(target, tilt_rad=0.5, extension_m=0.02, approach=[1.0, 0.0, 0.0])
    assert s.kappa_per_m == pytest.approx(3.0) and s.approach_error_rad is not None
    assert M.ik(target).approach_error_rad is None
    with pytest.raises(UserError, match="approach"):
        M.ik(target, approach=[0.0, 0.0, 0.0])
