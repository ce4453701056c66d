"""analyze's model comparison (tiltx_mission.analysis.models): residuals by direction against
known offsets, the calibrated model against the arm it describes, the figure's data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.bench import Measured
from tiltx_mission.analysis.models import CALIBRATED, CC, by_slice, compare_models, residuals_figure, section_axes_u
from tiltx_mission.kinematics import ArmModel, sample_grid
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.messages import ArmConfig, BenchSample
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def _measured(tilt_deg: float, offset_fn, slices=(1, 2)) -> list[Measured]:  # type: ignore[no-untyped-def]
    model = ArmModel()
    out = []
    for k, s in enumerate(g for g in sample_grid(model, math.radians(tilt_deg), 0.0) if g.slice in slices):
        tip = np.asarray(s.tip_position_u, dtype=float)
        cfg = ArmConfig(tilt_rad=math.radians(tilt_deg), extension_m=0.0, kappa_per_m=float(s.kappa_per_m),
                        phi_rad=float(s.phi_rad))  # fmt: skip
        sample = BenchSample(
            t_start_s=10.0 * k, t_end_s=10.0 * k + 5, experiment="exp1", condition="propellers_off",
            slice=int(s.slice), point_id=str(s.point_id), repeat=1, tilt_deg=tilt_deg, extension_mm=0.0,
            throttle=0.0, commanded=cfg, model_tip_position_u_m=tuple(tip), model_tip_q_u=(1.0, 0.0, 0.0, 0.0),
            tendon_deltas_m=(0.0, 0.0, 0.0),
        )  # fmt: skip
        p = tip + offset_fn(cfg, tip)
        out.append(Measured(sample, np.array([10.0 * k + 1, 10.0 * k + 2]), np.array([p, p]), None))
    return out


def test_section_axes_are_right_handed_and_documented() -> None:
    ax = section_axes_u(np.array([0.0, math.pi / 2]), np.array([0.0, 0.0]))
    for r in ax:
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(r[0], r[2]), r[1], atol=1e-12)  # tangential = radial × axial
    np.testing.assert_allclose(ax[0, 2], [0, 0, -1], atol=1e-12)  # tilt 0: the arm hangs along −z
    np.testing.assert_allclose(ax[1, 2], [1, 0, 0], atol=1e-12)  # tilt 90: straight ahead
    np.testing.assert_allclose(ax[1, 0], [0, 0, 1], atol=1e-12)  # φ = 0 bends towards cable 1, up at 90°


@pytest.mark.parametrize(("tilt", "axis", "dom_u"), [(0.0, 2, "z"), (90.0, 2, "x"), (90.0, 0, None), (0.0, 1, "")])
def test_a_known_offset_shows_in_its_component(tilt: float, axis: int, dom_u: str | None) -> None:
    """An offset of 5 mm along one of the section's directions: that component's RMS is 5 mm, the
    others 0; in {U} the axial one is a single axis (radial and tangential turn with φ: at tilt 0
    they spread over x and y, at tilt 90 radial over z and y)."""
    d = 0.005

    def off(cfg: ArmConfig, _tip: np.ndarray) -> np.ndarray:
        return d * section_axes_u(np.array([cfg.tilt_rad]), np.array([cfg.phi_rad]))[0, axis]

    comp = compare_models(_measured(tilt, off), default_profile())
    assert comp.models == [CC]
    s = comp.overall[CC]
    expect = np.zeros(3)
    expect[axis] = 5.0
    np.testing.assert_allclose(s.rms_section_mm, expect, atol=1e-6)
    assert s.mean_mm == pytest.approx(5.0) and s.std_mm == pytest.approx(0.0, abs=1e-9)
    assert comp.dominant(CC)[1] == ("radial", "tangential", "axial")[axis]
    if dom_u:
        assert comp.dominant(CC)[0] == dom_u
        assert max(s.rms_u_mm) == pytest.approx(5.0)
    elif dom_u == "":  # tilt 0: all in the horizontal plane
        assert s.rms_u_mm[2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(np.sum(np.square(s.rms_u_mm)), 25.0)  # a rotation keeps the length
    assert [(r.slice, r.n_holds) for r in comp.rows] == [(1, 12), (2, 12)]


def test_calibrated_model_of_the_arm_itself_has_no_residual(tmp_path: Path) -> None:
    prof = default_profile()
    arm = PhysicalArm(prof)
    model = ArmModel(prof)

    def physical(cfg: ArmConfig, tip: np.ndarray) -> np.ndarray:
        q = model.config_to_motors(cfg.tilt_rad, cfg.extension_m, cfg.kappa_per_m, cfg.phi_rad)
        return arm.solve(q[None]).tip_u[0] - tip

    meas = _measured(90.0, physical, slices=(1, 2, 3, 4))
    cal = prof.model_copy(update={"calibrated": True})
    comp = compare_models(meas, prof, cal)
    assert comp.models == [CC, CALIBRATED]
    assert comp.overall[CALIBRATED].mean_mm < 1e-6
    cc = [r.models[CC].mean_mm for r in comp.rows]
    assert min(cc) > 80.0  # tilt 90 deg: the shipped arm sags (docs: ~160-170 mm)
    # the figure plots by_slice's RMS components, per model and slice
    data = residuals_figure(comp, str(tmp_path / "f.png"))
    assert (tmp_path / "f.png").stat().st_size > 1000
    assert data["slices"]["slice"] == [1.0, 2.0, 3.0, 4.0]
    per = by_slice(comp)
    for n in (CC, CALIBRATED):
        for j, c in enumerate(("radial", "tangential", "axial")):
            assert data[n][c] == pytest.approx([per[n][k].rms_section_mm[j] for k in (1, 2, 3, 4)])
    assert max(data[CALIBRATED]["z"]) < 1e-6
    # sag at tilt 90 deg: the tip falls (−z in {U}), i.e. z dominates in {U}
    assert comp.dominant(CC)[0] == "z"
    assert all(r < 0 for r in comp.residual_u_m[CC][:, 2])
