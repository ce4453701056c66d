"""Decoding Foxglove's protobuf messages in tests: from the schema a log or a live server carries
(the serialised ``FileDescriptorSet`` that foxglove-sdk publishes), with the ``protobuf`` package,
into plain dicts shaped like Foxglove's JSON schemas (``timestamp`` as ``{"sec", "nsec"}``, enums
as numbers, every field present), so that a test reads a record the way Foxglove does."""

from __future__ import annotations

from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message


@cache
def message_class(name: str, descriptor_set: bytes) -> type[Message]:
    """The protobuf class of message ``name`` (``foxglove.SceneUpdate``) from its descriptor set."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(name: str, descriptor_set: bytes, data: bytes) -> dict[str, Any]:
    """One message as a dict (raises google.protobuf.message.DecodeError on bad bytes)."""
    msg = message_class(name, descriptor_set)()
    msg.ParseFromString(data)
    return to_dict(msg)


def to_dict(msg: Message) -> dict[str, Any]:
    if msg.DESCRIPTOR.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": msg.seconds, "nsec": msg.nanos}  # type: ignore[attr-defined]
    out: dict[str, Any] = {}
    for field in msg.DESCRIPTOR.fields:
        value = getattr(msg, field.name)
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if field.is_repeated:
                out[field.name] = [to_dict(v) for v in value]
            else:
                out[field.name] = to_dict(value)
        elif field.is_repeated:
            out[field.name] = list(value)
        else:
            out[field.name] = value
    return out


class RawRecord(NamedTuple):
    topic: str
    log_time_ns: int
    schema_name: str
    schema_encoding: str
    message_encoding: str
    data: dict[str, Any]


def foxglove_records(path: Path, prefix: str = "/foxglove/") -> Iterator[RawRecord]:
    """The records of the ``/foxglove/*`` channels of an MCAP log, decoded by their schemas
    (protobuf, or the JSON of logs written before the protobuf channels)."""
    import json

    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        for rec in StreamReader(f, skip_magic=False).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels[rec.channel_id]
                if not ch.topic.startswith(prefix):
                    continue
                sc = schemas[ch.schema_id]
                proto = ch.message_encoding == "protobuf"
                data = decode(sc.name, sc.data, rec.data) if proto else json.loads(rec.data)
                yield RawRecord(ch.topic, rec.log_time, sc.name, sc.encoding, ch.message_encoding, data)
