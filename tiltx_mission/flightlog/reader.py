"""Reading flight logs, complete or torn, with the streaming MCAP reader.

:func:`read_log` never seeks and never needs the summary: it reads records in file order and
stops cleanly at the first incomplete record (the torn end of a killed writer), setting
:attr:`LogStream.torn`. Anything that is not an MCAP file raises :class:`FlightLogError`
(a :class:`~tiltx_mission.errors.UserError`, so the CLI prints one line).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from pydantic import BaseModel, ValidationError

from tiltx_mission.errors import UserError
from tiltx_mission.messages import TOPICS


class FlightLogError(UserError):
    """A flight-log file is missing, unreadable or not an MCAP file."""


class LogRecord(NamedTuple):
    topic: str
    log_time_ns: int
    """Wall clock when written, Unix nanoseconds."""
    t_s: float | None
    """Supervisor time of the record (``data['t_s']``, or ``t_end_s`` for bench samples)."""
    data: dict[str, Any]


class TypedRecord(NamedTuple):
    topic: str
    log_time_ns: int
    t_s: float | None
    msg: BaseModel


class _Strict:
    """A read-only stream that raises EndOfFile on a short read, so that a record cut in the
    middle ends the stream instead of producing a garbled record."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.offset = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise EndOfFile()
        self.offset += len(data)
        return data


def record_t_s(data: dict[str, Any]) -> float | None:
    for key in ("t_s", "t_end_s"):
        value = data.get(key)
        if isinstance(value, int | float):
            return float(value)
    return None


def open_checked(path: str | os.PathLike[str]) -> IO[bytes]:
    p = Path(path)
    if not p.exists():
        raise FlightLogError(f"{p}: no such file")
    if p.is_dir():
        raise FlightLogError(f"{p}: is a folder, expected an MCAP flight log")
    try:
        f = open(p, "rb")  # noqa: SIM115 - the caller closes it
    except OSError as exc:
        raise FlightLogError(f"{p}: cannot open: {exc.strerror or exc}") from exc
    head = f.read(8)
    f.seek(0)
    if head != b"\x89MCAP0\r\n":
        f.close()
        what = "empty file" if not head else "not an MCAP file (bad magic)"
        raise FlightLogError(f"{p}: {what}; expected an MCAP flight log")
    return f


class LogStream(Iterator[LogRecord]):
    """Iterator over a log's messages in file order (= write order), with what it saw on the way.

    After (or during) iteration: :attr:`header`, :attr:`metadata` (name → dict, e.g. ``run``,
    ``run_end``), :attr:`schemas`, :attr:`channels` (id → Channel), :attr:`torn` (no footer:
    the writer did not close the file), :attr:`end_offset` (bytes of complete records) and
    :attr:`bad_records` (messages whose JSON did not parse; skipped)."""

    def __init__(self, path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> None:
        self.path = Path(path)
        self._topics = None if topics is None else set(topics)
        self._file = open_checked(self.path)
        self._strict = _Strict(self._file)
        self.header: Header | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.footer: Footer | None = None
        self.torn = False
        self.end_offset = 0
        self.bad_records = 0
        self._records = self._iter()

    def _iter(self) -> Iterator[LogRecord]:
        reader = StreamReader(self._strict, record_size_limit=1 << 30)  # type: ignore[arg-type]
        try:
            for record in reader.records:
                self.end_offset = self._strict.offset
                if isinstance(record, Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is None:
                        self.bad_records += 1
                        continue
                    if self._topics is not None and channel.topic not in self._topics:
                        continue
                    try:
                        data = json.loads(record.data)
                    except (ValueError, UnicodeDecodeError):
                        self.bad_records += 1
                        continue
                    if not isinstance(data, dict):
                        self.bad_records += 1
                        continue
                    yield LogRecord(channel.topic, record.log_time, record_t_s(data), data)
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Header):
                    self.header = record
                elif isinstance(record, Footer):
                    self.footer = record
        except (EndOfFile, struct.error, UnicodeDecodeError):
            self.torn = True
        except InvalidMagic:
            # The trailing magic after the footer is missing or wrong: treat as torn.
            self.torn = True
        except McapError as exc:
            self.torn = True
            raise FlightLogError(f"{self.path}: corrupt MCAP at byte {self.end_offset}: {exc}") from exc
        finally:
            self._file.close()
        if self.footer is None:
            self.torn = True

    def __next__(self) -> LogRecord:
        return next(self._records)

    def __iter__(self) -> LogStream:
        return self

    def drain(self) -> LogStream:
        """Read to the end (for the metadata and torn state only)."""
        for _ in self:
            pass
        return self

    def close(self) -> None:
        self._records.close()  # type: ignore[attr-defined]
        self._file.close()


def read_log(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> LogStream:
    """Messages of the log at ``path`` (optionally only ``topics``) as :class:`LogRecord`, in file
    order. Works on torn files (see :class:`LogStream`)."""
    return LogStream(path, topics)


def read_typed(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Iterator[TypedRecord]:
    """Like :func:`read_log` but each message parsed into its model from ``TOPICS``. Topics the
    project does not know are skipped; a message that no longer matches its model raises
    FlightLogError naming the topic and time."""
    for rec in read_log(path, topics):
        model = TOPICS.get(rec.topic)
        if model is None:
            continue
        try:
            msg = model.model_validate(rec.data)
        except ValidationError as exc:
            raise FlightLogError(
                f"{path}: record on {rec.topic} at log time {rec.log_time_ns} ns does not match "
                f"{model.__name__}: {exc.errors()[0]['msg']}"
            ) from exc
        yield TypedRecord(rec.topic, rec.log_time_ns, rec.t_s, msg)
