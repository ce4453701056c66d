"""Writing the flight log (see :mod:`tiltx_mission.flightlog` for the conventions)."""

from __future__ import annotations

import getpass
import json
import logging
import os
import platform
import socket
import sys
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from tiltx_mission import __version__
from tiltx_mission.messages import TOPICS

SCHEMA_PREFIX = "tiltx_mission."
"""Schema names in the log are ``tiltx_mission.<ModelName>``."""

log = logging.getLogger(__name__)

FOXGLOVE_MIN_INTERVAL_S = 0.2
"""Wall seconds between two 3-D scene records at the least (5 Hz: every second state record at
``--time-scale 1``; fewer when a faster mission clock publishes states at up to 50 Hz of wall time).
A scene costs ≈ 0.5 ms of CPU, ten times the state group: at 5 Hz that is ≈ 0.27 % of a core, within
the supervisor's 5 % budget, and smooth enough for a 3-D replay."""

MCAP_PROFILE = ""  # no MCAP profile: plain JSON channels (the ``ros1``/``ros2`` profiles do not apply)
LIBRARY = f"tiltx-mission/{__version__}"


def inline_refs(schema: dict[str, Any]) -> dict[str, Any]:
    """The JSON schema with every local ``$ref`` replaced by its definition (no ``$defs`` left),
    and homogeneous tuples (``prefixItems``) also described by ``items``.

    The project's messages are not recursive, so this terminates; a recursive reference raises
    ValueError rather than looping."""
    defs: dict[str, Any] = dict(schema.get("$defs", {}))

    def resolve(node: Any, stack: tuple[str, ...]) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                name = ref.removeprefix("#/$defs/")
                if name in stack:
                    raise ValueError(f"recursive schema reference {ref}")
                target = resolve(defs[name], (*stack, name))
                siblings = {k: resolve(v, stack) for k, v in node.items() if k != "$ref"}
                return {**target, **siblings}
            out = {k: resolve(v, stack) for k, v in node.items() if k != "$defs"}
            prefix = out.get("prefixItems")
            if isinstance(prefix, list) and prefix and "items" not in out and all(p == prefix[0] for p in prefix):
                # tuples (draft 2020-12 prefixItems) also get a draft-07 style "items" for older tools
                out["items"] = prefix[0]
            return out
        if isinstance(node, list):
            return [resolve(v, stack) for v in node]
        return node

    out = resolve(schema, ())
    assert isinstance(out, dict)
    return out


def run_info(
    *,
    mission: str | None = None,
    profile: str | None = None,
    argv: list[str] | None = None,
    **extra: Any,
) -> dict[str, str]:
    """The ``run`` metadata record: what ran, where, with which versions. Every value is a string
    (MCAP metadata is string → string); paths become text, other non-strings JSON."""
    import mcap

    try:
        from importlib.metadata import version

        mavsdk_version = version("mavsdk")
    except Exception:  # pragma: no cover - metadata of an installed package
        mavsdk_version = "unknown"
    info: dict[str, str] = {
        "mission": mission or "",
        "profile": profile or "",
        "command_line": json.dumps(list(sys.argv if argv is None else argv)),
        "tiltx_mission_version": __version__,
        "python_version": platform.python_version(),
        "mcap_version": getattr(mcap, "__version__", "unknown"),
        "mavsdk_version": mavsdk_version,
        "host": socket.gethostname(),
        "user": _user(),
        "pid": str(os.getpid()),
        "started_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
    }
    for key, value in extra.items():
        info[key] = _text(value)
    return info


def _text(value: Any) -> str:
    """A metadata value: strings as they are, paths as text, anything else as JSON."""
    if isinstance(value, str):
        return value
    if isinstance(value, os.PathLike):
        return str(os.fspath(value))
    return json.dumps(value, default=str)


def _user() -> str:
    try:
        return getpass.getuser()
    except Exception:  # pragma: no cover - no user name in some containers
        return ""


class FlightLogWriter:
    """Writes one run's MCAP flight log.

    ``FlightLogWriter(path, info=run_info(mission=..., profile=...))`` creates the file (and its
    folder), writes the header, one schema and channel per topic of ``TOPICS`` and the ``run``
    metadata. :meth:`write` appends one record and flushes it to the OS; :meth:`close` writes
    ``run_end``, the summary and the footer. Usable as a context manager. Thread-safe.
    """

    def __init__(self, path: str | os.PathLike[str], info: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        # Buffered file, flushed after every record: ~1 µs per record here (see flightlog.bench).
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._file,
            use_chunking=False,
            compression=CompressionType.NONE,
        )
        self._writer.start(profile=MCAP_PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._models: dict[str, type[BaseModel]] = {}
        for topic, model in TOPICS.items():
            schema = json.dumps(inline_refs(model.model_json_schema()), separators=(",", ":")).encode()
            schema_id = self._writer.register_schema(
                name=SCHEMA_PREFIX + model.__name__, encoding="jsonschema", data=schema
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
            self._models[topic] = model
        self._writer.add_metadata("run", dict(info) if info is not None else run_info())
        self._file.flush()
        self._closed = False
        self.records_written = 0
        self.last_log_time_ns: int | None = None
        self.last_data = b""
        """The JSON of the last record :meth:`write` wrote (the live Foxglove feed sends the same bytes)."""
        self._foxglove: Any = None  # the 3-D scene's encoder (SceneEncoder), made at the first write_foxglove
        self._foxglove_channels: dict[str, int] = {}
        self._foxglove_last = -float("inf")  # time.monotonic() of the last scene record
        self.foxglove_min_interval_s = FOXGLOVE_MIN_INTERVAL_S

    @property
    def closed(self) -> bool:
        return self._closed

    def write(self, topic: str, msg: BaseModel, t_s: float | None = None, *, flush: bool = True) -> int:
        """Append ``msg`` on ``topic`` and flush; returns the record's log time (Unix ns).

        ``t_s`` (supervisor time), when given, is stored in the message's ``t_s`` field (for
        models that have one, e.g. an OperatorCommand received without a time). ``flush=False``
        leaves the record in the buffer for the next write's flush: for a group of records written
        together, the last one with ``flush=True`` (a record left unflushed is what a SIGKILL
        loses). Raises KeyError
        for a topic not in TOPICS, TypeError for a message of the wrong model, RuntimeError after
        :meth:`close`, OSError when the disk refuses."""
        model = self._models.get(topic)
        if model is None:
            raise KeyError(f"unknown flight-log topic {topic!r}; topics: {', '.join(self._models)}")
        if type(msg) is not model:
            raise TypeError(f"topic {topic} takes {model.__name__}, got {type(msg).__name__}")
        if t_s is not None and "t_s" in type(msg).model_fields and getattr(msg, "t_s", None) != t_s:
            msg = msg.model_copy(update={"t_s": float(t_s)})
        data = msg.model_dump_json().encode()
        self.last_data = data
        channel = self._channels[topic]
        with self._lock:
            if self._closed:
                raise RuntimeError(f"flight log {self.path} is closed")
            now_ns = time.time_ns()
            self._writer.add_message(channel_id=channel, log_time=now_ns, data=data, publish_time=now_ns)
            if self._foxglove_channels and topic in ("/mission/events", "/safety/decisions"):
                self._mirror_log(topic, msg, now_ns)
            if flush:
                self._file.flush()
            self.records_written += 1
            self.last_log_time_ns = now_ns
        return now_ns

    def flush(self) -> None:
        """Flush what ``write(..., flush=False)`` left in the buffer (a no-op once closed)."""
        with self._lock:
            if not self._closed:
                self._file.flush()

    def write_foxglove(
        self,
        vehicle: Any,
        manipulator: Any,
        profile: Any,
        wall: Mapping[str, Any] | None = None,
        *,
        flush: bool = False,
    ) -> None:
        """The 3-D scene of one state record for Foxglove: ``/foxglove/frames``
        (``foxglove.FrameTransforms``: world, ned, the vehicle {U} and the arm's {H}, {B}, {T},
        {E}) and ``/foxglove/scene`` (``foxglove.SceneUpdate``: backbone, vehicle, the target),
        protobuf-encoded with foxglove-sdk's schemas (:mod:`tiltx_mission.flightlog.foxglove`).

        The channels are registered at the first call (a log without it has none); from then on
        every ``/mission/events`` and ``/safety/decisions`` record :meth:`write` writes is also
        written to ``/foxglove/log`` (``foxglove.Log``) for Foxglove's Log panel. Unflushed by
        default: call it before the state group's records, whose last one flushes. It never
        raises for a bad state: a failure is logged once and the scene is left out from then on
        (the flight log's own records go on); RuntimeError after :meth:`close` as for
        :meth:`write`. At most one scene per :data:`FOXGLOVE_MIN_INTERVAL_S` of wall time: calls
        in between write nothing."""
        if not self.foxglove_due():
            return
        from tiltx_mission.flightlog import foxglove as fx

        if self._foxglove is None:
            self._foxglove = fx.SceneEncoder(profile)
        enc = self._foxglove.encode(vehicle, manipulator, wall, profile)
        if enc is not None:
            self.write_foxglove_encoded(enc.t_ns, enc.frames, enc.scene, flush=flush)

    def foxglove_due(self) -> bool:
        """Whether a scene given now would be written (:data:`FOXGLOVE_MIN_INTERVAL_S` since the
        last one); a caller that encodes the scene itself asks before it does."""
        return time.monotonic() - self._foxglove_last >= self.foxglove_min_interval_s - 1e-3

    def write_foxglove_encoded(self, t_ns: int, frames: bytes, scene: bytes, *, flush: bool = False) -> None:
        """Write one scene already encoded (``/foxglove/frames`` and ``/foxglove/scene`` records of
        :meth:`tiltx_mission.flightlog.foxglove.FoxgloveScene.encode`, made at ``t_ns``): what
        :meth:`write_foxglove` does after encoding, for a caller that shares one encoding between
        the log and the live Foxglove server. It writes whether or not :meth:`foxglove_due`."""
        from tiltx_mission.flightlog import foxglove as fx

        self._foxglove_last = time.monotonic()
        with self._lock:
            if self._closed:
                raise RuntimeError(f"flight log {self.path} is closed")
            if not self._foxglove_channels:
                for topic, name in fx.SCHEMAS.items():
                    sid = self._writer.register_schema(
                        name=name, encoding=fx.SCHEMA_ENCODING, data=fx.schema_bytes(topic)
                    )
                    self._foxglove_channels[topic] = self._writer.register_channel(
                        topic=topic, message_encoding=fx.MESSAGE_ENCODING, schema_id=sid
                    )
            for topic, data in ((fx.FRAMES_TOPIC, frames), (fx.SCENE_TOPIC, scene)):
                self._writer.add_message(
                    channel_id=self._foxglove_channels[topic], log_time=t_ns, data=data, publish_time=t_ns
                )
            if flush:
                self._file.flush()
            self.records_written += 2
            self.last_log_time_ns = t_ns

    def _mirror_log(self, topic: str, msg: BaseModel, now_ns: int) -> None:
        """``/foxglove/log``: an event or decision for Foxglove's Log panel (under the lock)."""
        from tiltx_mission.flightlog import foxglove as fx

        try:
            rec = fx.log_record(topic, msg.model_dump(mode="json"), now_ns)
        except Exception:  # never at the cost of the flight log's own record
            log.exception("the Foxglove log record could not be made")
            return
        if rec is not None:
            self._writer.add_message(
                channel_id=self._foxglove_channels[fx.LOG_TOPIC], log_time=now_ns, data=rec, publish_time=now_ns
            )
            self.records_written += 1

    def close(self, outcome: str | None = None, exit_code: int | None = None, **extra: Any) -> None:
        """Write ``run_end`` (outcome such as completed/aborted/failsafe/setup_error, exit code,
        end time, record count), the summary and the footer; close the file. Idempotent."""
        with self._lock:
            if self._closed:
                return
            end: dict[str, str] = {
                "outcome": outcome or "",
                "exit_code": "" if exit_code is None else str(exit_code),
                "ended_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
                "records": str(self.records_written),
            }
            for key, value in extra.items():
                end[key] = _text(value)
            try:
                self._writer.add_metadata("run_end", end)
                self._writer.finish()
            finally:
                self._closed = True
                self._file.close()

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close(outcome=None if exc_type is None else "error")
