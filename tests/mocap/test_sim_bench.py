"""The emulated bench's motion capture (tiltx_mission.mocap.sim_bench): rigid bodies {U} and {E}
as Motive streams them, whose relative pose is the physical arm's tip; the truth for calibrated
profiles; the live tip track."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.align import relative_track
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.sim_bench import BENCH_POSITION_M, EmulatedMotive, TipTap, truth_profile
from tiltx_mission.profile import default_profile

CONFIGS = np.array([[0.0, 0.0, 0.0, 0.0], [0.3, 0.02, 3.0, 0.4], [math.pi / 2, 0.075, 5.0, -2.0]])


def _motors(model: ArmModel, c: np.ndarray) -> np.ndarray:
    return np.asarray(model.config_to_motors(c[:, 0], c[:, 1], c[:, 2], c[:, 3]))


def _bench(config: MocapConfig | None = None, noise: bool = False) -> EmulatedMotive:
    em = EmulatedMotive(default_profile(), lambda: None, time.monotonic, lambda _p: None, config=config)
    if not noise:
        em.noise_m = 0.0
    return em


@pytest.mark.parametrize(
    "config",
    [MocapConfig(), MocapConfig(up_axis="z", forward_axis="-y"), MocapConfig(u_axes="frd")],
    ids=["y-up", "z-up-nose-minus-y", "frd"],
)
def test_relative_pose_is_the_physical_tip(config: MocapConfig) -> None:
    em = _bench(config)
    model = ArmModel()
    q = _motors(model, CONFIGS)
    poses = em.poses([1.0, 1.1, 1.2], q)
    assert [p.frame for p in poses] == ["U", "E"] * 3 and {p.source for p in poses} == {"sim"}
    _, p, qq = relative_track(poses)
    st = PhysicalArm().solve(q)
    p_u = p if config.u_axes == "flu" else p @ np.diag([1.0, -1.0, -1.0])  # FRD_FROM_U is its own inverse
    np.testing.assert_allclose(p_u, st.tip_u, atol=1e-9)
    # {E} is the tip disc turned to the paper's {E}: at the physical arm's own (straight) pose the
    # orientation error to constant curvature is the tilt offset and the sag, not the φ twist
    cc = model.fk(CONFIGS[:, 0], CONFIGS[:, 1], CONFIGS[:, 2], CONFIGS[:, 3])
    if config.u_axes == "flu":
        ang = np.degrees([qt.angle_between_rad(qq[i], qt.from_matrix(cc[i, :3, :3])) for i in range(3)])
        assert ang[0] < 2.0  # straight, tilt 0: 1 deg tilt offset, a little sag
        assert ang[2] > 20.0  # bent at tilt 90 deg: the physical tip points elsewhere


def test_tip_frame_turns_with_phi_as_the_papers_e() -> None:
    """A (just not) straight arm commanded with φ = 1 rad: the paper's {E} turns by −φ about the
    backbone; the emulated {E} does too (disc frame · R_z(−φ), φ of the measured motors), so the
    orientation error stays small. (Exactly straight, the motors do not tell φ: the inverse maps
    give 0, as the sample grid's bent points never are.)"""
    em = _bench()
    model = ArmModel()
    c = np.array([[0.0, 0.0, 1e-6, 1.0]])
    _, _, qq = relative_track(em.poses([0.0], _motors(model, c)))
    cc = model.fk(0.0, 0.0, 1e-6, 1.0)
    assert np.degrees(qt.angle_between_rad(qq[0], qt.from_matrix(cc[:3, :3]))) < 2.0
    disc = model.disc_pose_u(0.0, 0.0, 0.0, 1.0)  # the twist-free disc: 1 rad (57 deg) away
    assert np.degrees(qt.angle_between_rad(qq[0], qt.from_matrix(disc[:3, :3]))) > 50.0


def test_vehicle_body_sits_level_on_the_bench_in_motive_y_up() -> None:
    em = _bench()
    poses = em.poses([0.0], _motors(ArmModel(), CONFIGS[:1]))
    u = poses[0]
    np.testing.assert_allclose(u.position_m, BENCH_POSITION_M)
    r = qt.to_matrix(u.q)
    np.testing.assert_allclose(r[:, 2], [0.0, 1.0, 0.0], atol=1e-12)  # {U}'s z is Motive's up (y)
    np.testing.assert_allclose(r[:, 0], [1.0, 0.0, 0.0], atol=1e-12)  # nose along +x
    # the straight arm at tilt 0 hangs: the tip is below the hub in Motive's y
    assert poses[1].position_m[1] < BENCH_POSITION_M[1] - 0.3


def test_noise_is_the_profiles_and_unbiased() -> None:
    em = _bench(noise=True)
    assert em.noise_m == pytest.approx(default_profile().sim_arm.mocap_noise_mm * 1e-3)
    q = np.repeat(_motors(ArmModel(), CONFIGS[1:2]), 400, axis=0)
    _, p, _ = relative_track(em.poses(list(np.arange(400) * 0.01), q))
    exact = PhysicalArm().solve(q[:1]).tip_u[0]
    d = p - exact
    # two bodies, each 0.2 mm per axis: the relative position scatters by 0.2·√2 mm per axis
    np.testing.assert_allclose(d.std(axis=0), 0.2e-3 * math.sqrt(2), rtol=0.15)
    assert np.all(np.abs(d.mean(axis=0)) < 4 * 0.2e-3 * math.sqrt(2) / math.sqrt(400))
    assert em.bench.configurations == 1  # an arm at rest is solved once


def test_calibrated_profile_is_measured_against_the_shipped_arm() -> None:
    p = default_profile()
    cal = p.model_copy(
        update={
            "calibrated": True,
            "sim_arm": p.sim_arm.model_copy(update={"backbone_ei_n_mm2": 9999.0}),
        }
    )
    assert truth_profile(cal) is default_profile()
    other = p.model_copy(update={"sim_arm": p.sim_arm.model_copy(update={"backbone_ei_n_mm2": 9999.0})})
    assert truth_profile(other) is other  # an uncalibrated profile's sim_arm is the simulated arm


def test_thread_samples_the_motors_and_batches() -> None:
    model = ArmModel()
    q = _motors(model, CONFIGS[1:2])[0]
    got: list[list[MocapPose]] = []
    done = threading.Event()

    def sink(poses: list[MocapPose]) -> None:
        got.append(list(poses))
        if sum(len(b) for b in got) >= 20:
            done.set()

    em = EmulatedMotive(default_profile(), lambda: q, time.monotonic, sink, rate_hz=50.0, batch_s=0.1)
    em.start()
    try:
        assert done.wait(10.0)
    finally:
        em.stop()
    assert em.errors == 0
    assert all(len(b) % 2 == 0 for b in got)  # U and E per frame
    ts = [p.t_s for b in got for p in b if p.frame == "E"]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)


def test_tip_tap_pairs_u_and_e() -> None:
    tap = TipTap()
    em = _bench()
    tap.add_all(em.poses([1.0, 2.0], _motors(ArmModel(), CONFIGS[1:])))
    t, p = tap.since(1.5)
    assert list(t) == [2.0]
    np.testing.assert_allclose(p[0], PhysicalArm().solve(_motors(ArmModel(), CONFIGS[2:])).tip_u[0], atol=1e-9)
    tap.add(MocapPose(t_s=3.0, frame="E", position_m=(0, 0, 0), q=(1, 0, 0, 0)))  # no U within 5 ms
    assert len(tap.since(2.5)[0]) == 0
