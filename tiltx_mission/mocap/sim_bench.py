"""The emulated bench's motion capture: Motive as it would see the simulated physical arm.

On a simulated run (built-in vehicle and servo emulator) of a bench mission, the arm the
emulator drives is the **physical arm** (:class:`~tiltx_mission.kinematics.physical.PhysicalArm`),
not the constant-curvature model: :class:`EmulatedMotive` samples the controller's measured motor
angles at ``rate_hz`` (mission time, at most 60 Hz of wall time), solves the physical arm's
statics for them in batches on its own thread (every ``batch_s`` of wall time; identical angles —
an arm at rest — are solved once, and every solve is warm-started from the last one) and emits
the rigid bodies {U} and {E} as Motive would stream them:

* the vehicle's body {U} sits still on the bench at ``bench_position_m`` in Motive's world {M}
  (y up by default), level, its nose along the config's ``forward_axis``;
* the tip body {E} at ``T_ME = T_MU · T_UE``, T_UE the physical tip pose: position
  ``ArmState.tip_u``; orientation the tip disc's, turned to the paper's {E} (``R_disc · R_z(−φ)``,
  φ of the measured configuration, as the bench samples' model poses are);
* each body's pose is taken back to its rigid body's (``frame_to_body``: the axes change and
  pivot offsets of the config), given Gaussian position noise (``sim_arm.mocap_noise_mm`` per
  axis, per body) and ingested exactly as live NatNet poses are (``body_to_frame``),
  ``source: sim``.

The truth is the profile the run was given **unless it is a calibrated profile** (one written
by ``tiltx-mission calibrate``, whose ``sim_arm`` is the model identified from data, not an arm):
then the shipped default profile's ``sim_arm`` is the arm — so a calibration can be tested in a
loop, the controller running the calibrated profile against the arm it was identified on.

:class:`TipTap` keeps the recent relative tip track ``p_UE(t)`` of any pose stream (this one, or
live NatNet through :func:`tee_sink`) for the closed-loop tip correction.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.kinematics.tip import is_calibrated
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.frames import body_to_frame, frame_axes_in_mocap, frame_to_body
from tiltx_mission.profile import HardwareProfile, default_profile

log = logging.getLogger(__name__)
F64 = NDArray[np.float64]
PoseSink = Callable[[Sequence[MocapPose]], None]
BENCH_POSITION_M = (1.2, 0.95, -0.6)
"""Where the vehicle sits on the bench in Motive's world (hub height 0.95 m, y up)."""
PAIR_WINDOW_S = 0.005


def truth_profile(profile: HardwareProfile) -> HardwareProfile:
    """The arm the emulated bench measures: the run's profile, or the shipped default for a
    calibrated one."""
    return default_profile() if is_calibrated(profile) else profile


def _rz(phi: F64) -> F64:
    c, s = np.cos(phi), np.sin(phi)
    r = np.zeros((*phi.shape, 3, 3))
    r[..., 0, 0] = c
    r[..., 0, 1] = -s
    r[..., 1, 0] = s
    r[..., 1, 1] = c
    r[..., 2, 2] = 1.0
    return r


class BenchArm:
    """The physical arm's pose T_UE for measured motor angles, batched and warm-started."""

    def __init__(self, run_profile: HardwareProfile, truth: HardwareProfile | None = None) -> None:
        self.truth = truth if truth is not None else truth_profile(run_profile)
        self.arm = PhysicalArm(self.truth)
        self.run_model = ArmModel(run_profile)
        self._guess: F64 | None = None
        self.solves = 0
        self.configurations = 0

    def poses_u(self, motors: F64) -> tuple[F64, F64]:
        """(positions (n, 3), rotations (n, 3, 3)) of the paper's {E} in {U} for motor angles (n, 5)."""
        q = np.asarray(motors, dtype=float).reshape(-1, 5)
        uq, inv = np.unique(q, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        guess = None if self._guess is None else np.repeat(self._guess[None], len(uq), axis=0)
        st = self.arm.solve(uq, guess=guess)
        if guess is not None and not st.converged.all():
            st = self.arm.solve(uq)
        self._guess = st.curvature[-1].copy()
        self.solves += 1
        self.configurations += len(uq)
        _, _, _, phi = self.run_model.motors_to_config(uq)
        rot = st.disc_r_u @ _rz(-np.asarray(phi, dtype=float))
        return st.tip_u[inv], rot[inv]


class EmulatedMotive:
    """Samples ``read_motors()`` (the controller's measured motor angles, or None) and emits
    {U} and {E} poses through ``sink`` (a list per batch, on this object's thread)."""

    def __init__(
        self,
        run_profile: HardwareProfile,
        read_motors: Callable[[], F64 | None],
        clock: Callable[[], float],
        sink: PoseSink,
        *,
        config: MocapConfig | None = None,
        rate_hz: float = 30.0,
        time_scale: float = 1.0,
        batch_s: float = 0.2,
        bench_position_m: tuple[float, float, float] = BENCH_POSITION_M,
        seed: int = 0,
    ) -> None:
        self.bench = BenchArm(run_profile)
        self.config = config or MocapConfig()
        self.read_motors = read_motors
        self.clock = clock
        self.sink = sink
        self.rate_hz = rate_hz
        self.period_wall_s = max(1.0 / (rate_hz * time_scale), 1.0 / 60.0)
        self.batch_s = batch_s
        self.noise_m = self.bench.truth.sim_arm.mocap_noise_mm * 1e-3
        self.rng = np.random.default_rng(seed)
        self.bodies: dict[str, BodyMap] = {b.frame: b for b in self.config.bodies}
        for f in ("U", "E"):
            if f not in self.bodies:
                self.bodies[f] = BodyMap(frame=f, name=f)
        # {U} (x forward, y left, z up) in {M}: level, nose along forward_axis; the frames' own
        # axes (u_axes: frd turns every paper frame by FRD_FROM_U)
        self.r_mu = frame_axes_in_mocap(self.config.model_copy(update={"u_axes": "flu"}))
        self.f_axes = np.eye(3) if self.config.u_axes == "flu" else np.diag([1.0, -1.0, -1.0])
        self.q_mu = qt.from_matrix(self.r_mu @ self.f_axes)
        self.p_mu = np.asarray(bench_position_m, dtype=float)
        self.frames = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emulated-motive", daemon=True)

    # -- one batch (also used directly by tests and benchmarks)
    def poses(self, t_s: Sequence[float], motors: F64) -> list[MocapPose]:
        """The {U} and {E} MocapPoses of frames at times ``t_s`` with motor angles (n, 5)."""
        p_ue, r_ue = self.bench.poses_u(motors)
        out: list[MocapPose] = []
        for i, t in enumerate(t_s):
            p_me = self.p_mu + self.r_mu @ p_ue[i]
            q_me = qt.from_matrix(self.r_mu @ r_ue[i] @ self.f_axes)
            for frame, p, q in (("U", self.p_mu, self.q_mu), ("E", p_me, q_me)):
                body = self.bodies[frame]
                pb, qb = frame_to_body(self.config, body, p, q)
                pb = pb + self.rng.normal(scale=self.noise_m, size=3) if self.noise_m > 0 else pb
                out.append(body_to_frame(self.config, body, t, pb, qb, source="sim"))
        self.frames += len(t_s)
        return out

    # -- thread
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        times: list[float] = []
        motors: list[F64] = []
        last_flush = time.monotonic()
        while not self._stop.wait(self.period_wall_s):
            try:
                q = self.read_motors()
                if q is not None:
                    times.append(self.clock())
                    motors.append(np.asarray(q, dtype=float))
                now = time.monotonic()
                if times and now - last_flush >= self.batch_s:
                    last_flush = now
                    batch_t, batch_q = times, np.array(motors)
                    times, motors = [], []
                    self.sink(self.poses(batch_t, batch_q))
            except Exception:  # the emulated Motive must not take the run down; the log shows the gap
                self.errors += 1
                log.exception("emulated motion capture failed")
        if times:
            try:
                self.sink(self.poses(times, np.array(motors)))
            except Exception:
                self.errors += 1
                log.exception("emulated motion capture failed")


def log_batch_sink(writer: Any) -> PoseSink:
    """Write a batch of poses to ``/mocap/poses`` of a flight log, flushing once per batch."""

    def sink(poses: Sequence[MocapPose]) -> None:
        for i, pose in enumerate(poses):
            writer.write("/mocap/poses", pose, flush=i == len(poses) - 1)

    return sink


class TipTap:
    """The recent tip track ``p_UE(t)`` (mocap {E} relative to mocap {U}) of a pose stream,
    thread-safe: feed it every pose (:meth:`add`), read it with :meth:`since`."""

    def __init__(self, maxlen: int = 4096) -> None:
        self._lock = threading.Lock()
        self._u: tuple[float, F64, F64] | None = None
        self._track: collections.deque[tuple[float, F64]] = collections.deque(maxlen=maxlen)

    def add(self, pose: MocapPose) -> None:
        if not pose.tracking_valid:
            return
        p = np.asarray(pose.position_m, dtype=float)
        q = np.asarray(pose.q, dtype=float)
        with self._lock:
            if pose.frame == "U":
                self._u = (pose.t_s, p, q)
            elif pose.frame == "E" and self._u is not None:
                t_u, p_u, q_u = self._u
                if abs(pose.t_s - t_u) <= PAIR_WINDOW_S:
                    p_ue, _ = qt.relative_pose(p_u, q_u, p, q)
                    self._track.append((pose.t_s, np.asarray(p_ue, dtype=float)))

    def add_all(self, poses: Sequence[MocapPose]) -> None:
        for p in poses:
            self.add(p)

    def since(self, t0_s: float) -> tuple[F64, F64]:
        """(times (n,), tip positions (n, 3) in {U}) of the frames at or after ``t0_s``."""
        with self._lock:
            rows = [(t, p) for t, p in self._track if t >= t0_s]
        if not rows:
            return np.zeros(0), np.zeros((0, 3))
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


def tee_sink(*sinks: Callable[[MocapPose], None]) -> Callable[[MocapPose], None]:
    """One pose sink feeding several (e.g. the flight log and a :class:`TipTap`)."""

    def sink(pose: MocapPose) -> None:
        for s in sinks:
            s(pose)

    return sink


__all__ = [
    "BENCH_POSITION_M",
    "BenchArm",
    "EmulatedMotive",
    "TipTap",
    "log_batch_sink",
    "tee_sink",
    "truth_profile",
]
