"""Actuator maps: tendon deltas (eq continuum_tendon_Del_L, Delta_L_tele, TiltPulley_CableLength,
Del_L_all), motor angles, and the round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.kinematics import ArmModel, paper_kappa_phi
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = ArmModel()
P = default_profile()
L, D = M.length, P.geometry.cable_offset_m

tilts = st.floats(0.0, math.pi / 2)
exts = st.floats(0.0, 0.075)
kappas = st.floats(1e-3, 7.5)
phis = st.floats(-math.pi + 1e-9, math.pi)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_bending_deltas_formula_and_sign() -> None:
    k, phi = 5.0, 0.0
    dl = M.tendon_deltas(0.0, 0.0, k, phi)
    # bending towards cable 1 (on +x) hauls it in by L κ d; cables 2, 3 pay out half that each
    np.testing.assert_allclose(dl, [-L * k * D, 0.5 * L * k * D, 0.5 * L * k * D], atol=1e-15)
    for phi in (0.3, 2.0, -1.2):
        expect = [-L * k * D * math.cos(phi - math.radians(t)) for t in (0, 120, 240)]
        np.testing.assert_allclose(M.tendon_deltas(0.0, 0.0, k, phi), expect, atol=1e-15)
    assert abs(M.tendon_deltas(0.0, 0.0, k, 0.7).sum()) < 1e-15  # 120° spacing: no common mode


def test_telescope_pays_out_all_three_equally() -> None:
    np.testing.assert_allclose(M.tendon_deltas(0.0, 0.05, 0.0, 0.0), [0.05] * 3, atol=1e-15)
    a = M.tendon_deltas(0.4, 0.03, 3.0, 1.0) - M.tendon_deltas(0.4, 0.01, 3.0, 1.0)
    np.testing.assert_allclose(a, [0.02] * 3, atol=1e-15)


def test_tilt_changes_cable_one_by_the_pulley_distance() -> None:
    tp = P.geometry.tilt_pulley
    x1, y1, r = tp.pulley1_x_mm / 1e3, tp.pulley1_y_mm / 1e3, tp.pulley2_radius_mm / 1e3

    def c(al: float) -> float:
        return math.hypot(r * math.sin(al) - x1, -r * math.cos(al) - y1)

    for al in (0.2, 0.9, math.pi / 2):
        dl = M.tendon_deltas(al, 0.0, 0.0, 0.0)
        assert dl[0] == pytest.approx(c(al) - c(0.0), abs=1e-15)
        assert dl[1] == 0.0 and dl[2] == 0.0
    assert M.tendon_deltas(0.0, 0.0, 0.0, 0.0).tolist() == [0.0, 0.0, 0.0]


def test_total_is_the_sum_of_the_three_sources() -> None:
    a, b, k, p = 0.8, 0.04, 6.0, -2.0
    total = M.tendon_deltas(a, b, k, p)
    parts = M.actuators.tilt_deltas(np.array(a)) + b + M.actuators.bending_deltas(np.array(k), np.array(p))
    np.testing.assert_allclose(total, parts, atol=1e-15)


def test_motor_units_worm_and_leadscrew() -> None:
    d = P.drives
    q = M.config_to_motors(math.pi / 2, 0.075, 0.0, 0.0)
    # 90° of tilt is N_w / 4 motor turns (q4 in radians, not the paper's turns)
    assert q[3] == pytest.approx(d.tilt_sign * d.worm_ratio * math.pi / 2)
    assert q[3] / (2 * math.pi) == pytest.approx(d.worm_ratio / 4)
    # β = P N_t q5 / (2π): 75 mm at an 8 mm lead is 9.375 turns
    assert q[4] / (2 * math.pi) == pytest.approx(d.telescope_sign * 75 / (d.leadscrew_pitch_mm * d.spur_ratio))
    # spools: Δl = r q
    dl = M.tendon_deltas(math.pi / 2, 0.075, 0.0, 0.0)
    np.testing.assert_allclose(q[:3] * np.array(d.spool_radius_m), dl, atol=1e-15)


def test_drive_signs_flip_the_motors() -> None:
    data = P.model_dump()
    data["drives"]["tilt_sign"] = -1
    data["drives"]["telescope_sign"] = -1
    flipped = ArmModel(type(P).model_validate(data))
    q, qf = M.config_to_motors(0.5, 0.02, 1.0, 0.3), flipped.config_to_motors(0.5, 0.02, 1.0, 0.3)
    assert qf[3] == -q[3] and qf[4] == -q[4]
    np.testing.assert_allclose(qf[:3], q[:3])
    np.testing.assert_allclose(flipped.motors_to_config(qf), (0.5, 0.02, 1.0, 0.3), atol=1e-14)


@settings(max_examples=150, deadline=None)
@given(tilts, exts, kappas, phis)
def test_config_motors_config_round_trip(a: float, b: float, k: float, p: float) -> None:
    a2, b2, k2, p2 = M.motors_to_config(M.config_to_motors(a, b, k, p))
    assert a2 == pytest.approx(a, abs=1e-13)
    assert b2 == pytest.approx(b, abs=1e-14)
    assert k2 == pytest.approx(k, abs=1e-9)
    assert abs(_wrap(float(p2) - p)) < 1e-9 / k + 1e-12


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3), st.floats(0, 50.0), st.floats(0, 50.0))
def test_motors_config_motors_round_trip(tendon: list[float], q4: float, q5: float) -> None:
    """Any spool angles that are consistent with a constant-curvature shape come back exactly.
    (The common mode of q1..q3 beyond the telescope/tilt part is not a shape: project it out.)"""
    a, b = q4 / P.drives.worm_ratio, q5 * M.actuators.tele_m_per_rad
    dl = np.array(tendon) * 1e-3
    dl -= dl.mean()  # bending part has no common mode for 120° spacing
    k, p = M.actuators.bending_from_deltas(dl)
    q = M.config_to_motors(a, b, k, p)
    np.testing.assert_allclose(M.config_to_motors(*M.motors_to_config(q)), q, atol=1e-10)


def test_straight_returns_phi_zero_and_negative_kappa_is_canonicalised() -> None:
    a, b, k, p = M.motors_to_config(M.config_to_motors(0.3, 0.01, 0.0, 2.5))
    assert k == 0.0 and p == 0.0 and a == pytest.approx(0.3) and b == pytest.approx(0.01)
    a, b, k, p = M.motors_to_config(M.config_to_motors(0.3, 0.01, -4.0, 0.5))
    assert k == pytest.approx(4.0) and p == pytest.approx(0.5 - math.pi)


@settings(max_examples=100, deadline=None)
@given(kappas, phis)
def test_paper_kappa_and_bending_plane_equations(k: float, p: float) -> None:
    """eq Kappa and eq BendingPlaneAngle (with atan2 and l3 − l2) invert eq continuum_tendon_Del_L."""
    l1, l2, l3 = L + M.actuators.bending_deltas(np.array(k), np.array(p))
    k2, p2 = paper_kappa_phi(l1, l2, l3, D)
    # eq Kappa takes differences of whole lengths: it loses ~(L / (κ L d))² ulps to cancellation
    assert float(k2) == pytest.approx(k, rel=1e-9 + 1e-15 / (k * D) ** 2)
    assert abs(_wrap(float(p2) - p)) < 1e-9 / k + 1e-12
    # the printed numerator √3 (l2 − l3) gives −φ for counter-clockwise cable numbering
    printed = math.atan2(math.sqrt(3) * (l2 - l3), l2 + l3 - 2 * l1)
    assert abs(_wrap(printed + p)) < 1e-6


def test_motor_angle_shape_is_checked() -> None:
    with pytest.raises(ValueError, match="5 components"):
        M.motors_to_config([0.0, 0.0, 0.0])
