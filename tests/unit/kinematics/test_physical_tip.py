"""TipSolver (IK on the calibrated physical model, constant curvature as oracle and fallback) and
TipCorrector (the closed-loop correction's update)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltx_mission.kinematics import ArmModel, Unreachable
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.kinematics.tip import TipCorrector, TipSolver, is_calibrated
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

CAL = default_profile().model_copy(update={"calibrated": True})


def test_uncalibrated_profile_uses_constant_curvature() -> None:
    s = TipSolver(default_profile())
    assert not is_calibrated(default_profile()) and s.physical is None
    target = np.array([0.25, 0.03, -0.3])
    sol = s.solve(target)
    ik = ArmModel().ik(target, frame="U")
    assert sol.model == "constant_curvature" and sol.reason == "the profile has no calibrated model"
    assert sol.config == pytest.approx((float(ik.tilt_rad), float(ik.extension_m), float(ik.kappa_per_m),
                                        float(ik.phi_rad)))  # fmt: skip
    with pytest.raises(Unreachable):
        s.solve(np.array([2.0, 0.0, 0.0]))


@pytest.mark.parametrize("config", [(math.radians(30), 0.05, 5.0, 2.0), (math.radians(90), 0.04, 6.0, 0.0)])
def test_calibrated_model_lands_the_tip(config: tuple[float, float, float, float]) -> None:
    model = ArmModel()
    arm = PhysicalArm(default_profile())  # the arm: what CAL's model describes exactly
    target = arm.solve(model.config_to_motors(*config)[None]).tip_u[0]
    s = TipSolver(CAL)
    sol = s.solve(target, tilt_rad=config[0])
    assert sol.model == "physical" and sol.reason is None
    real = arm.solve(model.config_to_motors(*sol.config)[None]).tip_u[0]
    assert np.linalg.norm(real - target) < 1e-4  # within 0.1 mm where it was asked
    assert sol.cc_physical_error_m is not None and sol.cc_physical_error_m > 0.01  # CC misses by > 10 mm
    assert not model.limit_violations(*sol.config)
    assert sol.config[0] == config[0]  # the tilt given stays


def test_physically_unreachable_target_falls_back_with_the_reason() -> None:
    # straight ahead at tilt 90 deg: constant curvature reaches it, the sagging arm cannot lift there
    target = np.asarray(ArmModel().tip_position_u(math.radians(90), 0.075, 0.0, 0.0), dtype=float)
    sol = TipSolver(CAL, max_iterations=6).solve(target)
    assert sol.model == "constant_curvature"
    assert sol.reason is not None and "physical arm's reach" in sol.reason
    assert sol.config == sol.cc_config


def test_the_nearest_is_the_physical_models_when_it_lands_nearer() -> None:
    # Asked for the nearest configuration to a point the sagging arm cannot reach (the closed-loop
    # correction's aim past the target), the solver gives the physical model's nearest, not
    # constant curvature's solution — which lands centimetres off on that arm (before, it did,
    # and the correction's learned gain went wrong from there).
    target = np.asarray(ArmModel().tip_position_u(math.radians(90), 0.075, 0.0, 0.0), dtype=float)
    sol = TipSolver(CAL, max_iterations=6).solve(target, nearest=True)
    assert sol.model == "physical" and sol.reason is not None and "physical arm's reach" in sol.reason
    assert sol.cc_physical_error_m is not None and sol.error_m < sol.cc_physical_error_m
    assert not ArmModel().limit_violations(*sol.config)


def test_corrector_converges_on_an_arm_softer_than_its_model() -> None:
    # The calibrated model's backbone 2000 N mm², the arm's 1700: the correction's aims past the
    # target are a few millimetres beyond what a search from the last configuration finds; the
    # solver restarts from its grid and keeps the physical model's nearest. Before, it fell back
    # to constant curvature's solution (about 20 mm off on the arm) and the errors went 5 -> 37 mm.
    base = default_profile()
    soft = base.model_copy(update={"sim_arm": base.sim_arm.model_copy(update={"backbone_ei_n_mm2": 1700.0})})
    model, arm = ArmModel(), PhysicalArm(soft)
    tilt = math.radians(45)
    target = PhysicalArm(base).solve(model.config_to_motors(tilt, 0.05, 2.0, 3.0)[None]).tip_u[0]
    s = TipSolver(CAL)
    cfg = s.solve(target, tilt_rad=tilt).config
    corr = TipCorrector(s, target, tilt)
    while (nxt := corr.update(arm.solve(model.config_to_motors(*cfg)[None]).tip_u[0], cfg)) is not None:
        cfg = nxt
    assert corr.errors_m[0] > 4e-3  # the softer arm misses the model's solution
    assert corr.done, [round(e * 1e3, 1) for e in corr.errors_m]
    assert max(corr.errors_m) <= corr.errors_m[0] + 1e-3, "no correction made it worse"


class _Plant:
    """A fake arm: constant curvature with a gain on the bend and an offset (what the real tip does)."""

    def __init__(self, gain: float, offset: tuple[float, float, float]) -> None:
        self.model = ArmModel()
        self.gain = gain
        self.offset = np.array(offset)

    def tip(self, c: tuple[float, float, float, float]) -> np.ndarray:
        return np.asarray(self.model.tip_position_u(c[0], c[1], c[2] * self.gain, c[3]), dtype=float) + self.offset


@pytest.mark.parametrize(
    ("gain", "offset", "max_corrections"), [(1.0, (0.004, -0.003, 0.006), 1), (0.6, (0.0, 0.0, 0.003), 5)]
)
def test_corrector_converges_on_a_biased_arm(
    gain: float, offset: tuple[float, float, float], max_corrections: int
) -> None:
    plant = _Plant(gain, offset)
    s = TipSolver(default_profile())
    target = np.array([0.12, 0.05, -0.38])
    first = s.solve(target, tilt_rad=0.2).config
    corr = TipCorrector(s, target, 0.2)
    cfg = first
    while (nxt := corr.update(plant.tip(cfg), cfg)) is not None:
        cfg = nxt
    assert corr.done, corr.errors_m
    assert corr.errors_m[-1] <= 2e-3 and corr.corrections <= max_corrections
    assert corr.errors_m[0] > 5e-3  # it had something to correct
    assert all(c[0] == 0.2 for c in corr.configs)  # the tilt stays


def test_corrector_stops_after_five_corrections_with_the_reason() -> None:
    plant = _Plant(1.0, (0.0, 0.0, 0.0))
    s = TipSolver(default_profile())
    target = np.array([0.12, 0.05, -0.38])
    corr = TipCorrector(s, target, 0.2)
    rng = np.random.default_rng(0)
    cfg = s.solve(target, tilt_rad=0.2).config
    while (nxt := corr.update(plant.tip(cfg) + rng.normal(scale=0.02, size=3), cfg)) is not None:  # 20 mm noise
        cfg = nxt
    assert not corr.done and corr.corrections == 5 and len(corr.errors_m) == 6
    assert corr.reasons and "does not follow" in corr.reasons[0]
