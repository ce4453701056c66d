"""The physical arm (statics of the section): its limits, its conventions, its departure from the
Cosserat rod, and the default simulator arm's error against constant curvature."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tiltx_mission.kinematics import ArmModel, sample_grid
from tiltx_mission.kinematics.cosserat import solve_tensions
from tiltx_mission.kinematics.physical import (
    Mechanics,
    PhysicalArm,
    SectionProblem,
    Tolerances,
    chain,
    solve_section,
)

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

MODEL = ArmModel()
CASES = [(0.0, 0.0), (0.0, 0.075), (30.0, 0.0), (30.0, 0.075), (90.0, 0.0), (90.0, 0.075)]
IDEAL = Mechanics(section_mass=0.0, tip_mass=0.0, friction=0.0, tendon_ea=1e9)


def grid(tilt_deg: float, ext: float) -> tuple[np.ndarray, np.ndarray]:
    g = sample_grid(MODEL, math.radians(tilt_deg), ext)
    return np.array([s.motors_rad for s in g]), np.array([s.tip_position_u for s in g])


@pytest.mark.parametrize(("tilt", "ext"), [(0.0, 0.075), (90.0, 0.0), (30.0, 0.04)])
def test_no_weight_no_friction_stiff_tendons_is_constant_curvature(tilt: float, ext: float) -> None:
    q, cc = grid(tilt, ext)
    st = PhysicalArm(mechanics=IDEAL, tolerances=Tolerances()).solve(q)
    assert st.converged.all()
    assert np.abs(st.tip_u - cc).max() < 1e-6
    # every segment has the same curvature
    spread = np.abs(st.curvature - st.curvature.mean(axis=-2, keepdims=True)).max()
    assert spread < 1e-5
    # and the disc frame is the closed form's twist-free disc frame
    g = sample_grid(MODEL, math.radians(tilt), ext)
    disc = MODEL.disc_pose_u(
        [s.tilt_rad for s in g], [s.extension_m for s in g], [s.kappa_per_m for s in g], [s.phi_rad for s in g]
    )
    assert np.abs(st.disc_r_u - disc[..., :3, :3]).max() < 1e-5


def test_no_stiffness_against_weight_hangs_along_gravity() -> None:
    # tilt 90 (arm forward), tendons slack by 30 mm, a very soft backbone: the section hangs down
    q, _ = grid(90.0, 0.0)
    mech = replace(Mechanics(), ei=2e-5, friction=0.0)
    arm = PhysicalArm(mechanics=mech, tolerances=Tolerances(cable_length=(0.03, 0.03, 0.03)))
    st = arm.solve(q[:1] * 0.0 + MODEL.config_to_motors(math.radians(90), 0.0, 0.0, 0.0))
    assert st.converged.all()
    tangent = st.disc_r_u[0, :, 2]
    assert tangent[2] < -0.97  # tip tangent points down {U} -z (gravity)
    base_z = -MODEL.hinge_offset[2]
    assert st.tip_u[0, 2] < base_z - 0.8 * arm.length


def test_gravity_follows_the_tilt() -> None:
    arm = PhysicalArm(tolerances=Tolerances())
    straight = MODEL.config_to_motors(np.radians([0.0, 90.0]), 0.0, 0.0, 0.0)
    st = arm.solve(straight)
    cc = MODEL.tip_position_u(np.radians([0.0, 90.0]), 0.0, 0.0, 0.0)
    # tilt 0: gravity along the backbone, nothing bends it (y, x stay; no lateral sag)
    assert np.abs(st.tip_u[0, :2] - cc[0, :2]).max() < 1e-9
    # tilt 90: the arm sags towards −z of {U}, stays in the x-z plane
    assert st.tip_u[1, 2] < cc[1, 2] - 0.01
    assert abs(st.tip_u[1, 1]) < 1e-9
    # bending towards cable 1 (phi = 0, up at tilt 90) against gravity ends lower than commanded
    up = arm.solve_config(math.radians(90), 0.0, 4.0, 0.0)
    assert up.tip_u[2] < MODEL.tip_position_u(math.radians(90), 0.0, 4.0, 0.0)[2]


def test_batch_shape_and_warm_start() -> None:
    q, _ = grid(30.0, 0.075)
    arm = PhysicalArm()
    st = arm.solve(q.reshape(4, 12, 5))
    assert st.tip_u.shape == (4, 12, 3) and st.curvature.shape == (4, 12, arm.mech.links, arm.components)
    again = arm.solve(q, guess=st.curvature.reshape(48, -1, arm.components))
    assert np.abs(again.tip_u - st.tip_u.reshape(48, 3)).max() < 1e-9


def _rod_cases() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = 9.81
    cases = [(90, (0, 0, 0)), (90, (2, 0, 0)), (90, (0, 2, 0)), (30, (0, 0, 3)), (0, (3, 0, 0)), (30, (5, 0, 0))]
    tens = np.array([c[1] for c in cases], dtype=float)
    a = np.radians([c[0] for c in cases])
    g_s = np.stack([-g * np.sin(a), np.zeros_like(a), g * np.cos(a)], axis=-1)  # D R_y(α) (0, 0, −g)
    th = np.radians([0.0, 120.0, 240.0])
    cables = 0.007 * np.stack([np.cos(th), -np.sin(th)], axis=1)
    return tens, g_s, cables


def _reduced(n: int, tens: np.ndarray, g_s: np.ndarray, cables: np.ndarray) -> np.ndarray:
    m, mt, length = 0.04, 0.015, 0.2
    masses = np.full(n, m / n)
    masses[-1] = m / (2 * n) + mt
    prob = SectionProblem(
        length=length, links=n, cables=cables, ei=2e-3, disc_masses=masses, gravity_s=g_s, friction=0.0,
        friction_sign=np.ones((len(tens), 3)), tendon_ea=1e9, route=np.full(len(tens), 0.3), tension=tens,
    )  # fmt: skip
    u, info = solve_section(prob, np.zeros((len(tens), n, 2)))
    assert info.converged.all()
    p, _, _, _ = chain(u, length / n)
    tip: np.ndarray = p[:, -1]
    return tip


def test_reduced_model_against_the_cosserat_rod() -> None:
    """Force control, the default arm's stiffness and weight, tip displacements of 70-240 mm.
    Without torsion (GJ → ∞) the reduced model converges to the rod at second order in N;
    with the rod's torsion (GJ = EI/1.33) out-of-plane loads twist it and that is the departure."""
    tens, g_s, cables = _rod_cases()
    kw = dict(length=0.2, ei=2e-3, cables=cables, tensions=tens, gravity_s=g_s, line_mass=0.2, tip_mass=0.015)
    rigid_twist, _, _ = solve_tensions(poisson=-1 + 1e-9, **kw)  # type: ignore[arg-type]
    rod, _, _ = solve_tensions(**kw)  # type: ignore[arg-type]
    e10 = np.linalg.norm(_reduced(10, tens, g_s, cables) - rigid_twist, axis=-1)
    e20 = np.linalg.norm(_reduced(20, tens, g_s, cables) - rigid_twist, axis=-1)
    assert e10.max() < 1e-3
    assert np.all(e20 < e10 / 3)
    twist = np.linalg.norm(_reduced(10, tens, g_s, cables) - rod, axis=-1)
    in_plane = [0, 1, 4, 5]  # loads in one plane through the backbone: no torsion
    assert twist[in_plane].max() < 1e-3
    assert twist[2] > 5e-3  # cable 2 at tilt 90: out of the gravity plane, the rod twists


def test_default_sim_arm_misses_constant_curvature_by_the_papers_order() -> None:
    arm = PhysicalArm()
    errs = []
    for tilt, ext in CASES:
        q, cc = grid(tilt, ext)
        st = arm.solve(q)
        assert st.converged.all()
        errs.append(np.linalg.norm(st.tip_u - cc, axis=-1).reshape(4, 12).mean(axis=-1))
    per_slice = np.mean(errs, axis=0)
    assert per_slice[0] < 0.100
    assert np.all(per_slice[1:] > 0.100)
    assert np.all(np.diff(per_slice) > 0)  # grows with bending


def test_the_reduced_model_with_twist_follows_the_rods_torsion() -> None:
    """The same force-controlled cases with the twist u_z in the reduced model (GJ = EI/1.33, the
    rod's): out of plane too it stays within the discretisation's millimetre."""
    tens, g_s, cables = _rod_cases()
    kw = dict(length=0.2, ei=2e-3, cables=cables, tensions=tens, gravity_s=g_s, line_mass=0.2, tip_mass=0.015)
    rod, _, _ = solve_tensions(**kw)  # type: ignore[arg-type]
    n, m, mt = 10, 0.04, 0.015
    masses = np.full(n, m / n)
    masses[-1] = m / (2 * n) + mt
    prob = SectionProblem(
        length=0.2, links=n, cables=cables, ei=2e-3, disc_masses=masses, gravity_s=g_s, friction=0.0,
        friction_sign=np.ones((len(tens), 3)), tendon_ea=1e9, route=np.full(len(tens), 0.3), tension=tens,
        gj=2e-3 / 1.33,
    )  # fmt: skip
    u, info = solve_section(prob, np.zeros((len(tens), n, 3)))
    assert info.converged.all()
    tip = chain(u, 0.2 / n)[0][:, -1]
    assert np.linalg.norm(tip - rod, axis=-1).max() < 1e-3
    assert np.abs(u[2, :, 2]).max() > 0.5  # it does twist there (rad/m)
    assert np.abs(u[[0, 1, 4, 5], :, 2]).max() < 1e-9  # in-plane loads: no twist


def test_torsion_departure_over_the_workspace_depends_on_phi() -> None:
    """The shipped sim arm (friction off, as the rod), the largest commanded bend at tilt 30 and 90 deg
    in four bending planes: without the twist the reduced model is up to tens of mm from the rod where
    gravity pulls across the bending plane (φ = 60°, 90°) and sub-millimetre in it (φ = 0°,
    180°); with the twist (``Mechanics.poisson``) it is within the discretisation everywhere."""
    from tiltx_mission.kinematics.cosserat import departure

    tilt = np.radians([30.0, 30.0, 30.0, 30.0, 90.0, 90.0, 90.0, 90.0])
    phi = np.radians([0.0, 60.0, 90.0, 180.0] * 2)
    q = MODEL.config_to_motors(tilt, 0.0, 7.5, phi)  # the largest bend (slice 4)
    flat = PhysicalArm()
    assert flat.mech.poisson is None and flat.components == 2  # the shipped model: no twist
    twist = PhysicalArm(mechanics=replace(flat.mech, poisson=0.33))
    assert twist.components == 3
    no = departure(flat, q)
    yes = departure(twist, q)
    across, within = [1, 2, 5, 6], [0, 3, 4, 7]
    assert no.torsion_m[across].min() > 2e-3 and no.torsion_m[5] > 10e-3  # tilt 90, φ 60: the worst
    assert no.torsion_m[within].max() < 1e-3
    assert yes.torsion_m.max() < 0.6e-3
    assert np.all(no.discretisation_m < 0.6e-3)  # the torsion-free rod: what N = 10 segments cost


def test_a_bend_held_up_at_tilt_90_rolls_over_with_the_twist_and_the_homotopy_finds_it() -> None:
    """κ 7.5 1/m towards φ = ±30° at tilt 90 (the bend lifts the arm against gravity, a little to
    the side), the nominal geometry: with the twist the arm rolls over (tens of degrees of twist);
    Newton from the constant-curvature start does not converge, the torsion homotopy (GJ from 100×
    down) finds it."""
    flat = PhysicalArm(tolerances=Tolerances())
    twist = PhysicalArm(mechanics=replace(flat.mech, poisson=0.33), tolerances=Tolerances())
    prob, _, _, b = twist.problem(MODEL.config_to_motors(math.radians(90), 0.0, 7.5, np.radians([30.0, -30.0])))
    _, direct = solve_section(prob, twist.guess(b), ramp=False)
    assert not direct.converged.any()
    q = MODEL.config_to_motors(math.radians(90), 0.0, 7.5, np.radians([30.0, -30.0]))
    st = twist.solve(q)
    assert st.converged.all()
    assert np.abs(prob.residual(st.curvature)).max() < 1e-9
    roll = np.abs(st.curvature[..., 2]).sum(axis=-1) * twist.length / twist.mech.links
    assert np.all(roll > math.radians(30))
    assert np.linalg.norm(st.tip_u - flat.solve(q).tip_u, axis=-1).min() > 0.01  # it matters: > 10 mm
