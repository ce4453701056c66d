"""The arm drawing: the forward kinematics behind it, the canvas, and the wall in the body frame."""

from __future__ import annotations

import itertools
import math

import pytest
from dash_helpers import MutableClock, arm_state, mission_state, vehicle_state

from tiltx_mission.dashboard import widgets
from tiltx_mission.dashboard.drawing import (
    BrailleCanvas,
    backbone_points_u,
    draw_views,
    drawing_key,
    view_boxes,
    wall_in_body,
)
from tiltx_mission.dashboard.model import DashboardModel
from tiltx_mission.messages import ArmConfig, MissionProgress, RunState, VehicleState
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

P = default_profile()
G = P.geometry
HX, HY, HZ = G.hinge_offset.m
L = G.section_length_m


def cfg(tilt_deg=0.0, ext_mm=0.0, kappa=0.0, phi_deg=0.0) -> ArmConfig:
    return ArmConfig(
        tilt_rad=math.radians(tilt_deg), extension_m=ext_mm / 1000, kappa_per_m=kappa, phi_rad=math.radians(phi_deg)
    )


def test_straight_arm_hangs_down_at_tilt_0_and_points_forward_at_tilt_90():
    down = backbone_points_u(P, cfg(0, 75), 8)
    assert down[0] == pytest.approx((HX, HY, -HZ))
    assert down[-1] == pytest.approx((HX, HY, -HZ - G.s_m - 0.075 - L))
    fwd = backbone_points_u(P, cfg(90, 0), 8)
    assert fwd[-1] == pytest.approx((HX + G.s_m + L, HY, -HZ), abs=1e-12)


def test_bent_section_keeps_its_arc_length_and_chord():
    pts = backbone_points_u(P, cfg(30, 40, kappa=6.0, phi_deg=45), 400)
    arc = sum(math.dist(a, b) for a, b in itertools.pairwise(pts[1:]))
    assert arc == pytest.approx(L, rel=1e-4)
    chord = math.dist(pts[1], pts[-1])
    assert chord == pytest.approx(2 * math.sin(6.0 * L / 2) / 6.0, rel=1e-9)
    # bending plane φ = 45°: at tilt 0 the tip leaves the hinge's vertical line along +x and +y equally
    pts0 = backbone_points_u(P, cfg(0, 0, kappa=6.0, phi_deg=45), 20)
    dx, dy = pts0[-1][0] - HX, pts0[-1][1] - HY
    assert dx > 0 and dx == pytest.approx(dy)


def test_no_jump_across_zero_curvature():
    a = backbone_points_u(P, cfg(45, 20, kappa=1e-9, phi_deg=10), 10)[-1]
    b = backbone_points_u(P, cfg(45, 20, kappa=0.0, phi_deg=10), 10)[-1]
    c = backbone_points_u(P, cfg(45, 20, kappa=-1e-9, phi_deg=10), 10)[-1]
    assert math.dist(a, b) < 1e-9 and math.dist(b, c) < 1e-9


def test_drawing_is_the_kinematics_models_backbone():
    from tiltx_mission.kinematics import ArmModel

    model = ArmModel(P)
    for c in (cfg(0, 0), cfg(90, 75, 3.0, 30), cfg(45, 10, -4.0, 200)):
        ours = backbone_points_u(P, c, 12)
        theirs = model.backbone_points_u(c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad, 14)
        assert len(theirs) == len(ours)
        for p, q in zip(ours, theirs, strict=True):
            assert math.dist(p, tuple(q)) < 1e-12, (c, p, q)


def test_braille_canvas_dots_lines_and_markers():
    c = BrailleCanvas(3, 2)
    c.dot(0, 0)
    c.dot(1, 3)
    assert c.lines()[0][0] == chr(0x2800 + 0x01 + 0x80)
    c.line(0, 7, 5, 7)
    assert c.lines()[1] == chr(0x2800 + 0x40 + 0x80) * 3
    c.char(4.5, 0.5, "●")
    c.dot(-1, 100)  # outside: ignored
    assert c.lines()[0] == chr(0x2800 + 0x81) + " ●"


def test_draw_views_fills_exactly_the_given_cells_and_marks_the_tip():
    text = draw_views(P, 40, 8, cfg(90, 75), tip_u=None)
    lines = text.plain.split("\n")
    assert len(lines) == 8 and all(len(line) == 40 for line in lines)
    assert text.plain.count("●") == 2  # side and top view
    assert "no arm data" in draw_views(P, 40, 8, None).plain


def test_tip_marker_moves_with_tilt_in_the_side_view():
    def tip_cell(c: ArmConfig) -> tuple[int, int]:
        lines = draw_views(P, 60, 12, c).plain.split("\n")
        for r, line in enumerate(lines):
            col = line.find("●")
            if 0 <= col < 29:  # the side view is the left half
                return r, col
        raise AssertionError("no tip in the side view")

    r0, c0 = tip_cell(cfg(0, 75))
    r90, c90 = tip_cell(cfg(90, 75))
    assert r90 < r0  # tilting up raises the tip (screen rows grow downwards)
    assert c90 > c0  # and moves it forward (to the right)


def test_views_cover_full_reach_and_the_propellers():
    side, top = view_boxes(P)
    reach = HX + G.s_m + G.extension_range_m[1] + L
    assert side.a1 >= reach and top.a1 >= reach
    assert side.b0 <= -(HZ + G.s_m + G.extension_range_m[1] + L)
    assert top.b1 >= P.airframe.propeller_tip_radius_m * math.sin(math.radians(45))


def test_wall_lands_in_the_body_frame_by_position_and_yaw():
    wall = {"target_ned_m": [0.0, 5.5, -2.0], "direction_ned": [0.0, 1.0, 0.0], "hover_ned_m": [0, 5, -2], "yaw_rad": 0}
    m = MissionProgress(t_s=0, mission="m", state=RunState.running, wall=wall)
    # facing east (yaw 90°) at (0, 5, -2): the target is 0.5 m straight ahead, at the same height
    v = VehicleState(t_s=0, position_ned_m=(0.0, 5.0, -2.0), yaw_rad=math.pi / 2)
    w = wall_in_body(m, v)
    assert w is not None
    assert w.point_u == pytest.approx((0.5, 0.0, 0.0), abs=1e-12)
    assert w.direction_u == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    # without a vehicle pose, the planned hover pose is used (yaw 0: the target is to the right, −y in {U})
    w2 = wall_in_body(m, None)
    assert w2 is not None and w2.point_u == pytest.approx((0.0, -0.5, 0.0), abs=1e-12)
    assert wall_in_body(MissionProgress(t_s=0, mission="m", state=RunState.running, wall={"bad": 1}), v) is None
    assert wall_in_body(None, v) is None


def test_wall_is_drawn_in_both_views():
    wall = {"target_ned_m": [0.55, 0.0, 0.0], "direction_ned": [1.0, 0.0, 0.0], "hover_ned_m": [0, 0, 0], "yaw_rad": 0}
    m = MissionProgress(t_s=0, mission="m", state=RunState.running, wall=wall)
    plain = draw_views(P, 60, 12, cfg(90, 75), wall=wall_in_body(m, None)).plain
    assert plain.count("×") == 2


def test_drawing_panel_makes_its_arguments_once_per_redraw_and_anew_for_a_new_part(monkeypatch):
    """The panel's key and its drawing come from one set of arguments (the wall in {U} is worked
    out once for both); a part the model replaces (the vehicle moved, the arm moved) is drawn anew."""
    calls = []

    def counted(mission, vehicle):
        calls.append((mission, vehicle))
        return wall_in_body(mission, vehicle)

    monkeypatch.setattr(widgets, "wall_in_body", counted)
    panel = widgets.DrawingPanel(P)
    model = DashboardModel(MutableClock())
    model.mission, model.vehicle, model.manipulator = mission_state(), vehicle_state(), arm_state()

    def expected() -> tuple[object, object]:
        m = model.manipulator
        assert m is not None
        args = dict(commanded=m.commanded, tip_u=m.tip_position_u_m, wall=wall_in_body(model.mission, model.vehicle))
        return drawing_key(P, 36, 6, m.measured, **args), draw_views(P, 36, 6, m.measured, **args)

    key, drawn = panel.key(model), panel.build(model)
    assert (key, drawn) == expected()
    assert len(calls) == 1
    # the vehicle 0.1 m nearer the wall: the wall moves in {U}
    model.vehicle = vehicle_state(position_ned_m=(5.08, 0.03, -2.01))
    key2, drawn2 = panel.key(model), panel.build(model)
    assert (key2, drawn2) == expected()
    assert key2 != key and drawn2 != drawn
    assert len(calls) == 2
    # the arm retracted
    model.manipulator = arm_state(measured=cfg(90, 0), commanded=cfg(90, 0))
    key3, drawn3 = panel.key(model), panel.build(model)
    assert (key3, drawn3) == expected()
    assert key3 != key2 and drawn3 != drawn2
