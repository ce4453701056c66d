"""Live poses from OptiTrack Motive over NatNet → :class:`~tiltx_mission.messages.MocapPose`.

The protocol is :mod:`tiltx_mission.mocap.natnet_client` (the project's own NatNet client: it
connects, asks for the data descriptions — rigid body names ↔ ids — and reads frames on its own
thread; no packet can stop it, see its docstring for why it replaced the ``natnet`` package).
This module maps each tracked rigid body to its paper frame (:class:`MocapConfig`), converts the
body's pose to the frame's (:func:`~tiltx_mission.mocap.frames.body_to_frame`) and hands every
pose to a ``sink`` callable, stamped with the caller's clock at arrival. A pose that is not finite
(NaN or infinite position or quaternion, or a zero quaternion) is not emitted (``rejected``).

The sink is called from the client's thread. For an asyncio program use :func:`asyncio_sink`,
which moves each pose onto the loop's thread (``call_soon_threadsafe``); :func:`flight_log_sink`
writes straight to a flight log's ``/mocap/poses``. One client can feed this source and the
vision bridge (:mod:`tiltx_mission.mocap.bridge`) at once: pass it as ``client``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.frames import body_to_frame
from tiltx_mission.mocap.natnet_client import MocapFrame, NatNetClient

log = logging.getLogger(__name__)

PoseSink = Callable[[MocapPose], None]


def asyncio_sink(loop: asyncio.AbstractEventLoop, queue: asyncio.Queue[MocapPose]) -> PoseSink:
    """A sink that puts poses on ``queue`` from the loop's own thread."""

    def sink(pose: MocapPose) -> None:
        loop.call_soon_threadsafe(queue.put_nowait, pose)

    return sink


def flight_log_sink(writer: Any) -> PoseSink:
    """A sink writing each pose to ``/mocap/poses`` of a flight log
    (:class:`~tiltx_mission.flightlog.FlightLogWriter` is thread-safe, so this may run on the
    library's thread)."""

    def sink(pose: MocapPose) -> None:
        writer.write("/mocap/poses", pose)

    return sink


class NatNetSource:
    """Receives Motive's stream and emits one ``MocapPose`` per mapped rigid body per frame.

    ``clock()`` gives ``t_s`` (the flight log's clock, e.g. ``ScaledClock.now``). Untracked bodies
    are emitted with ``tracking_valid=False`` (their last pose, as Motive sends it) unless
    ``drop_untracked``. ``client``: a :class:`NatNetClient` to share (started and stopped by its
    owner); without it the source makes and owns one.
    """

    def __init__(
        self,
        config: MocapConfig,
        sink: PoseSink,
        clock: Callable[[], float],
        *,
        drop_untracked: bool = False,
        client: NatNetClient | None = None,
    ) -> None:
        self.config = config
        self.sink = sink
        self.clock = clock
        self.drop_untracked = drop_untracked
        self.frames_received = 0
        self.poses_emitted = 0
        self.rejected = 0
        self.callback_errors = 0
        self._owns_client = client is None
        self.client = client if client is not None else NatNetClient(config)
        self.client.add_listener(on_frame=self._on_frame)

    @property
    def names(self) -> dict[int, str]:
        return self.client.names

    @property
    def descriptions_received(self) -> threading.Event:
        return self.client.descriptions_received

    def start(self, timeout_s: float = 5.0) -> None:
        """Connect (blocks until Motive answers, at most ``timeout_s``), request the data
        descriptions and start receiving. Raises :class:`UserError` if Motive does not answer.
        A shared client is started by its owner: nothing to do."""
        if self._owns_client:
            self.client.start(timeout_s)

    @property
    def protocol_version(self) -> str | None:
        return self.client.protocol_version

    def stop(self) -> None:
        if self._owns_client:
            self.client.stop()

    def __enter__(self) -> NatNetSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _on_frame(self, frame: MocapFrame) -> None:
        try:
            self.frames_received += 1
            t_s = self.clock()
            names = self.client.names
            for rb in frame.rigid_bodies:
                body = self.config.body_for(body_id=rb.id, name=names.get(rb.id))
                if body is None:
                    continue
                if not rb.tracking_valid and self.drop_untracked:
                    continue
                w, x, y, z = rb.q_wxyz
                values = (*rb.position_m, w, x, y, z)
                if not all(math.isfinite(v) for v in values) or (w == 0.0 and x == 0.0 and y == 0.0 and z == 0.0):
                    self.rejected += 1
                    continue
                pose = body_to_frame(
                    self.config, body, t_s, rb.position_m, rb.q_wxyz, tracking_valid=rb.tracking_valid, source="natnet"
                )
                self.sink(pose)
                self.poses_emitted += 1
        except Exception:  # counted; the client's thread goes on either way
            self.callback_errors += 1
            log.exception("mocap frame handling failed")
