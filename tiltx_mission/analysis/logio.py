"""Reading a flight log for the analysis: the one place that knows how the log is stored.

The flight log is an MCAP file, one channel per topic of :data:`tiltx_mission.messages.TOPICS`,
message encoding ``json``. It is read with the streaming reader (a log torn by a crash is read up to
its last complete record). Only the topics the analysis needs are decoded into their models.

This module reads MCAP with the ``mcap`` package directly; when :mod:`tiltx_mission.flightlog`
lands, :func:`iter_records` is the one function to switch to its ``read_log``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltx_mission.errors import UserError
from tiltx_mission.messages import BenchSample, ManipulatorState, MocapPose


@dataclass(frozen=True)
class Record:
    topic: str
    log_time_ns: int
    data: dict[str, Any]


def iter_records(path: str | Path, topics: set[str] | None = None) -> Iterator[Record]:
    """Every message of the log (optionally only ``topics``), in file order, JSON-decoded."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    p = Path(path)
    try:
        stream = p.open("rb")
    except FileNotFoundError:
        raise UserError(f"{p}: no such flight log") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot read ({exc.strerror})") from None
    channels: dict[int, Channel] = {}
    with stream:
        reader = StreamReader(stream)
        try:
            for rec in reader.records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or (topics is not None and ch.topic not in topics):
                        continue
                    if ch.message_encoding != "json":
                        continue
                    try:
                        data = json.loads(rec.data)
                    except ValueError:
                        raise UserError(f"{p}: message on {ch.topic} at {rec.log_time} ns is not JSON") from None
                    yield Record(ch.topic, rec.log_time, data)
        except EndOfFile:
            if not channels:
                raise UserError(f"{p}: empty, or not an MCAP flight log") from None
            return  # torn at the end (crash while logging): keep what was complete
        except McapError as exc:
            if not channels:
                raise UserError(f"{p}: not an MCAP flight log ({exc})") from None
            return


@dataclass
class LogData:
    """What the analysis uses from a flight log."""

    samples: list[BenchSample] = field(default_factory=list)
    states: list[ManipulatorState] = field(default_factory=list)
    mocap: list[MocapPose] = field(default_factory=list)


def load_log(path: str | Path) -> LogData:
    """Bench samples, manipulator states and mocap poses of a flight log, each sorted by time."""
    out = LogData()
    wanted = {"/bench/samples", "/manipulator/state", "/mocap/poses"}
    for rec in iter_records(path, wanted):
        try:
            if rec.topic == "/bench/samples":
                out.samples.append(BenchSample.model_validate(rec.data))
            elif rec.topic == "/manipulator/state":
                out.states.append(ManipulatorState.model_validate(rec.data))
            else:
                out.mocap.append(MocapPose.model_validate(rec.data))
        except ValueError as exc:
            first = str(exc).splitlines()[0]
            raise UserError(f"{path}: a message on {rec.topic} does not match its schema: {first}") from None
    out.samples.sort(key=lambda s: s.t_start_s)
    out.states.sort(key=lambda s: s.t_s)
    out.mocap.sort(key=lambda m: m.t_s)
    return out


class LogWriter:
    """A minimal MCAP writer with the flight log's layout (json messages, jsonschema schemas, one
    channel per topic of :data:`~tiltx_mission.messages.TOPICS`; log time = ``t_s`` in ns),
    unchunked so that a killed recorder leaves a readable file. Used by ``mocap record``/``mocap
    import`` and by tests; the supervisor's flight log is :mod:`tiltx_mission.flightlog`'s."""

    def __init__(self, path: str | Path) -> None:
        from mcap.writer import Writer

        self._f = Path(path).open("wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, use_chunking=False)
        self._w.start(profile="", library="tiltx-mission")
        self._channels: dict[str, int] = {}

    def write(self, topic: str, msg: Any, t_s: float) -> None:
        from tiltx_mission.messages import TOPICS

        ch = self._channels.get(topic)
        if ch is None:
            model = TOPICS[topic]
            sid = self._w.register_schema(
                name=model.__name__, encoding="jsonschema", data=json.dumps(model.model_json_schema()).encode()
            )
            ch = self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        t_ns = max(0, round(t_s * 1e9))
        self._w.add_message(ch, log_time=t_ns, data=msg.model_dump_json().encode(), publish_time=t_ns)
        self._f.flush()  # each record reaches the OS at once: a killed recorder loses nothing written

    def close(self) -> None:
        self._w.finish()
        self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
