"""A motion-capture stand-in for simulated vehicles: their ground truth, served as Motive would.

PX4 SITL's SIH streams its ground truth as HIL_STATE_QUATERNION (``streams/HIL_STATE_QUATERNION.hpp``:
the ``vehicle_*_groundtruth`` topics SIH publishes — true attitude, true latitude/longitude/
altitude, velocity) on its display link: ``mavlink start -u 19450+N -m custom -o 19410+N`` with
``mavlink stream -r 25 -s HIL_STATE_QUATERNION`` (``ROMFS/.../px4-rc.mavlink``, when
``PX4_SIMULATOR=sihsim``). The built-in simulated vehicle sends the same message when asked
(SET_MESSAGE_INTERVAL; off by default). :class:`GroundTruthMotive` listens where that stream
goes, asks the autopilot heard there (its heartbeats or the stream itself) for ``rate_hz`` (a
SET_MESSAGE_INTERVAL back to it, once a second until the rate comes),
and turns each sample into a NatNet frame of the vehicle's rigid body:

* position: latitude/longitude/altitude → local NED about ``origin`` (PX4's own projection,
  :mod:`tiltx_mission.vehicle.geo`) → Motive's world {M} (the inverse of the bridge's axes: x of
  NED along ``forward_axis``, down = −``up_axis``) → the rigid body's pivot (the config's axes
  change and offset: :meth:`GroundTruthMotive.body_pose`, the inverse of the bridge's), plus Gaussian noise of
  ``noise_m`` per axis;
* attitude: the true body FRD attitude, turned the same way;
* timing: each frame leaves ``latency_s`` after its sample arrived, with that latency in the
  frame's high-resolution stamps (as Motive reports its own), numbered in order, stamped with
  the sample's time;
* tracking: ``mean_error_m`` as the body's mean marker error; :meth:`occlude` sends the body as
  untracked, :meth:`pause` sends no frames at all (the mocap PC gone).

The NatNet side is :class:`~tiltx_mission.mocap.natnet_sim.FakeMotiveServer` (unicast to the
client that connects, or multicast). One thread reads the truth and sends the frames.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import select
import socket
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.mocap.bridge import FRD_FROM_FLU, local_from_mocap
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.frames import q_body_frame
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample
from tiltx_mission.mocap.ports import bind_udp
from tiltx_mission.mocap.rot3 import apply3, matrix_of, mul3, quaternion_of, transpose3
from tiltx_mission.vehicle.geo import global_to_ned

log = logging.getLogger(__name__)

MAX_DATAGRAMS_A_TURN = 1000
STANDIN_APPLICATION = "Motive stand-in (tiltx-mission)"
"""How the stand-in names itself in its NatNet server info (with its pid and truth port): a
client that reaches a stand-in no simulator feeds can say which one it reached."""
NATNET_ADVICE = (
    "another motion-capture stand-in (or a NatNet server) is running on this machine? Stop it, or give this one "
    "another port: `mocap standin --natnet-port PORT` (0: any free port, printed at start), and the same "
    "`command_port` in the mocap config of the run or bridge that reads it"
)
TRUTH_ADVICE = (
    "another stand-in already listens to this simulator's ground truth? Stop it, or use `mocap standin "
    "--truth-port PORT` (PX4 SIH instance N sends its ground truth to 19410+N)"
)


class GroundTruthMotive:
    """``truth_port``: the UDP port the ground truth is sent to (SIH: 19410 + instance).
    ``origin``: (latitude_deg, longitude_deg, altitude_m) of Motive's origin (SIH's home, or the
    simulated vehicle's); ``config``: the mocap config (axes, the vehicle's body and its name/id)."""

    def __init__(
        self,
        config: MocapConfig,
        origin: tuple[float, float, float],
        *,
        truth_port: int,
        truth_host: str = "127.0.0.1",
        rate_hz: float = 100.0,
        noise_m: float = 0.0005,
        latency_s: float = 0.004,
        mean_error_m: float = 0.0005,
        seed: int = 0,
        version: tuple[int, int] = (4, 1),
        natnet_host: str = "127.0.0.1",
        command_port: int = 0,
        multicast: tuple[str, int] | None = None,
    ) -> None:
        body = config.body_of(config.vision.frame)
        if body is None:
            from tiltx_mission.errors import UserError

            raise UserError(f"mocap config: no rigid body for the vehicle's frame {config.vision.frame}")
        self.config = config
        self.body = body
        self.origin = origin
        self.rate_hz = rate_hz
        self.noise_m = noise_m
        self.latency_s = latency_s
        self.mean_error_m = mean_error_m
        self.rng = np.random.default_rng(seed)
        self.r_ml = local_from_mocap(config).T
        self.r_u_b = FRD_FROM_FLU if config.u_axes == "flu" else np.eye(3)
        self._at = transpose3(local_from_mocap(config).tolist())
        self._ct = transpose3((qt.to_matrix(q_body_frame(config, body)) @ self.r_u_b).tolist())
        self._offset = (float(body.offset_m[0]), float(body.offset_m[1]), float(body.offset_m[2]))
        self.body_id = body.id if body.id is not None else 1
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_udp(self._sock, truth_host, truth_port, what="the mocap stand-in's ground-truth port", advice=TRUTH_ADVICE)
        self._sock.setblocking(False)
        self.truth_port: int = self._sock.getsockname()[1]
        try:
            self.server = FakeMotiveServer(
                [RigidBodySample(self.body_id, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), True, body.name or "vehicle")],
                host=natnet_host,
                command_port=command_port,
                version=version,
                multicast=multicast,
                application=f"{STANDIN_APPLICATION} (pid {os.getpid()}, ground truth on UDP {self.truth_port})",
                port_what="the mocap stand-in's NatNet command port",
                port_advice=NATNET_ADVICE,
            )
        except BaseException:
            self._sock.close()
            raise
        self._mav = mav.MAVLink(None, srcSystem=250, srcComponent=mav.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
        self._mav.robust_parsing = True
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._occluded = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mocap-standin", daemon=True)
        self._pending: collections.deque[tuple[float, RigidBodySample, float]] = collections.deque()
        self.truth_received = 0
        self.frames_sent = 0
        self.last_truth_ned_m: tuple[float, float, float] | None = None

    @property
    def command_port(self) -> int:
        return self.server.command_port

    # -- faults
    def occlude(self, on: bool = True) -> None:
        """The vehicle's markers hidden: Motive streams the body as untracked."""
        if on:
            self._occluded.set()
        else:
            self._occluded.clear()

    def pause(self, on: bool = True) -> None:
        """No frames at all (the mocap PC gone)."""
        if on:
            self._paused.set()
        else:
            self._paused.clear()

    # -- lifecycle
    def start(self) -> GroundTruthMotive:
        self.server.__enter__()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.server.close()
        self._sock.close()

    def __enter__(self) -> GroundTruthMotive:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop
    def _run(self) -> None:
        sender: tuple[str, int] | None = None
        target = 1
        next_request = 0.0
        arrivals: collections.deque[float] = collections.deque(maxlen=50)
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.02
            if self._pending:
                timeout = max(0.0, min(timeout, self._pending[0][0] - now))
            try:
                ready, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError):
                return
            # every datagram waiting, each time: SIH's display link also carries HIL_ACTUATOR_CONTROLS
            # at 200 Hz, and one datagram a turn can fall behind it
            for _ in range(MAX_DATAGRAMS_A_TURN if ready else 0):
                try:
                    data, addr = self._sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                for m in self._mav.parse_buffer(data) or []:
                    kind = m.get_type()
                    if kind in ("HEARTBEAT", "HIL_STATE_QUATERNION") and m.get_srcComponent() == 1:
                        sender, target = addr, m.get_srcSystem()  # the autopilot, asked for the rate
                    if kind == "HIL_STATE_QUATERNION":
                        arrivals.append(time.monotonic())
                        self._sample(m)
            now = time.monotonic()
            slow = len(arrivals) < 10 or (arrivals[-1] - arrivals[0]) / (len(arrivals) - 1) > 1.5 / self.rate_hz
            if sender is not None and slow and now >= next_request:
                next_request = now + 1.0
                self._request_rate(sender, target)
            while self._pending and self._pending[0][0] <= now:
                _, rb, t_s = self._pending.popleft()
                if self._paused.is_set() or self.server.client is None:
                    continue
                try:
                    self.server.send_frame([rb], timestamp_s=t_s, latency_s=self.latency_s)
                    self.frames_sent += 1
                except OSError as exc:
                    log.warning("mocap stand-in: sending a frame failed: %s", exc)

    def _request_rate(self, sender: tuple[str, int], target: int) -> None:
        cmd = mav.MAVLink_command_long_message(
            target, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 1e6 / self.rate_hz, 0, 0, 0, 0, 0,
        )  # fmt: skip
        try:
            self._sock.sendto(cmd.pack(self._mav), sender)
        except OSError as exc:
            log.warning("mocap stand-in: asking for the ground truth's rate failed: %s", exc)

    def body_pose(self, ned: np.ndarray, q_lb: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """The vehicle's rigid body in Motive's world {M} (position, q_wxyz) for its true pose in
        PX4's local frame (NED, body FRD → NED): the bridge's transform inverted, in scalar math
        (:mod:`tiltx_mission.mocap.rot3`): R_b = Aᵀ R_LB Cᵀ, p_b = Aᵀ p_L − R_b o (A = R_LM,
        C = R_bf R_ub, o the pivot offset in the body's axes)."""
        at, ct, o = self._at, self._ct, self._offset
        r_b = mul3(mul3(at, matrix_of((float(q_lb[0]), float(q_lb[1]), float(q_lb[2]), float(q_lb[3])))), ct)
        p_m = apply3(at, (float(ned[0]), float(ned[1]), float(ned[2])))
        ro = apply3(r_b, o)
        return np.array([p_m[0] - ro[0], p_m[1] - ro[1], p_m[2] - ro[2]]), quaternion_of(r_b)

    def _sample(self, m: mav.MAVLink_message) -> None:
        self.truth_received += 1
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        ned = np.asarray(global_to_ned(*self.origin, lat, lon, alt), dtype=float)
        self.last_truth_ned_m = (float(ned[0]), float(ned[1]), float(ned[2]))
        q_lb = qt.normalize(m.attitude_quaternion)
        if not (np.all(np.isfinite(ned)) and np.all(np.isfinite(q_lb))):
            return
        pb, qb = self.body_pose(ned, q_lb)
        if self.noise_m > 0:
            pb = pb + self.rng.normal(scale=self.noise_m, size=3)
        rb = RigidBodySample(
            self.body_id,
            (float(pb[0]), float(pb[1]), float(pb[2])),
            (float(qb[0]), float(qb[1]), float(qb[2]), float(qb[3])),
            not self._occluded.is_set(),
            self.body.name or "vehicle",
            self.mean_error_m,
        )
        t_s = m.time_usec * 1e-6 if m.time_usec and math.isfinite(m.time_usec) else time.monotonic()
        self._pending.append((time.monotonic() + self.latency_s, rb, t_s))


__all__ = ["GroundTruthMotive"]
