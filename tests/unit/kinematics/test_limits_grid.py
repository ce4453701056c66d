"""Limits (which limit, by how much), the stowed configuration, ArmConfig conversion, the sample grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltx_mission.errors import LimitError, UserError
from tiltx_mission.kinematics import ArmModel, StowedConfig, config_from_msg, config_to_msg, sample_grid
from tiltx_mission.messages import ArmConfig
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = ArmModel()
P = default_profile()


def test_limit_messages_say_which_and_by_how_much() -> None:
    assert M.limit_violations(0.5, 0.03, 2.0, 1.0) == []
    assert M.limit_violations(math.radians(95), 0.0, 0.0, 0.0) == ["tilt 95.0 deg above max 90.0 deg by 5.0 deg"]
    assert M.limit_violations(math.radians(-2), 0.0, 0.0, 0.0) == ["tilt -2.0 deg below min 0.0 deg by 2.0 deg"]
    assert M.limit_violations(0.0, 0.080, 0.0, 0.0) == ["extension 80.0 mm above max 75.0 mm by 5.0 mm"]
    assert M.limit_violations(0.0, -0.001, 0.0, 0.0) == ["extension -1.0 mm below min 0.0 mm by 1.0 mm"]
    msgs = M.limit_violations(0.0, 0.0, -8.0, 0.0)
    assert msgs == ["curvature |-8.000| 1/m above max 7.500 1/m by 0.500 1/m"]
    with pytest.raises(LimitError) as ei:
        M.check_limits(math.radians(95), 0.1, 0.0, 0.0)
    assert isinstance(ei.value, UserError)
    assert "tilt 95.0 deg above max 90.0 deg by 5.0 deg" in str(ei.value) and "extension 100.0 mm" in str(ei.value)
    assert "not a finite number" in M.limit_violations(math.nan, 0, 0, 0)[0]


def test_small_overruns_are_reported_and_rounding_passes() -> None:
    assert M.limit_violations(math.pi / 2 + 1e-12, 0.075 + 1e-12, 7.5 + 1e-12, 0.0) == []
    msg = M.limit_violations(math.radians(90.04), 0.0, 0.0, 0.0)[0]
    assert msg.startswith("tilt 90.0 deg above max 90.0 deg by 0.04")


def test_tendon_travel_limit() -> None:
    data = P.model_dump()
    data["limits"]["max_tendon_travel_mm"] = 50.0
    tight = ArmModel(type(P).model_validate(data))
    msgs = tight.limit_violations(0.0, 0.075, 0.0, 0.0)
    assert msgs == [f"tendon {i} travel |75.00| mm above max 50.00 mm by 25.00 mm" for i in (1, 2, 3)]
    assert not tight.within_limits(0.0, 0.075, 0.0, 0.0)
    assert tight.within_limits(0.0, 0.04, 0.0, 0.0)


def test_batched_limits_name_the_element() -> None:
    tilt = np.array([0.1, 0.2, 2.0])
    msgs = M.limit_violations(tilt, 0.0, 0.0, 0.0)
    assert len(msgs) == 1 and msgs[0].startswith("[2] tilt 114.6 deg above max 90.0 deg")
    assert M.within_limits(tilt, 0.0, 0.0, 0.0).tolist() == [True, True, False]


def test_stowed_and_messages() -> None:
    st = M.stowed
    assert isinstance(st, StowedConfig)
    assert st.as_tuple() == (0.0, 0.0, 0.0, 0.0)
    msg = st.to_msg()
    assert isinstance(msg, ArmConfig)
    m2 = config_to_msg(0.5, 0.01, 2.0, -1.0)
    assert config_from_msg(m2) == (0.5, 0.01, 2.0, -1.0)
    np.testing.assert_allclose(M.tip_position_u(*config_from_msg(m2)), M.tip_position_u(0.5, 0.01, 2.0, -1.0))


def test_sample_grid_slices_numbering_and_data() -> None:
    grid = sample_grid(M, 0.0, 0.075)
    assert len(grid) == 48
    assert [g.point_id for g in grid[:12]] == [f"P{i}" for i in range(13, 25)]
    assert grid[-1].point_id == "P60"
    assert {g.slice for g in grid} == {1, 2, 3, 4}
    kmax = P.limits.max_curvature_per_m
    for g in grid:
        assert g.kappa_per_m == pytest.approx(g.slice / 4 * kmax)
        assert g.phi_rad == pytest.approx(math.radians(30 * g.index))
        np.testing.assert_allclose(g.pose_u, M.fk(g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad))
        np.testing.assert_allclose(g.tendon_deltas_m, M.tendon_deltas(0.0, 0.075, g.kappa_per_m, g.phi_rad))
        np.testing.assert_allclose(g.motors_rad, M.config_to_motors(0.0, 0.075, g.kappa_per_m, g.phi_rad))
        assert M.limit_violations(g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad) == []
    # slices are rings at decreasing offsets along −z of {T} (slice 1 least bent, farthest out)
    t_frames = M.frames(0.0, 0.075, 0.0, 0.0)["T"]
    offsets = []
    for k in range(1, 5):
        ring = np.array([g.tip_position_u for g in grid if g.slice == k])
        local = (np.linalg.inv(t_frames) @ np.c_[ring, np.ones(12)].T).T[:, :3]
        assert np.ptp(local[:, 2]) < 1e-12  # one height per slice
        offsets.append(-local[0, 2])
        assert grid[12 * (k - 1)].offset_m == pytest.approx(-local[0, 2])
        radii = np.hypot(local[:, 0], local[:, 1])
        assert np.ptp(radii) < 1e-12 and radii[0] > 0
    assert offsets == sorted(offsets, reverse=True)
    assert offsets[0] == pytest.approx(0.1953, abs=1e-4)


def test_sample_grid_options() -> None:
    s1 = sample_grid(M, math.pi / 2, 0.0, slices=[1])
    assert [g.point_id for g in s1] == [f"P{i}" for i in range(13, 25)]
    with_ref = sample_grid(M, 0.0, 0.0, include_straight=True, slices=[1])
    assert [g.point_id for g in with_ref][:12] == [f"P{i}" for i in range(1, 13)]
    assert all(g.kappa_per_m == 0.0 for g in with_ref[:12])
    custom = sample_grid(M, 0.0, 0.0, bend_angles_rad=[0.2, 0.4])
    assert len(custom) == 24 and custom[0].kappa_per_m == pytest.approx(0.2 / M.length)
    d = s1[0].to_dict()
    assert d["point_id"] == "P13" and len(d["tip_position_u_m"]) == 3 and len(d["motors_rad"]) == 5
    with pytest.raises(LimitError):
        sample_grid(M, math.radians(120), 0.0)
    with pytest.raises(LimitError, match="curvature"):
        sample_grid(M, 0.0, 0.0, bend_angles_rad=[3.0])
