"""Forward kinematics: the fast kernel vs the matrix product vs the paper's closed form, frames,
κ → 0, and the {U} ↔ FRD relation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.kinematics import FRD_FROM_U, ArmModel, u_to_frd
from tiltx_mission.kinematics.forward import chain_product, rot_y  # type: ignore[attr-defined]
from tiltx_mission.kinematics.frames import matrix_from_quaternion, quaternion_from_matrix

from .paper_oracle import paper_t_he

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = ArmModel()
S, L = M.s, M.length

tilts = st.floats(0.0, math.pi / 2)
exts = st.floats(0.0, 0.075)
kappas = st.floats(-7.5, 7.5).filter(lambda k: abs(k) > 1e-3)
phis = st.floats(-math.pi, math.pi)


@settings(max_examples=200, deadline=None)
@given(tilts, exts, kappas, phis)
def test_fk_hinge_matches_paper_closed_form(a: float, b: float, k: float, p: float) -> None:
    np.testing.assert_allclose(M.fk_hinge(a, b, k, p), paper_t_he(a, b, k, p, S, L), atol=1e-12, rtol=0)


def test_printed_closed_form_is_the_other_tilt_sign() -> None:
    """The paper's form as printed (sign +1) equals the product with R_y(+α), i.e. our FK at −α."""
    a, b, k, p = 0.7, 0.03, 4.0, 1.1
    np.testing.assert_allclose(paper_t_he(a, b, k, p, S, L, sign=+1.0), M.fk_hinge(-a, b, k, p), atol=1e-12)
    assert not np.allclose(paper_t_he(a, b, k, p, S, L, sign=+1.0), M.fk_hinge(a, b, k, p), atol=1e-3)


def test_typo_c_theta_must_be_c_kappa_l() -> None:
    """With c_θ read as anything but cos κℓ (e.g. cos φ, the only other angle in sight) the
    closed form is not a rotation / not the product."""
    a, b, k, p = 0.4, 0.02, 5.0, 0.9
    good = paper_t_he(a, b, k, p, S, L)
    r = good[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    bad = good.copy()
    bad[0, 2] = np.cos(a) * np.sin(k * L) * np.cos(p) + np.sin(a) * np.cos(p)
    assert not np.allclose(bad[:3, :3] @ bad[:3, :3].T, np.eye(3), atol=1e-3)


@settings(max_examples=100, deadline=None)
@given(tilts, exts, st.floats(-7.5, 7.5), phis)
def test_fast_kernel_matches_matrix_product(a: float, b: float, k: float, p: float) -> None:
    ref = chain_product(np.array(a), np.array(b), np.array(k), np.array(p), s=S, length=L, offset=M.hinge_offset)
    np.testing.assert_allclose(M.fk(a, b, k, p), ref, atol=1e-13, rtol=0)


def test_batch_shapes_broadcast() -> None:
    assert M.fk(0.1, 0.0, 0.0, 0.0).shape == (4, 4)
    assert M.fk(np.zeros((2, 3)), 0.01, np.ones(3), 0.0).shape == (2, 3, 4, 4)
    assert M.tip_position_u(np.zeros(5), 0, 0, 0).shape == (5, 3)
    assert M.tendon_deltas(np.zeros((4, 1)), 0, np.ones(2), 0).shape == (4, 2, 3)
    assert M.config_to_motors(0, 0, 0, 0).shape == (5,)
    big = np.random.default_rng(0).uniform(0, 1, (3, 5000))
    np.testing.assert_allclose(M.fk(big, 0.01, 2.0, big)[..., :3, 3], M.tip_position_u(big, 0.01, 2.0, big), atol=1e-15)


def test_straight_is_exact_at_zero_curvature() -> None:
    hx, hy, hz = M.hinge_offset
    t = M.fk(0.0, 0.02, 0.0, 0.3)
    np.testing.assert_allclose(t[:3, 3], [hx, hy, -hz - (S + 0.02 + L)], atol=1e-15)
    assert np.all(np.isfinite(t))


@settings(max_examples=60, deadline=None)
@given(tilts, exts, phis, st.floats(1e-300, 1e-3))
def test_continuous_across_zero_curvature(a: float, b: float, p: float, eps: float) -> None:
    t0 = M.fk(a, b, 0.0, p)
    for k in (eps, -eps):
        # T_TE is smooth in κ: rotation entries move by O(κℓ), the translation by O(κℓ²)
        d = np.abs(M.fk(a, b, k, p) - t0)
        assert d[:3, :3].max() <= 1.01 * abs(k) * L + 1e-15
        assert d[:3, 3].max() <= 0.51 * abs(k) * L * L + 1e-15


def test_no_jump_in_a_fine_sweep_through_zero() -> None:
    k = np.linspace(-1e-6, 1e-6, 2001)
    tip = M.tip_position_u(0.5, 0.01, k, 0.7)
    steps = np.linalg.norm(np.diff(tip, axis=0), axis=-1)
    assert np.all(np.isfinite(tip))
    # the tip moves ℓ²/2 per unit κ near straight: equal steps, no jump at 0
    expected = L * L / 2 * (k[1] - k[0])
    np.testing.assert_allclose(steps, expected, rtol=1e-3)


def test_tilt_zero_is_down_and_ninety_is_forward() -> None:
    down = M.tip_position_u(0.0, 0.0, 0.0, 0.0) - M.frames(0.0, 0.0, 0.0, 0.0)["H"][:3, 3]
    fwd = M.tip_position_u(math.pi / 2, 0.0, 0.0, 0.0) - M.frames(0.0, 0.0, 0.0, 0.0)["H"][:3, 3]
    reach = S + L
    np.testing.assert_allclose(down, [0, 0, -reach], atol=1e-12)
    np.testing.assert_allclose(fwd, [reach, 0, 0], atol=1e-12)
    # in PX4 body FRD: below the vehicle (z > 0) at 0°, in front (x > 0) at 90°
    assert u_to_frd(M.tip_position_u(0, 0, 0, 0))[2] > 0.3
    assert u_to_frd(M.tip_position_u(math.pi / 2, 0, 0, 0))[0] > 0.3
    # tilting raises the tip monotonically towards the front
    x = M.tip_position_u(np.linspace(0, math.pi / 2, 10), 0, 0, 0)[:, 0]
    assert np.all(np.diff(x) > 0)


def test_frd_relation() -> None:
    np.testing.assert_array_equal(FRD_FROM_U, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(FRD_FROM_U @ FRD_FROM_U, np.eye(3))
    assert np.linalg.det(FRD_FROM_U) == pytest.approx(1.0)
    # {U} y is left: FRD y (right) is its negative; {U} z is up: FRD z (down) its negative
    np.testing.assert_array_equal(u_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    # a hinge below the hub (H_z > 0) is at positive FRD z
    assert u_to_frd(M.frames(0, 0, 0, 0)["H"][:3, 3])[2] == pytest.approx(M.hinge_offset[2])


def test_bend_direction_follows_phi() -> None:
    """φ = 0 bends towards {T}'s +x (cable 1); at tilt 0, {T} is aligned with {U}."""
    tip0 = M.tip_position_u(0.0, 0.0, 0.0, 0.0)
    for phi, axis in ((0.0, np.array([1, 0, 0])), (math.pi / 2, np.array([0, 1, 0]))):
        d = M.tip_position_u(0.0, 0.0, 5.0, phi) - tip0
        assert d @ axis > 0.03
    # negative curvature is the same shape as (−κ, φ + π)
    np.testing.assert_allclose(M.tip_position_u(0.3, 0.01, -4.0, 0.2), M.tip_position_u(0.3, 0.01, 4.0, 0.2 + math.pi))


def test_frames_chain_and_rotations() -> None:
    f = M.frames(0.6, 0.05, 3.0, -1.0)
    assert set(f) == {"U", "H", "B", "T", "E"}
    np.testing.assert_allclose(f["E"], M.fk(0.6, 0.05, 3.0, -1.0), atol=1e-14)
    np.testing.assert_allclose(f["B"][:3, :3], rot_y(-0.6), atol=1e-15)
    np.testing.assert_allclose(f["B"][:3, 3], f["H"][:3, 3])
    np.testing.assert_allclose(np.linalg.norm(f["T"][:3, 3] - f["B"][:3, 3]), S + 0.05)
    for t in f.values():
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-13)
        assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)


def test_backbone_points_run_from_hinge_through_base_to_tip() -> None:
    pts = M.backbone_points_u(0.5, 0.03, 4.0, 0.5, n=12)
    f = M.frames(0.5, 0.03, 4.0, 0.5)
    assert pts.shape == (12, 3)
    np.testing.assert_allclose(pts[0], f["H"][:3, 3], atol=1e-15)
    np.testing.assert_allclose(pts[1], f["T"][:3, 3], atol=1e-15)
    np.testing.assert_allclose(pts[-1], f["E"][:3, 3], atol=1e-15)
    arc = np.linalg.norm(np.diff(pts[1:], axis=0), axis=-1).sum()
    assert arc == pytest.approx(L, rel=1e-3)  # chords of a 10-piece arc
    assert M.backbone_points_u(np.zeros(4), 0, 0, 0, n=5).shape == (4, 5, 3)


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(3)
    t = M.fk(rng.uniform(0, 1.5, 200), 0.02, rng.uniform(-7, 7, 200), rng.uniform(-3, 3, 200))
    q = quaternion_from_matrix(t[:, :3, :3])
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(matrix_from_quaternion(q), t[:, :3, :3], atol=1e-12)


def test_disc_pose_does_not_twist_with_phi() -> None:
    from tiltx_mission.kinematics.frames import rot_z

    straight = [M.disc_pose_u(0.4, 0.02, 0.0, p) for p in (0.0, 1.0, 2.5, -2.0)]
    for t in straight[1:]:
        np.testing.assert_allclose(t, straight[0], atol=1e-15)
    a, b, k, p = 0.4, 0.02, 5.0, 0.8
    d, e = M.disc_pose_u(a, b, k, p), M.fk(a, b, k, p)
    np.testing.assert_allclose(d[:3, 2:], e[:3, 2:], atol=1e-15)  # same tangent and position
    r_te = rot_y(-a).T @ d[:3, :3]  # back to {T} (aligned with {B})
    f = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(r_te, rot_z(p) @ rot_y(-k * L) @ rot_z(-p) @ f, atol=1e-14)
    # continuous across κ = 0 whatever φ (the paper's {E} is not)
    np.testing.assert_allclose(M.disc_pose_u(a, b, 1e-9, 2.0), M.disc_pose_u(a, b, -1e-9, 0.3), atol=1e-9)


def test_kernel_beyond_the_profile_range_and_out_checks() -> None:
    """Large bends (half-angle > 1 rad takes the cos branch of the kernel) and odd batch sizes."""
    rng = np.random.default_rng(7)
    n = 4096 + 17  # one full chunk and a remainder
    a, b, k, p = rng.uniform(-3, 3, n), rng.uniform(0, 0.1, n), rng.uniform(-40, 40, n), rng.uniform(-4, 4, n)
    ref = chain_product(a, b, k, p, s=S, length=L, offset=M.hinge_offset)
    np.testing.assert_allclose(M.fk(a, b, k, p), ref, atol=1e-13, rtol=0)
    from tiltx_mission.kinematics.forward import pose_batch

    with pytest.raises(ValueError, match="C-contiguous"):
        pose_batch(a, b, k, p, s=S, length=L, offset=(0, 0, 0), out=np.empty((n, 4, 4)).transpose(0, 2, 1))
