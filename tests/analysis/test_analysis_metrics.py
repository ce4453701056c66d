"""The paper's metrics recover errors known by construction (eq pos_error, pos_mean, pos_std)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analysis_synth import PH1, PH2, TH1, TH2, A, B, C, D, build

from tiltx_mission.analysis.bench import analyze, measurements_from_track
from tiltx_mission.analysis.metrics import mean_std, orientation_errors_rad, position_errors_m

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def test_position_errors_and_population_std() -> None:
    ref = np.array([0.1, -0.2, 0.3])
    dirs = np.array([[1, 0, 0], [0, -1, 0], [0, 0, 1], [0.6, 0.8, 0]])
    mags = np.array([0.001, 0.002, 0.003, 0.006])
    e = position_errors_m(ref + dirs * mags[:, None], ref)
    np.testing.assert_allclose(e, mags, atol=1e-15)
    st = mean_std(e)
    assert st.n == 4
    assert st.mean == pytest.approx(0.003, abs=1e-15)
    # population σ (1/N): sqrt(((−2)² + (−1)² + 0² + 3²)/4) mm = sqrt(3.5) mm; the sample σ would be sqrt(14/3)
    assert st.std == pytest.approx(math.sqrt(3.5) * 1e-3, abs=1e-15)


def test_mean_std_of_nothing_is_nan() -> None:
    st = mean_std([])
    assert st.n == 0 and math.isnan(st.mean) and math.isnan(st.std)


def test_orientation_errors() -> None:
    ref = np.array([1.0, 0, 0, 0])
    q = np.array([[math.cos(0.01), math.sin(0.01), 0, 0], [-math.cos(0.02), 0, -math.sin(0.02), 0]])
    np.testing.assert_allclose(orientation_errors_rad(q, ref), [0.02, 0.04], atol=1e-14)


@pytest.fixture(scope="module")
def results():  # type: ignore[no-untyped-def]
    s = build()
    t = np.array(s.track_t)
    m = measurements_from_track(s.samples, t, np.array(s.track_p), np.array(s.track_q))
    return analyze(m, source="synthetic")


def test_exp1_slices_against_the_model(results) -> None:  # type: ignore[no-untyped-def]
    rows = [g for g in results.slices if g.condition == "propellers_off"]
    assert len(rows) == 4  # 2 cases x 2 slices
    for g in rows:
        assert g.reference == "model"
        assert g.position.n == 3 * 2 * 4  # 3 points x 2 repeats x 4 measurements
        assert g.n_points == 3 and g.n_holds == 6
        assert g.position.mean == pytest.approx((A + B) / 2, abs=1e-12)
        assert g.position.std == pytest.approx(abs(A - B) / 2, abs=1e-12)
        assert g.orientation_rad.mean == pytest.approx((TH1 + TH2) / 2, abs=1e-9)
        assert g.orientation_rad.std == pytest.approx(abs(TH1 - TH2) / 2, abs=1e-9)


def test_downwash_points_against_the_propellers_off_mean(results) -> None:  # type: ignore[no-untyped-def]
    rows = [g for g in results.points if g.condition != "propellers_off"]
    assert {g.condition for g in rows} == {"free", "wall"}
    assert len(rows) == 6
    for g in rows:
        assert g.reference == "propellers_off_mean"
        assert g.position.n == 2 * 4
        assert g.position.mean == pytest.approx((C + D) / 2, abs=1e-12)
        assert g.position.std == pytest.approx(abs(C - D) / 2, abs=1e-12)
        assert g.orientation_rad.mean == pytest.approx((PH1 + PH2) / 2, abs=1e-9)
        assert g.orientation_rad.std == pytest.approx(abs(PH1 - PH2) / 2, abs=1e-9)
    assert not results.notes


def test_settle_skips_the_start_of_each_hold() -> None:
    s = build()
    m = measurements_from_track(s.samples, np.array(s.track_t), np.array(s.track_p), None, settle_s=1.5)
    assert all(len(x.t_s) == 3 for x in m)
    # without quaternions there is no orientation metric
    r = analyze(m)
    assert all(g.orientation_rad.n == 0 for g in r.slices)


def test_a_downwash_point_without_baseline_is_reported() -> None:
    s = build()
    keep = [x for x in s.samples if not (x.condition == "propellers_off" and x.tilt_deg == 90.0)]
    m = measurements_from_track(keep, np.array(s.track_t), np.array(s.track_p), np.array(s.track_q))
    r = analyze(m)
    assert not [g for g in r.points if g.condition == "wall"]
    assert len(r.notes) == 3 and all("no propellers-off baseline" in n and "wall" in n for n in r.notes)
