"""What the live Foxglove server sends: the flight log's channels, live.

:class:`LiveFeed` registers on a :class:`~tiltx_mission.foxglove_live.server.FoxgloveLiveServer`
the channels of the flight log that Foxglove shows (the layout ``docs/foxglove_layout.json``
works on the live connection as on the file):

* ``/foxglove/frames``, ``/foxglove/scene``, ``/foxglove/log`` — the 3-D scene and the Log panel's
  records, protobuf with foxglove-sdk's schemas (:mod:`tiltx_mission.flightlog.foxglove`), the
  same bytes as the log's when both are made from one state;
* ``/vehicle/state``, ``/manipulator/state``, ``/servo/states``, ``/mission/progress`` — the
  plots' JSON records with the log's JSON schemas;
* ``/mission/events``, ``/safety/decisions`` — in order, none coalesced.

It is fed either by the supervisor (``run --foxglove``, :meth:`state` from each state record, the
scene shared with the flight log) or from the link on the ground station (``monitor --foxglove``,
:meth:`link_item` from each link message: nothing more runs on the Pi). Nothing is encoded while
no client is subscribed; state-like channels are sent at most every :data:`MIN_INTERVAL_S`
(every state record at ``--time-scale 1``, 10 Hz).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from typing import Any

from pydantic import BaseModel

from tiltx_mission.flightlog import foxglove as fx
from tiltx_mission.flightlog.writer import SCHEMA_PREFIX, inline_refs
from tiltx_mission.foxglove_live.server import FoxgloveLiveServer
from tiltx_mission.messages import (
    TOPICS,
    EventMsg,
    ManipulatorState,
    MissionProgress,
    SafetyMsg,
    ServoStates,
    StateMsg,
    VehicleState,
)
from tiltx_mission.profile import HardwareProfile

MIN_INTERVAL_S = 0.05
"""Wall seconds between two sends of the state-like channels at the least (20 Hz)."""
STATE_TOPICS = ("/vehicle/state", "/manipulator/state", "/servo/states", "/mission/progress")
ORDERED_TOPICS = ("/mission/events", "/safety/decisions")


class LiveFeed:
    """The flight log's channels on a live server (see the module docstring)."""

    def __init__(
        self,
        server: FoxgloveLiveServer,
        profile: HardwareProfile,
        *,
        encoder: fx.SceneEncoder | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.server = server
        self.encoder = encoder or fx.SceneEncoder(profile)
        self._clock = clock
        self._last = -float("inf")
        self.ids: dict[str, int] = {}
        for topic in (*STATE_TOPICS, *ORDERED_TOPICS):
            model = TOPICS[topic]
            schema = json.dumps(inline_refs(model.model_json_schema()), separators=(",", ":"))
            self.ids[topic] = server.add_channel(
                topic,
                encoding="json",
                schema_name=SCHEMA_PREFIX + model.__name__,
                schema=schema,
                schema_encoding="jsonschema",
                latest_only=topic in STATE_TOPICS,
            )
        for topic, name in fx.SCHEMAS.items():
            self.ids[topic] = server.add_channel(
                topic,
                encoding=fx.MESSAGE_ENCODING,
                schema_name=name,
                schema=fx.schema_bytes(topic),
                schema_encoding=fx.SCHEMA_ENCODING,
                latest_only=topic != fx.LOG_TOPIC,
            )
        self._scene_ids = (self.ids[fx.FRAMES_TOPIC], self.ids[fx.SCENE_TOPIC])
        self._scene_made = 0
        self._wall: Mapping[str, Any] | None = None
        self._vehicle: VehicleState | None = None
        self._manipulator: ManipulatorState | None = None

    # ------------------------------------------------------------------ the supervisor's side
    def due(self) -> bool:
        """A state now would be sent: a client is subscribed and the interval has passed."""
        return self.server.watched and self._clock() - self._last >= MIN_INTERVAL_S - 1e-3

    def wants_scene(self) -> bool:
        return any(self.server.wants(i) for i in self._scene_ids)

    def new_scene_subscriber(self) -> bool:
        """A client subscribed to the scene since the last call: its next scene must carry every
        entity (the vehicle, the target), not only the arm."""
        made = self.server.subscriptions_made(self._scene_ids[1])
        if made == self._scene_made:
            return False
        self._scene_made = made
        return True

    def state(
        self,
        vehicle: VehicleState | None,
        manipulator: ManipulatorState | None,
        progress: MissionProgress | None = None,
        scene: fx.EncodedScene | None = None,
        t_ns: int | None = None,
        encoded: Mapping[str, bytes] | None = None,
    ) -> None:
        """Send one state record (the caller asked :meth:`due`); ``scene``: its encoded scene;
        ``encoded``: the records' JSON already made (topic → bytes: the flight log's own)."""
        self._last = self._clock()
        t = t_ns if t_ns is not None else (scene.t_ns if scene is not None else time.time_ns())
        pub, want = self.server.publish, self.server.wants
        done = encoded or {}

        def send(topic: str, msg: Callable[[], BaseModel]) -> None:
            cid = self.ids[topic]
            if want(cid):
                data = done.get(topic)
                pub(cid, t, data if data is not None else msg().model_dump_json().encode())

        if vehicle is not None:
            send("/vehicle/state", lambda: vehicle)
        if manipulator is not None:
            send("/manipulator/state", lambda: manipulator)
            send("/servo/states", lambda: ServoStates(t_s=manipulator.t_s, servos=manipulator.servos))
        if progress is not None:
            self._wall = progress.wall
            send("/mission/progress", lambda: progress)
        if scene is not None:
            pub(self._scene_ids[0], scene.t_ns, scene.frames)
            pub(self._scene_ids[1], scene.t_ns, scene.scene, greet=scene.keyframe)

    def record(self, topic: str, msg: BaseModel, t_ns: int | None = None) -> None:
        """An event or a safety decision (``/mission/events``, ``/safety/decisions``), with its
        ``/foxglove/log`` copy; only while someone watches."""
        if not self.server.watched:
            return
        t = t_ns if t_ns is not None else time.time_ns()
        cid = self.ids[topic]
        data = msg.model_dump(mode="json")
        if self.server.wants(cid):
            self.server.publish(cid, t, json.dumps(data, separators=(",", ":")).encode())
        lid = self.ids[fx.LOG_TOPIC]
        if self.server.wants(lid):
            rec = fx.log_record(topic, data, t)
            if rec is not None:
                self.server.publish(lid, t, rec)

    # ------------------------------------------------------------------ the ground station's side
    def link_item(self, item: object) -> None:
        """One item of a link client (``monitor --foxglove``): states (merged: a partial state keeps
        the other parts), events and safety decisions; the scene is made here, on the ground."""
        if isinstance(item, StateMsg):
            if item.vehicle is not None:
                self._vehicle = item.vehicle
            if item.manipulator is not None:
                self._manipulator = item.manipulator
            if item.mission is not None:
                self._wall = item.mission.wall
            if not self.due():
                return
            scene = None
            if self._vehicle is not None and self._manipulator is not None and self.wants_scene():
                keyframe = self.new_scene_subscriber()
                scene = self.encoder.encode(self._vehicle, self._manipulator, self._wall, keyframe=keyframe)
            self.state(item.vehicle, item.manipulator, item.mission, scene)
        elif isinstance(item, EventMsg):
            self.record("/mission/events", item.event)
        elif isinstance(item, SafetyMsg):
            self.record("/safety/decisions", item.decision)

    @property
    def wall(self) -> Mapping[str, Any] | None:
        return self._wall
