"""Live poses from OptiTrack Motive over NatNet → :class:`~tiltx_mission.messages.MocapPose`.

Uses the ``natnet`` package (PyPI, MIT, pure Python; NatNet 2.x–4.x frame parsing) for the
protocol: it connects (``NAT_CONNECT`` → server info, which fixes the protocol version), requests
the data descriptions (rigid body names ↔ ids) and receives frames of data on its own two threads.
This module maps each tracked rigid body to its paper frame (:class:`MocapConfig`), converts the
body's pose to the frame's (:func:`~tiltx_mission.mocap.frames.body_to_frame`) and hands every
pose to a ``sink`` callable, stamped with the caller's clock at arrival.

The sink is called from the library's receive thread. For an asyncio program use
:func:`asyncio_sink`, which moves each pose onto the loop's thread (``call_soon_threadsafe``);
:func:`flight_log_sink` writes straight to a flight log's ``/mocap/poses``.

Known limits of the library, checked in its source (0.3.0): it reads ``uint64`` stamps with the
platform's native ``L`` (4 bytes on 32-bit ARM, where the frame suffix — not the rigid bodies —
would be misread); it does not read NatNet 4.x's precision timestamp, so the suffix flags are
wrong on 4.x streams (unused here); a malformed packet ends its receive thread. Rigid body ids,
positions, quaternions and the tracking-valid flag are read correctly for NatNet 3.0–4.1 (tested
against :mod:`tiltx_mission.mocap.natnet_sim`).
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from typing import Any

from tiltx_mission.errors import UserError
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.frames import body_to_frame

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
    ``drop_untracked``.
    """

    def __init__(
        self, config: MocapConfig, sink: PoseSink, clock: Callable[[], float], *, drop_untracked: bool = False
    ) -> None:
        self.config = config
        self.sink = sink
        self.clock = clock
        self.drop_untracked = drop_untracked
        self.frames_received = 0
        self.poses_emitted = 0
        self.callback_errors = 0
        self.names: dict[int, str] = {}
        self.descriptions_received = threading.Event()
        self._client: Any = None

    def start(self, timeout_s: float = 5.0) -> None:
        """Connect (blocks until Motive answers, at most ``timeout_s``), request the data
        descriptions and start receiving. Raises :class:`UserError` if Motive does not answer."""
        from natnet import NatNetClient

        c = self.config
        client = NatNetClient(
            server_ip_address=c.server_address,
            local_ip_address=c.local_address,
            multicast_address=c.multicast_address,
            command_port=c.command_port,
            data_port=c.data_port,
            use_multicast=c.use_multicast,
        )
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        try:
            client.connect(timeout=timeout_s)
        except TimeoutError:
            raise UserError(
                f"no answer from Motive at {c.server_address}:{c.command_port} within {timeout_s:g} s "
                "(is streaming enabled, and are server_address/local_address right?)"
            ) from None
        except OSError as exc:
            raise UserError(f"cannot open the NatNet sockets on {c.local_address}: {exc}") from None
        self._client = client
        log.info("connected to %s (NatNet %s)", client.server_info.application_name, client.protocol_version)
        client.request_modeldef()
        client.run_async()

    @property
    def protocol_version(self) -> str | None:
        return None if self._client is None else str(self._client.protocol_version)

    def stop(self) -> None:
        if self._client is not None:
            self._client.shutdown()
            self._client = None

    def __enter__(self) -> NatNetSource:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _on_descriptions(self, desc: Any) -> None:
        for rb in desc.rigid_bodies:
            if rb.name is not None:
                self.names[int(rb.id_num)] = str(rb.name)
        self.descriptions_received.set()

    def _on_frame(self, frame: Any) -> None:
        try:
            self.frames_received += 1
            t_s = self.clock()
            for rb in frame.rigid_bodies or ():
                body = self.config.body_for(body_id=int(rb.id_num), name=self.names.get(int(rb.id_num)))
                if body is None:
                    continue
                valid = True if rb.tracking_valid is None else bool(rb.tracking_valid)
                if not valid and self.drop_untracked:
                    continue
                x, y, z, w = rb.rot
                if w == 0.0 and x == 0.0 and y == 0.0 and z == 0.0:
                    continue
                pose = body_to_frame(
                    self.config, body, t_s, rb.pos, (w, x, y, z), tracking_valid=valid, source="natnet"
                )
                self.sink(pose)
                self.poses_emitted += 1
        except Exception:  # the library's thread dies on an exception; keep receiving
            self.callback_errors += 1
            log.exception("mocap frame handling failed")
