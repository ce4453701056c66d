"""The vision bridge: the vehicle's motion-capture pose to PX4 as external vision.

Motive streams the vehicle's rigid body (the body mapped to ``vision.frame``, default {U});
every new frame of it that passes the gate below is turned into PX4's frames and sent through a
:class:`VisionSink`. The real sink is MAVSDK's Mocap plugin (:class:`MavsdkVisionSink`), given
the connected MAVSDK ``System``: the bridge holds only that connection, as a MAVSDK plugin does.

What PX4 takes, checked in its source (PX4-Autopilot main 02e73e3b6f) and with MAVSDK 4.1
(which MAVLink each call puts on the wire, captured in tests/mocap/test_bridge_mavsdk.py):

* **VISION_POSITION_ESTIMATE by default, ODOMETRY (VISION, LOCAL_FRD) on request** (``vision.message``).
  PX4's ``mavlink_receiver`` publishes VISION_POSITION_ESTIMATE, and ODOMETRY with
  ``estimator_type`` VISION, VIO, NAIVE or UNKNOWN, to ``vehicle_visual_odometry`` — the topic
  EKF2 fuses (``EKF2::UpdateExtVisionSample``). ODOMETRY with estimator MOCAP, and ATT_POS_MOCAP,
  go to ``vehicle_mocap_odometry``, which EKF2 never reads (only LPE and the Q attitude estimator
  do): MAVSDK's ``set_attitude_position_mocap`` and its Odometry's default-looking
  ``MavEstimatorType.MOCAP`` feed nothing on a stock PX4.
* **Which frame: the heading.** A VISION_POSITION_ESTIMATE is a NED pose (``POSE_FRAME_NED``); an
  ODOMETRY can say LOCAL_FRD (MAVSDK's Odometry offers only ``MOCAP_NED``, 14, whose position
  PX4's receiver leaves NaN, and ``LOCAL_FRD``, 20). EKF2 starts EV yaw fusion on an FRD pose with
  ``yaw_align`` *false* (``ev_yaw_control.cpp``: the frame's heading is not north's), and without
  ``yaw_align`` it publishes no global position (``EKF2::PublishGlobalPosition``) and commander
  refuses to arm ("heading estimate not stable", ``pre_flt_fail_innov_heading``) — seen on PX4
  SITL main 02e73e3b6f with GNSS and the magnetometer off: a GPS-less indoor PX4 fed FRD never
  becomes flyable. On a NED pose EKF2 resets its heading to the EV yaw and sets ``yaw_align``:
  the arena's x (``forward_axis``) becomes PX4's north, which indoors (no GNSS, no magnetometer,
  ``EKF2_MAG_TYPE`` 5) nothing contradicts. So the bridge sends VISION_POSITION_ESTIMATE (roll,
  pitch, yaw of the attitude, z-y-x as PX4's ``Eulerf``); ODOMETRY/LOCAL_FRD (which carries a
  ``quality``) is for a vehicle with another heading source, whose EKF2 rotates the FRD pose into
  its own frame. No velocity is sent (not measured).
* **Covariance and quality.** PX4 reads the diagonal (x, y, z, roll, pitch, yaw at indices 0,
  6, 11, 15, 18, 20 of the 21-element upper triangle) and, with ``EKF2_EV_NOISE_MD`` 0, bounds it
  below by ``EKF2_EVP_NOISE`` / ``EKF2_EVA_NOISE``. From Motive's mean marker error e of the body:
  position σ = max(``position_std_min_m``, e), attitude σ = max(``attitude_std_min_rad``,
  e / ``marker_radius_m``). ``quality`` (0..100, for ``EKF2_EV_QMIN``; ODOMETRY only) falls linearly from
  100 at e = 0 to 0 at ``error_for_zero_quality_m``.
* **reset_counter** (EKF2 resets its EV states when it changes): counted up when tracking comes
  back after a loss and when Motive's frame numbers restart.
* **Timestamps.** ``time_usec`` is the frame's capture time, Unix µs (arrival minus Motive's own
  latency): MAVSDK 4.1 takes it as system-clock time and shifts it by its timesync offset, but it
  runs no timesync with PX4 (no TIMESYNC seen on the wire), so PX4's own timesync does not
  converge and ``sync_stamp`` stamps the sample at arrival. EKF2 subtracts ``EKF2_EV_DELAY``
  from that: set it to the latency the bridge measures (``tiltx-mission mocap px4-params``).

Frames: Motive's world {M} (y up or z up, ``up_axis``) → PX4's local frame L, earth-fixed FRD:
x along ``forward_axis``, z down (−up), y = z × x (to the right). The vehicle's attitude is its
body FRD in L: the paper frame's orientation (the body's pose turned to the frame by the config's
axes change and pivot offset, :func:`~tiltx_mission.mocap.frames.body_to_frame`) times
diag(1, −1, −1) for ``u_axes: flu``. Positions are the frame's origin, in L from Motive's origin.

The gate (:class:`PoseGate`, pure, time passed in): a frame is sent only if it carries the
vehicle's body, tracked, finite, with a unit quaternion, within ``max_range_m`` of Motive's
origin, not a jump faster than ``max_speed_m_s`` from the last pose sent (also after a loss, over
the time since that pose; not across a restart of Motive's stream), with a mean marker error
at most ``max_mean_error_m``, and not bit-for-bit the same pose for ``frozen_after_s``. Each
refusal is counted by reason. The body is found by id, or by name in Motive's data descriptions;
a name Motive does not have, or an id whose name differs from the configured one, is refused with
the names Motive has. Nothing is ever sent twice or invented: when tracking is lost (no pose sent
for ``lost_after_s``) the bridge sends nothing and PX4 times out on its own (EKF2 stops EV fusion
0.2–0.4 s after the last sample, ``EV_MAX_INTERVAL``, and reports its horizontal position invalid
after ``EKF2_NOAID_TOUT``).

Threading: :meth:`VisionBridge.attach` listens to a :class:`~tiltx_mission.mocap.natnet_client.NatNetClient`;
frames are gated, converted and sent on the client's thread (no asyncio loop in the way: a
stalled supervisor loop does not stall PX4's position source). :meth:`VisionBridge.status` and
the listeners are thread-safe; listeners are called on that thread.
"""

from __future__ import annotations

import abc
import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.mocap.config import BodyMap, MocapConfig, VisionSettings
from tiltx_mission.mocap.frames import q_body_frame
from tiltx_mission.mocap.natnet_client import MocapFrame, NatNetClient, RigidBodyData
from tiltx_mission.mocap.rot3 import matrix_of, mul3, quaternion_of

log = logging.getLogger(__name__)

FRD_FROM_FLU = np.diag([1.0, -1.0, -1.0])
QUATERNION_NORM_TOLERANCE = 1e-3
JUMP_SLACK_M = 0.05
"""A jump is farther than ``max_speed_m_s`` × dt plus this (Motive's jitter on a still body)."""
STATUS_WINDOW_S = 1.0


def local_from_mocap(config: MocapConfig) -> np.ndarray:
    """R_LM: Motive world coordinates → PX4's local FRD earth frame (x forward axis, z down)."""
    axes = {"x": 0, "y": 1, "z": 2}
    fwd = np.zeros(3)
    fwd[axes[config.forward_axis[-1]]] = -1.0 if config.forward_axis.startswith("-") else 1.0
    up = np.zeros(3)
    up[axes[config.up_axis]] = 1.0
    down = -up
    right = np.cross(down, fwd)
    return np.vstack([fwd, right, down])


@dataclass(frozen=True)
class VisionEstimate:
    """What the bridge sends PX4 for one frame (SI; PX4's local FRD earth frame L and body FRD)."""

    time_usec: int
    """Capture time, Unix microseconds."""
    position_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    """Body FRD → L."""
    position_var_m2: tuple[float, float, float]
    attitude_var_rad2: tuple[float, float, float]
    quality_percent: int
    reset_counter: int
    frame_number: int

    def pose_covariance(self) -> list[float]:
        """The 21-element upper triangle of the 6x6 pose covariance (x, y, z, roll, pitch, yaw)."""
        cov = [0.0] * 21
        for i, v in zip((0, 6, 11), self.position_var_m2, strict=True):
            cov[i] = v
        for i, v in zip((15, 18, 20), self.attitude_var_rad2, strict=True):
            cov[i] = v
        return cov


class VisionSinkError(RuntimeError):
    """The sink could not send (e.g. MAVSDK: no system, connection error)."""


class VisionSink(abc.ABC):
    """Where the bridge's estimates go: one method, called on the bridge's thread."""

    @abc.abstractmethod
    def send(self, estimate: VisionEstimate) -> None:
        """Send one estimate; raise :class:`VisionSinkError` if it could not be sent."""


class MavsdkVisionSink(VisionSink):
    """MAVSDK's Mocap plugin: ODOMETRY, frame LOCAL_FRD, estimator VISION (see the module
    docstring). ``plugin``: the plugin itself (the vehicle's ``Connection.mocap``), or a connected
    ``System`` (``mavsdk.asyncio`` System or the core one) to make one on."""

    def __init__(self, plugin: Any, message: str = "vision_position_estimate") -> None:
        if not hasattr(plugin, "set_odometry"):
            from mavsdk.plugins.mocap import Mocap

            plugin = Mocap(getattr(plugin, "_system", plugin))
        self._plugin = plugin
        self.message = message

    def send(self, estimate: VisionEstimate) -> None:
        from mavsdk.plugins.mocap import (
            AngleBody,
            AngularVelocityBody,
            Covariance,
            MocapError,
            Odometry,
            PositionBody,
            Quaternion,
            SpeedBody,
            VisionPositionEstimate,
        )

        if self.message == "vision_position_estimate":
            roll, pitch, yaw = euler_zyx(estimate.q_wxyz)
            vpe = VisionPositionEstimate(
                time_usec=estimate.time_usec,
                position_body=PositionBody(*estimate.position_m),
                angle_body=AngleBody(roll, pitch, yaw),
                pose_covariance=Covariance(estimate.pose_covariance()),
                reset_counter=estimate.reset_counter & 0xFF,
            )
            try:
                self._plugin.set_vision_position_estimate(vpe)
            except (MocapError, RuntimeError) as exc:  # (RuntimeError: the plugin went with its system)
                raise VisionSinkError(str(exc)) from None
            return
        nan = math.nan
        w, x, y, z = estimate.q_wxyz
        odometry = Odometry(
            time_usec=estimate.time_usec,
            frame_id=Odometry.MavFrame.LOCAL_FRD,
            position_body=PositionBody(*estimate.position_m),
            q=Quaternion(w, x, y, z),
            speed_body=SpeedBody(nan, nan, nan),
            angular_velocity_body=AngularVelocityBody(nan, nan, nan),
            pose_covariance=Covariance(estimate.pose_covariance()),
            velocity_covariance=Covariance([nan]),
            reset_counter=estimate.reset_counter & 0xFF,
            estimator_type=Odometry.MavEstimatorType.VISION,
            quality_percent=estimate.quality_percent,
        )
        try:
            self._plugin.set_odometry(odometry)
        except MocapError as exc:
            raise VisionSinkError(str(exc)) from None
        except RuntimeError as exc:  # the plugin was destroyed with its system
            raise VisionSinkError(str(exc)) from None


def euler_zyx(q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians of a unit quaternion, Tait-Bryan z-y-x as PX4's ``Eulerf``
    (VISION_POSITION_ESTIMATE carries Euler angles; PX4 turns them back with ``Quatf(Eulerf(...))``)."""
    w, x, y, z = q_wxyz
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def send_global_origin(system: Any, target_system: int, origin: tuple[float, float, float]) -> None:
    """SET_GPS_GLOBAL_ORIGIN (MAVSDK MavlinkDirect): EKF2's global origin, which a PX4 without GPS
    needs for a global position (and so for home and repositions in latitude/longitude):
    ``mavlink_receiver`` → VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN → ``setEkfGlobalOrigin``.
    ``origin``: latitude_deg, longitude_deg, altitude_m AMSL of the local frame's origin."""
    import json

    from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

    lat, lon, alt = origin
    fields = {
        "target_system": int(target_system),
        "latitude": round(lat * 1e7),
        "longitude": round(lon * 1e7),
        "altitude": round(alt * 1000),
        "time_usec": 0,
    }
    direct = MavlinkDirect(getattr(system, "_system", system))
    direct.send_message(MavlinkMessage("SET_GPS_GLOBAL_ORIGIN", 0, 0, int(target_system), 0, json.dumps(fields)))


# ---------------------------------------------------------------------------- the gate (pure)


class TrackingState:
    waiting = "waiting"
    tracking = "tracking"
    lost = "lost"


@dataclass(frozen=True)
class GateResult:
    accepted: bool
    reason: str = ""
    """The refusal's key (counted), empty when accepted."""
    detail: str = ""
    reset: bool = False
    """The accepted pose starts a new sequence (after a loss or a stream restart)."""


class PoseGate:
    """Decides, frame by frame, whether the vehicle's pose may go to PX4, and keeps the
    tracking state. Pure: every call takes the time (``time.monotonic`` seconds of arrival)."""

    def __init__(self, settings: VisionSettings, body: BodyMap) -> None:
        self.settings = settings
        self.body = body
        self.state = TrackingState.waiting
        self.state_reason = "no pose yet"
        self.reset_counter = 0
        self.refused: collections.Counter[str] = collections.Counter()
        self._last_sent_t: float | None = None
        self._last_p: np.ndarray | None = None
        self._last_motive_t: float | None = None
        self._same_since: float | None = None
        self._last_raw: tuple[float, ...] | None = None
        self._last_refusal = ""

    # -- which body
    def resolve(self, names: dict[int, str], descriptions: bool) -> tuple[int | None, str, str]:
        """(body id or None, refusal reason, detail) for the configured body and Motive's names."""
        b = self.body
        if b.name is not None and descriptions:
            ids = [i for i, n in names.items() if n == b.name]
            if b.id is not None:  # both given: Motive must agree with both
                have = names.get(b.id)
                if have == b.name:
                    return b.id, "", ""
                where = f"Motive has {b.name!r} as id {ids[0]}" if ids else f"Motive has no {b.name!r}"
                what = f"id {b.id} is {have!r} in Motive" if have is not None else f"Motive has no id {b.id}"
                return None, "wrong_body", f"rigid body {what}, not {b.name!r} as the mocap config says ({where})"
            if not ids:
                streams = ", ".join(sorted(names.values())) or "none"
                return None, "unknown_body", f"Motive has no rigid body named {b.name!r} (it has: {streams})"
            return ids[0], "", ""
        if b.id is not None:
            return b.id, "", ""
        return None, "no_descriptions", f"waiting for Motive's data descriptions to find {b.name!r}"

    def check(
        self, now: float, rb: RigidBodyData | None, *, motive_time_s: float | None = None, restarted: bool = False
    ) -> GateResult:
        """Gate one frame's body (None: the frame does not carry it)."""
        s = self.settings
        if rb is None:
            return self._refuse(now, "no_body", "the vehicle's rigid body is not in the frame")
        if not rb.tracking_valid:
            return self._refuse(now, "untracked", "Motive does not track the vehicle's rigid body")
        raw = (*rb.position_m, *rb.q_wxyz)
        if not all(math.isfinite(v) for v in raw):
            return self._refuse(now, "not_finite", "NaN or infinite pose")
        nq = math.sqrt(sum(v * v for v in rb.q_wxyz))
        if abs(nq - 1.0) > QUATERNION_NORM_TOLERANCE:
            return self._refuse(now, "bad_quaternion", f"quaternion norm {nq:.4g}")
        p = np.asarray(rb.position_m, dtype=float)
        r = float(np.linalg.norm(p))
        if r > s.max_range_m:
            return self._refuse(now, "out_of_range", f"{r:.1f} m from Motive's origin (limit {s.max_range_m:g} m)")
        if not (math.isfinite(rb.mean_error_m) and rb.mean_error_m >= 0):
            return self._refuse(now, "not_finite", "mean marker error not finite")
        if rb.mean_error_m > s.max_mean_error_m:
            return self._refuse(
                now,
                "poor_tracking",
                f"mean marker error {rb.mean_error_m * 1e3:.1f} mm > {s.max_mean_error_m * 1e3:g} mm",
            )
        # a jump from the last pose sent, also after a loss (the vehicle cannot have gone farther
        # than max_speed_m_s meanwhile; Motive's clock while tracking, else the arrival times),
        # but not across a restart of Motive's stream (its world may have been recalibrated)
        if self._last_p is not None and self._last_sent_t is not None and not restarted:
            dt = now - self._last_sent_t
            same_stream = self.state == TrackingState.tracking
            if (
                same_stream
                and motive_time_s is not None
                and self._last_motive_t is not None
                and motive_time_s > self._last_motive_t
            ):
                dt = motive_time_s - self._last_motive_t
            d = float(np.linalg.norm(p - self._last_p))
            if d > s.max_speed_m_s * max(dt, 0.0) + JUMP_SLACK_M:
                return self._refuse(now, "jump", f"{d:.2f} m in {dt * 1e3:.0f} ms from the last pose sent")
        if raw == self._last_raw:
            if self._same_since is not None and now - self._same_since >= s.frozen_after_s:
                return self._refuse(now, "frozen", f"the same pose for {now - self._same_since:.1f} s")
        else:
            self._same_since = now
            self._last_raw = raw
        reset = self.state == TrackingState.lost or restarted
        if reset:
            self.reset_counter += 1
        self._last_sent_t = now
        self._last_p = p
        self._last_motive_t = motive_time_s
        self._last_refusal = ""
        self._set_state(TrackingState.tracking, "tracking")
        return GateResult(True, reset=reset)

    def refuse(self, now: float, reason: str, detail: str) -> GateResult:
        """Refuse a frame for a reason found outside :meth:`check` (e.g. the body's name)."""
        return self._refuse(now, reason, detail)

    def tick(self, now: float) -> None:
        """Time passes without a frame: tracking is lost ``lost_after_s`` after the last pose sent."""
        last = self._last_sent_t
        if self.state == TrackingState.tracking and last is not None and now - last > self.settings.lost_after_s:
            why = self._last_refusal or f"no frame from Motive for {now - last:.2f} s"
            self._set_state(TrackingState.lost, why)

    def _refuse(self, now: float, reason: str, detail: str) -> GateResult:
        self.refused[reason] += 1
        self._last_refusal = detail
        if self.state == TrackingState.waiting:
            self.state_reason = detail
        self.tick(now)
        return GateResult(False, reason, detail)

    def _set_state(self, state: str, reason: str) -> None:
        self.state = state
        self.state_reason = reason


# ---------------------------------------------------------------------------- the bridge


@dataclass(frozen=True)
class BridgeStatus:
    """A snapshot of the bridge (thread-safe copy)."""

    state: str
    reason: str
    sent: int
    refused: dict[str, int]
    sink_errors: int
    rate_hz: float
    """Estimates sent in the last second."""
    latency_ms_p50: float | None
    latency_ms_max: float | None
    """Capture to sent (Motive's own latency + ours), over the last second."""
    motive_latency_ms: float | None
    reset_counter: int
    mean_error_mm: float | None
    position_std_mm: float | None
    last_estimate: VisionEstimate | None


StateListener = Callable[[str, str], None]


class VisionBridge:
    """Gates and converts the vehicle's frames and sends them through ``sink``.

    ``clock_wall`` gives Unix time (only for stamps), tests pass a fake one. Feed it with
    :meth:`attach` (a NatNet client) or call :meth:`on_frame` / :meth:`on_idle` directly.
    ``on_state``: called with (state, reason) on every change of the tracking state."""

    def __init__(
        self,
        config: MocapConfig,
        sink: VisionSink,
        *,
        on_state: StateListener | None = None,
        clock_mono: Callable[[], float] = time.monotonic,
    ) -> None:
        body = config.body_of(config.vision.frame)
        if body is None:
            from tiltx_mission.errors import UserError

            raise UserError(
                f"mocap config: vision.frame {config.vision.frame} has no rigid body in 'bodies' "
                "(map the vehicle's rigid body, e.g. {frame: U, name: TiltX_UAV})"
            )
        self.config = config
        self.settings = config.vision
        self.body = body
        self.sink = sink
        self.gate = PoseGate(config.vision, body)
        self.r_lm = local_from_mocap(config)
        self.r_u_b = FRD_FROM_FLU if config.u_axes == "flu" else np.eye(3)
        # the per-frame transform's constants (plain floats: a frame costs microseconds, not the
        # ~0.5 ms of the batched numpy quaternion helpers on one pose): p_L = R_LM (p_b + R_b o),
        # R_LB = R_LM R_b (R_bf R_ub), with R_b the body's attitude in {M}
        self._a = self.r_lm.tolist()
        self._c = (qt.to_matrix(q_body_frame(config, body)) @ self.r_u_b).tolist()
        self._offset = tuple(float(v) for v in body.offset_m)
        self._clock_mono = clock_mono
        self._listeners: list[StateListener] = [on_state] if on_state is not None else []
        self._lock = threading.Lock()
        self._client: NatNetClient | None = None
        self._sent = 0
        self._sink_errors = 0
        self._sent_times: collections.deque[float] = collections.deque()
        self._latencies: collections.deque[tuple[float, float]] = collections.deque()
        self._motive_latency: float | None = None
        self._last: VisionEstimate | None = None
        self._mean_error: float | None = None
        self._state_seen = self.gate.state
        self._closed = False

    # -- wiring
    def attach(self, client: NatNetClient) -> None:
        """Listen to a NatNet client (its thread then runs the bridge)."""
        self._client = client
        client.add_listener(on_frame=self.on_frame, on_idle=self.on_idle)

    def add_state_listener(self, listener: StateListener) -> None:
        with self._lock:
            self._listeners.append(listener)

    def close(self) -> None:
        """Send nothing more (the client's listeners stay; they are no-ops from now on)."""
        with self._lock:
            self._closed = True

    # -- input
    def on_frame(self, frame: MocapFrame) -> None:
        with self._lock:
            if self._closed:
                return
            est = self._gate_and_convert(frame)
        if est is not None:
            self._send(est, frame)
        self._notify()

    def on_idle(self, now: float) -> None:
        with self._lock:
            if self._closed:
                return
            self.gate.tick(now)
        self._notify()

    def _gate_and_convert(self, frame: MocapFrame) -> VisionEstimate | None:
        now = frame.rx_mono_s
        client = self._client
        names = client.names if client is not None else {}
        descriptions = client is not None and client.descriptions_received.is_set()
        body_id, reason, detail = self.gate.resolve(names, descriptions)
        if body_id is None:
            self.gate.refuse(now, reason, detail)
            return None
        rb = frame.body(body_id)
        result = self.gate.check(now, rb, motive_time_s=frame.data.timestamp_s, restarted=frame.restarted)
        if not result.accepted or rb is None:
            return None
        self._mean_error = rb.mean_error_m
        return self.estimate(rb, frame)

    def estimate(self, rb: RigidBodyData, frame: MocapFrame) -> VisionEstimate:
        """The estimate PX4 gets for an accepted body (frames, covariance, quality, stamp)."""
        s = self.settings
        r_b = matrix_of(rb.q_wxyz)
        o = self._offset
        p = rb.position_m
        p_f = [p[i] + r_b[i][0] * o[0] + r_b[i][1] * o[1] + r_b[i][2] * o[2] for i in range(3)]
        a = self._a
        p_l = [a[i][0] * p_f[0] + a[i][1] * p_f[1] + a[i][2] * p_f[2] for i in range(3)]
        q = quaternion_of(mul3(mul3(a, r_b), self._c))
        e = rb.mean_error_m
        sp = max(s.position_std_min_m, e)
        sa = max(s.attitude_std_min_rad, e / s.marker_radius_m)
        quality = round(100.0 * max(0.0, 1.0 - e / s.error_for_zero_quality_m))
        capture_wall = frame.rx_wall_s - (frame.motive_latency_s or 0.0)
        return VisionEstimate(
            time_usec=int(capture_wall * 1e6),
            position_m=(float(p_l[0]), float(p_l[1]), float(p_l[2])),
            q_wxyz=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            position_var_m2=(sp * sp, sp * sp, sp * sp),
            attitude_var_rad2=(sa * sa, sa * sa, sa * sa),
            quality_percent=int(quality),
            reset_counter=self.gate.reset_counter,
            frame_number=frame.frame_number,
        )

    def _send(self, est: VisionEstimate, frame: MocapFrame) -> None:
        try:
            self.sink.send(est)
        except Exception as exc:  # a sink error is counted and logged; the next frame is tried
            with self._lock:
                self._sink_errors += 1
                n = self._sink_errors
            if n <= 3 or n % 500 == 0:
                log.warning("vision bridge: sending to PX4 failed (%s); %d failures so far", exc, n)
            return
        done = self._clock_mono()
        latency = (done - frame.rx_mono_s) + (frame.motive_latency_s or 0.0)
        with self._lock:
            self._sent += 1
            self._last = est
            self._motive_latency = frame.motive_latency_s
            self._sent_times.append(done)
            self._latencies.append((done, latency))
            self._trim(done)

    def _trim(self, now: float) -> None:
        while self._sent_times and now - self._sent_times[0] > STATUS_WINDOW_S:
            self._sent_times.popleft()
        while self._latencies and now - self._latencies[0][0] > STATUS_WINDOW_S:
            self._latencies.popleft()

    def _notify(self) -> None:
        with self._lock:
            state, reason = self.gate.state, self.gate.state_reason
            changed = state != self._state_seen
            self._state_seen = state
            listeners = list(self._listeners)
        if not changed:
            return
        log.log(
            logging.WARNING if state == TrackingState.lost else logging.INFO, "vision bridge: %s (%s)", state, reason
        )
        for cb in listeners:
            try:
                cb(state, reason)
            except Exception:
                log.exception("vision bridge state listener failed")

    # -- output
    def _reason(self) -> str:
        """The gate's reason; while waiting with no frame at all yet, which server answered and
        for how long it has sent nothing (a stand-in that no simulator feeds, on the port the
        config names, is then named with its pid and truth port)."""
        client = self._client
        if self.gate.state != TrackingState.waiting or self.gate.refused or client is None:
            return self.gate.state_reason
        since = client.connected_mono
        if since is None or client.stats.frames:
            return self.gate.state_reason
        return f"no frame from {client.server_name()} in the {self._clock_mono() - since:.1f} s since it answered"

    def status(self) -> BridgeStatus:
        with self._lock:
            self._trim(self._clock_mono())
            lat = sorted(v for _, v in self._latencies)
            e = self._mean_error
            sp = None if e is None else max(self.settings.position_std_min_m, e)
            return BridgeStatus(
                state=self.gate.state,
                reason=self._reason(),
                sent=self._sent,
                refused=dict(self.gate.refused),
                sink_errors=self._sink_errors,
                rate_hz=len(self._sent_times) / STATUS_WINDOW_S,
                latency_ms_p50=lat[len(lat) // 2] * 1e3 if lat else None,
                latency_ms_max=lat[-1] * 1e3 if lat else None,
                motive_latency_ms=None if self._motive_latency is None else self._motive_latency * 1e3,
                reset_counter=self.gate.reset_counter,
                mean_error_mm=None if e is None else e * 1e3,
                position_std_mm=None if sp is None else sp * 1e3,
                last_estimate=self._last,
            )


__all__ = [
    "BridgeStatus",
    "GateResult",
    "MavsdkVisionSink",
    "PoseGate",
    "TrackingState",
    "VisionBridge",
    "VisionEstimate",
    "VisionSink",
    "VisionSinkError",
    "euler_zyx",
    "local_from_mocap",
    "send_global_origin",
]
