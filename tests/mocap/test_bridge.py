"""The vision bridge (tiltx_mission.mocap.bridge): Motive's axes to PX4's frames, covariance and
quality from the tracking, and the gate — every hostile case refused and counted, nothing sent
twice, tracking lost on time (fake clock: frames and idle ticks carry their own times)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.mocap.bridge import TrackingState, VisionBridge, VisionEstimate, VisionSink, local_from_mocap
from tiltx_mission.mocap.config import BodyMap, MocapConfig, VisionSettings
from tiltx_mission.mocap.natnet_client import FrameOfData, MocapFrame, RigidBodyData

pytestmark = pytest.mark.compute


class ListSink(VisionSink):
    def __init__(self) -> None:
        self.sent: list[VisionEstimate] = []
        self.fail = False

    def send(self, estimate: VisionEstimate) -> None:
        if self.fail:
            raise RuntimeError("link down")
        self.sent.append(estimate)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def cfg(up: str = "y", fwd: str = "+x", u_axes: str = "flu", **vision: object) -> MocapConfig:
    return MocapConfig(
        up_axis=up,  # type: ignore[arg-type]
        forward_axis=fwd,  # type: ignore[arg-type]
        u_axes=u_axes,  # type: ignore[arg-type]
        bodies=[BodyMap(frame="U", id=1), BodyMap(frame="E", id=5)],
        vision=VisionSettings(**vision),  # type: ignore[arg-type]
    )


def rb(p=(1.0, 1.0, 2.0), q=(1.0, 0.0, 0.0, 0.0), err=0.0005, valid=True, body_id=1) -> RigidBodyData:  # type: ignore[no-untyped-def]
    return RigidBodyData(body_id, tuple(p), tuple(q), err, valid)  # type: ignore[arg-type]


class Rig:
    def __init__(self, config: MocapConfig | None = None) -> None:
        self.clock = Clock()
        self.sink = ListSink()
        self.states: list[tuple[str, str]] = []
        self.bridge = VisionBridge(
            config or cfg(), self.sink, on_state=lambda s, r: self.states.append((s, r)), clock_mono=self.clock
        )
        self.n = 0

    def frame(self, *bodies: RigidBodyData, dt: float = 0.01, latency: float | None = 0.004, restarted=False) -> None:  # type: ignore[no-untyped-def]
        self.clock.t += dt
        self.n += 1
        data = FrameOfData(self.n, tuple(bodies), timestamp_s=self.clock.t)
        self.bridge.on_frame(MocapFrame(data, 1.7e9 + self.clock.t, self.clock.t, latency, restarted))

    def idle(self, dt: float) -> None:
        self.clock.t += dt
        self.bridge.on_idle(self.clock.t)


def test_y_up_motive_to_px4_frd() -> None:
    r = Rig()
    r.frame(rb(p=(1.0, 2.0, 3.0)))  # 2 m up, 1 m forward, 3 m to the right
    e = r.sink.sent[0]
    assert e.position_m == pytest.approx((1.0, 3.0, -2.0))
    assert qt.angle_between_rad(e.q_wxyz, (1, 0, 0, 0)) < 1e-9  # level, nose forward: identity FRD
    # turned −90° about Motive's up (y): the nose points to +z_M, PX4's right: yaw +90° (clockwise)
    r.frame(rb(p=(1.0, 2.0, 3.0), q=qt.from_axis_angle([0, 1, 0], -math.pi / 2)))
    yaw = r.sink.sent[1].q_wxyz
    assert qt.angle_between_rad(yaw, qt.from_axis_angle([0, 0, 1], math.pi / 2)) < 1e-9
    # pitched nose up by 10° (a positive FRD pitch): about Motive's left axis (−z for y-up, x forward)
    r.frame(rb(p=(1.0, 2.0, 3.0), q=qt.from_axis_angle([0, 0, -1], -math.radians(10))))
    pitch = r.sink.sent[2].q_wxyz
    assert qt.angle_between_rad(pitch, qt.from_axis_angle([0, 1, 0], math.radians(10))) < 1e-9


@pytest.mark.parametrize(
    ("up", "fwd", "u_axes"), [("z", "+x", "flu"), ("z", "-y", "frd"), ("y", "-z", "flu"), ("y", "+x", "frd")]
)
def test_axes_changes_agree_with_the_frames_module(up: str, fwd: str, u_axes: str) -> None:
    from tiltx_mission.mocap.frames import frame_axes_in_mocap

    config = cfg(up, fwd, u_axes)
    r = Rig(config)
    axes = frame_axes_in_mocap(config)  # the vehicle frame's axes in {M} when level, nose forward
    r.frame(rb(p=tuple(2.0 * axes[:, 0] + 1.5 * (axes[:, 2] if u_axes == "flu" else -axes[:, 2]))))
    e = r.sink.sent[0]
    assert e.position_m == pytest.approx((2.0, 0.0, -1.5), abs=1e-12)  # 2 m forward, 1.5 m up
    assert qt.angle_between_rad(e.q_wxyz, (1, 0, 0, 0)) < 1e-9
    r_lm = local_from_mocap(config)
    assert np.allclose(r_lm @ r_lm.T, np.eye(3)) and np.linalg.det(r_lm) == pytest.approx(1.0)


def test_covariance_quality_stamp_and_latency() -> None:
    r = Rig(
        cfg(position_std_min_m=0.002, attitude_std_min_rad=0.005, marker_radius_m=0.1, error_for_zero_quality_m=0.01)
    )
    r.frame(rb(err=0.0005), latency=0.004)
    r.frame(rb(err=0.004), latency=0.004)
    good, worse = r.sink.sent
    assert good.position_var_m2 == pytest.approx((0.002**2,) * 3)  # the floor
    assert good.attitude_var_rad2 == pytest.approx((0.005**2,) * 3)
    assert worse.position_var_m2 == pytest.approx((0.004**2,) * 3)
    assert worse.attitude_var_rad2 == pytest.approx((0.04**2,) * 3)
    assert (good.quality_percent, worse.quality_percent) == (95, 60)
    cov = worse.pose_covariance()
    assert len(cov) == 21 and [i for i, v in enumerate(cov) if v] == [0, 6, 11, 15, 18, 20]
    assert good.time_usec == pytest.approx((1.7e9 + 100.01 - 0.004) * 1e6, abs=2)  # arrival − Motive's latency
    st = r.bridge.status()
    assert st.state == TrackingState.tracking and st.sent == 2 and st.mean_error_mm == pytest.approx(4.0)
    assert st.latency_ms_p50 == pytest.approx(4.0) and st.motive_latency_ms == pytest.approx(4.0)


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        (rb(p=(math.nan, 1.0, 2.0)), "not_finite"),
        (rb(q=(math.inf, 0.0, 0.0, 0.0)), "not_finite"),
        (rb(q=(0.0, 0.0, 0.0, 0.0)), "bad_quaternion"),
        (rb(q=(0.9, 0.0, 0.0, 0.0)), "bad_quaternion"),
        (rb(p=(1e6, 1.0, 2.0)), "out_of_range"),
        (rb(p=(3.0, 1.0, 2.0)), "jump"),  # 2 m in 10 ms
        (rb(err=0.05), "poor_tracking"),
        (rb(err=math.nan), "not_finite"),
        (rb(valid=False), "untracked"),
        (rb(body_id=9), "no_body"),
    ],
)
def test_absurd_poses_are_never_sent(bad: RigidBodyData, reason: str) -> None:
    r = Rig()
    r.frame(rb())
    r.frame(bad)
    r.frame(rb(p=(1.001, 1.0, 2.0)))
    assert [e.frame_number for e in r.sink.sent] == [1, 3]
    assert r.bridge.status().refused == {reason: 1}
    assert all(math.isfinite(v) for e in r.sink.sent for v in (*e.position_m, *e.q_wxyz))


def test_tracking_is_lost_on_time_and_nothing_is_repeated_meanwhile() -> None:
    r = Rig(cfg(lost_after_s=0.1))
    for _ in range(5):
        r.frame(rb())
    assert r.states == [(TrackingState.tracking, "tracking")]
    r.idle(0.05)
    r.idle(0.04)  # 0.09 s: still tracking
    assert r.bridge.status().state == TrackingState.tracking
    r.idle(0.02)  # 0.11 s since the last pose: lost, and nothing was sent meanwhile
    assert r.states[-1][0] == TrackingState.lost and "no frame from Motive for 0.11 s" in r.states[-1][1]
    assert len(r.sink.sent) == 5
    for _ in range(30):  # occluded: Motive keeps streaming the body as untracked
        r.frame(rb(valid=False))
    assert len(r.sink.sent) == 5 and r.bridge.status().refused["untracked"] == 30
    r.frame(rb(p=(1.5, 1.0, 2.0)))  # back 0.42 s later, 0.5 m away: possible (10 m/s), a reset for EKF2
    assert len(r.sink.sent) == 6 and r.sink.sent[-1].reset_counter == 1 and r.sink.sent[0].reset_counter == 0


def test_after_a_loss_a_pose_farther_than_the_vehicle_could_fly_is_still_a_jump() -> None:
    r = Rig(cfg(lost_after_s=0.1, max_speed_m_s=10.0))
    r.frame(rb())
    r.idle(0.2)  # lost
    r.frame(rb(p=(6.0, 1.0, 2.0)))  # 5 m in 0.21 s: no vehicle flies that
    assert len(r.sink.sent) == 1 and r.bridge.status().refused["jump"] == 1
    r.idle(0.4)
    r.frame(rb(p=(6.0, 1.0, 2.0)))  # 5 m in 0.62 s at 10 m/s: it could have
    assert len(r.sink.sent) == 2 and r.sink.sent[-1].reset_counter == 1
    assert [s for s, _ in r.states] == [TrackingState.tracking, TrackingState.lost, TrackingState.tracking]


def test_untracked_frames_lose_tracking_with_their_reason() -> None:
    r = Rig(cfg(lost_after_s=0.1))
    r.frame(rb())
    for _ in range(15):
        r.frame(rb(valid=False))
    assert r.states[-1] == (TrackingState.lost, "Motive does not track the vehicle's rigid body")


def test_a_frozen_pose_stops_being_sent() -> None:
    r = Rig(cfg(frozen_after_s=0.5, lost_after_s=0.1))
    for _ in range(60):  # 0.6 s of a bit-identical pose under fresh frame numbers
        r.frame(rb(p=(1.0, 1.0, 2.0)))
    n = len(r.sink.sent)
    assert 49 <= n <= 51 and r.bridge.status().refused["frozen"] == 60 - n
    assert r.bridge.status().state == TrackingState.lost
    r.frame(rb(p=(1.0002, 1.0, 2.0)))  # moves again
    assert len(r.sink.sent) == n + 1 and r.sink.sent[-1].reset_counter == 1


def test_a_stream_restart_is_a_reset() -> None:
    r = Rig()
    r.frame(rb())
    r.frame(rb(p=(1.2, 1.0, 2.0)), restarted=True)  # Motive restarted: not a jump, a reset
    assert [e.reset_counter for e in r.sink.sent] == [0, 1]


def test_sink_errors_are_counted_and_the_next_frame_tried() -> None:
    r = Rig()
    r.sink.fail = True
    r.frame(rb())
    r.sink.fail = False
    r.frame(rb())
    st = r.bridge.status()
    assert st.sink_errors == 1 and st.sent == 1 and len(r.sink.sent) == 1


class FakeClient:
    """The two queries the bridge asks of a NatNet client (names, descriptions)."""

    def __init__(self, names: dict[int, str]) -> None:
        import threading

        self.names = names
        self.descriptions_received = threading.Event()
        self.descriptions_received.set()

    def add_listener(self, on_frame=None, on_idle=None) -> None:  # type: ignore[no-untyped-def]
        pass


@pytest.mark.parametrize(
    ("body", "names", "reason", "text"),
    [
        (BodyMap(frame="U", name="TiltX_UAV"), {1: "Wand", 2: "Drone2"}, "unknown_body",
         "Motive has no rigid body named 'TiltX_UAV' (it has: Drone2, Wand)"),
        (BodyMap(frame="U", name="TiltX_UAV", id=1), {1: "Wand"}, "wrong_body",
         "rigid body id 1 is 'Wand' in Motive, not 'TiltX_UAV'"),
    ],
)  # fmt: skip
def test_a_wrong_rigid_body_name_is_refused_with_the_names_motive_has(
    body: BodyMap, names: dict[int, str], reason: str, text: str
) -> None:
    config = MocapConfig(bodies=[body])
    r = Rig(config)
    r.bridge.attach(FakeClient(names))  # type: ignore[arg-type]
    r.frame(rb(body_id=1))
    assert r.sink.sent == [] and r.bridge.status().refused == {reason: 1}
    assert text in r.bridge.status().reason
    r.bridge.attach(FakeClient({7: "TiltX_UAV"}))  # type: ignore[arg-type]
    r.frame(rb(body_id=7))  # by name: found under its id
    assert len(r.sink.sent) == (1 if body.id is None else 0)


def test_a_config_without_the_vehicle_body_is_a_clear_error() -> None:
    from tiltx_mission.errors import UserError

    with pytest.raises(UserError, match=r"vision\.frame U has no rigid body"):
        VisionBridge(MocapConfig(bodies=[BodyMap(frame="E", id=5)]), ListSink())


def test_the_per_frame_transform_is_the_frames_modules_one() -> None:
    """The bridge's scalar per-frame transform against the frames module's batched one (random
    poses, every axes setup, a pivot offset and an explicit body-to-frame rotation)."""
    import numpy as np

    from tiltx_mission.mocap.frames import body_to_frame

    rng = np.random.default_rng(3)
    for up, fwd, u_axes in (("y", "+x", "flu"), ("z", "-y", "frd"), ("y", "-z", "frd"), ("z", "+x", "flu")):
        for q_bf in (None, tuple(qt.from_axis_angle((0.3, 1.0, 0.2), 0.7))):
            config = MocapConfig(
                up_axis=up, forward_axis=fwd, u_axes=u_axes,  # type: ignore[arg-type]
                bodies=[BodyMap(frame="U", id=1, offset_m=(0.01, -0.02, 0.03), q_body_frame=q_bf)],
            )  # fmt: skip
            r = Rig(config)
            for _ in range(20):
                p = tuple(rng.uniform(-3, 3, 3))
                q = tuple(qt.normalize(rng.normal(size=4)))
                pose = body_to_frame(config, config.bodies[0], 0.0, p, q, source="natnet")
                want_p = r.bridge.r_lm @ np.asarray(pose.position_m)
                want_q = qt.canonical(qt.from_matrix(r.bridge.r_lm @ qt.to_matrix(pose.q) @ r.bridge.r_u_b))
                e = r.bridge.estimate(rb(p=p, q=q), MocapFrame(FrameOfData(1, ()), 1.7e9, 1.0, None, False))
                assert e.position_m == pytest.approx(tuple(want_p), abs=1e-12)
                assert qt.angle_between_rad(e.q_wxyz, want_q) < 1e-9 and e.q_wxyz[0] >= 0
