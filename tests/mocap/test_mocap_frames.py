"""Axes conventions of the mocap import (the package docstring of tiltx_mission.mocap)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.frames import body_to_frame, frame_axes_in_mocap, frame_to_body, world_to_z_up

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def test_motive_y_up_to_flu() -> None:
    cfg = MocapConfig()  # y up, nose along +x, FLU
    # x_U = x_M, y_U (left) = −z_M, z_U (up) = +y_M
    np.testing.assert_array_equal(frame_axes_in_mocap(cfg), [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    # a rigid body created aligned with the world and not moved: the vehicle frame's up is Motive's +y
    pose = body_to_frame(cfg, BodyMap(frame="U", id=1), 0.0, (1.0, 2.0, 3.0), (1, 0, 0, 0), source="test")
    np.testing.assert_allclose(qt.rotate(pose.q, [0, 0, 1]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(qt.rotate(pose.q, [0, 1, 0]), [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(qt.rotate(pose.q, [1, 0, 0]), [1, 0, 0], atol=1e-15)
    # and it is R_x(−90°)
    assert qt.angle_between_rad(pose.q, qt.from_axis_angle([1, 0, 0], -math.pi / 2)) < 1e-12
    # world_to_z_up maps Motive's up (+y) to +z
    np.testing.assert_allclose(world_to_z_up(cfg) @ [0, 1, 0], [0, 0, 1], atol=1e-15)


@pytest.mark.parametrize(
    ("up", "fwd", "axes", "expected"),
    [
        ("z", "+x", "flu", np.eye(3)),
        ("z", "+x", "frd", np.diag([1.0, -1.0, -1.0])),
        ("y", "-z", "flu", [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]),
    ],
)
def test_other_axes(up: str, fwd: str, axes: str, expected: object) -> None:
    cfg = MocapConfig(up_axis=up, forward_axis=fwd, u_axes=axes)  # type: ignore[arg-type]
    m = frame_axes_in_mocap(cfg)
    np.testing.assert_allclose(m, expected, atol=1e-15)
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_forward_cannot_be_up() -> None:
    with pytest.raises(ValueError, match="cannot be the up axis"):
        MocapConfig(up_axis="y", forward_axis="-y")


def test_pivot_offset_and_round_trip() -> None:
    cfg = MocapConfig()
    body = BodyMap(frame="E", id=5, offset_m=(0.0, -0.01, 0.02))
    q_b = qt.normalize([0.8, 0.1, -0.5, 0.3])
    pose = body_to_frame(cfg, body, 1.0, (0.5, 1.0, -0.2), q_b, source="test")
    # the frame origin is the body origin plus the offset in body axes
    np.testing.assert_allclose(pose.position_m, np.array([0.5, 1.0, -0.2]) + qt.rotate(q_b, body.offset_m), atol=1e-15)
    p, q = frame_to_body(cfg, body, pose.position_m, pose.q)
    np.testing.assert_allclose(p, [0.5, 1.0, -0.2], atol=1e-14)
    assert qt.angle_between_rad(q, q_b) < 1e-7


def test_relative_pose_does_not_depend_on_the_world() -> None:
    # T_UE from mocap is the same whether Motive's world is y-up or z-up (the axes change cancels)
    from tiltx_mission.mocap.align import relative_track

    rng = np.random.default_rng(3)
    p_ue, q_ue = np.array([0.1, -0.05, -0.3]), qt.normalize(rng.normal(size=4))
    out = []
    for up in ("y", "z"):
        cfg = MocapConfig(up_axis=up)  # type: ignore[arg-type]
        # a vehicle yawed by 40° about the world's up, somewhere in the room
        c = frame_axes_in_mocap(cfg)
        q_mu = qt.multiply(qt.from_axis_angle(c[:, 2], math.radians(40)), qt.from_matrix(c))
        p_mu = np.array([1.0, 0.4, 2.0])
        p_me, q_me = qt.compose(p_mu, q_mu, p_ue, q_ue)
        poses = []
        for frame, (p, q) in (("U", (p_mu, q_mu)), ("E", (p_me, q_me))):
            body = BodyMap(frame=frame, id=1 if frame == "U" else 2)  # type: ignore[arg-type]
            pb, qb = frame_to_body(cfg, body, p, q)
            poses.append(body_to_frame(cfg, body, 0.0, pb, qb, source="test"))
        t, p, q = relative_track(poses)
        assert len(t) == 1
        np.testing.assert_allclose(p[0], p_ue, atol=1e-12)
        assert qt.angle_between_rad(q[0], q_ue) < 1e-7
        out.append(p[0])
    np.testing.assert_allclose(out[0], out[1], atol=1e-12)
