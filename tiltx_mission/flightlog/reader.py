"""Reading flight logs, complete or torn, with the streaming MCAP reader.

:func:`read_log` never seeks and never needs the summary: it reads records in file order and
stops cleanly at the first incomplete record (the torn end of a killed writer), setting
:attr:`LogStream.torn`. Anything that is not an MCAP file raises :class:`FlightLogError`
(a :class:`~tiltx_mission.errors.UserError`, so the CLI prints one line).

Bounded against hostile or garbled files (each limit raises :class:`FlightLogError` naming the
file and the byte where it was crossed): a file larger than :data:`MAX_LOG_BYTES` is refused
before reading; a record longer than :data:`MAX_LOG_RECORD_BYTES`, or a field inside a record
claiming more, is corrupt; a read never asks for more bytes than the file still holds (a length
past the end is a torn file, found without allocating it); a record of opcode 0 (zeros, not a
record) is corrupt, and more than :data:`MAX_LOG_UNKNOWN_RECORDS` records of unknown kinds end
the read; the schemas, channels and metadata kept while reading are at most
:data:`MAX_LOG_DEFINITIONS` records of :data:`MAX_LOG_DEFINITION_BYTES` bytes in all. A message
whose JSON is nested too deeply to parse is counted in :attr:`LogStream.bad_records`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from pydantic import BaseModel, ValidationError

from tiltx_mission.errors import UserError
from tiltx_mission.messages import TOPICS


class FlightLogError(UserError):
    """A flight-log file is missing, unreadable or not an MCAP file."""


MAX_LOG_BYTES = 4 * 2**30
"""Largest flight log read (4 GiB, about 14 h of a flight's records at the supervisor's rates)."""
MAX_LOG_RECORD_BYTES = 64 * 2**20
"""Longest single MCAP record (this program writes records of a few kB, unchunked)."""
MAX_LOG_UNKNOWN_RECORDS = 10_000
"""Most records of a kind the MCAP library does not know (skipped) before the read stops."""
MAX_LOG_DEFINITIONS = 10_000
"""Most schema, channel and metadata records kept while reading a log."""
MAX_LOG_DEFINITION_BYTES = 64 * 2**20
"""Most bytes of schema, channel and metadata records kept while reading a log."""


class LogBoundError(FlightLogError, McapError):
    """A flight log crossed one of the reader's bounds (a :class:`FlightLogError` that the MCAP
    reader's own error handling also treats as a corrupt file)."""


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB" if n >= 2**20 else f"{n} bytes"


class LogRecord(NamedTuple):
    topic: str
    log_time_ns: int
    """Wall clock when written, Unix nanoseconds."""
    t_s: float | None
    """Supervisor time of the record (``data['t_s']``, or ``t_end_s`` for bench samples)."""
    data: dict[str, Any]
    """The JSON message; empty for a channel of another encoding (the protobuf ``/foxglove/*``
    channels, whose schema is the protobuf descriptor in the log; tests/foxglove_helpers.py decodes them)."""


class TypedRecord(NamedTuple):
    topic: str
    log_time_ns: int
    t_s: float | None
    msg: BaseModel


class _Strict:
    """A read-only stream that raises EndOfFile on a short read, so that a record cut in the
    middle ends the stream instead of producing a garbled record."""

    def __init__(self, f: IO[bytes], name: str | None = None) -> None:
        self._f = f
        self.name = name if name is not None else str(getattr(f, "name", "flight log"))
        self.offset = 0
        self._size = self._file_size()

    def _file_size(self) -> int:
        try:
            return os.fstat(self._f.fileno()).st_size
        except (OSError, AttributeError, ValueError):  # not a real file (tests pass BytesIO)
            return MAX_LOG_BYTES

    def read(self, n: int = -1) -> bytes:
        if n is not None and n >= 0:
            if n > MAX_LOG_RECORD_BYTES:
                raise LogBoundError(
                    f"{self.name}: corrupt MCAP at byte {self.offset}: a field of {n} bytes, longer than "
                    f"the {_mib(MAX_LOG_RECORD_BYTES)} limit of a record"
                )
            if n > self._size - self.offset:
                self._size = self._file_size()  # the file may be growing (a log being written)
                if n > self._size - self.offset:
                    raise EndOfFile()  # cut short: torn, and nothing is allocated for it
        data = self._f.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise EndOfFile()
        self.offset += len(data)
        return data


_KNOWN_OPCODES = frozenset(int(op) for op in Opcode)


class _BoundedStreamReader(StreamReader):
    """The streaming reader with a bound on skipped records: opcode 0 (zeros, garbage) is no
    record; unknown kinds are skipped at most :data:`MAX_LOG_UNKNOWN_RECORDS` times."""

    def __init__(self, strict: _Strict) -> None:
        super().__init__(strict, emit_chunks=True, record_size_limit=MAX_LOG_RECORD_BYTES)  # type: ignore[arg-type]
        self._strict = strict
        self._unknown = 0

    def _read_record(self, opcode: int, length: int) -> Any:
        if opcode not in _KNOWN_OPCODES:
            where = f"{self._strict.name}: corrupt MCAP at byte {self._strict.offset - 9}"
            if opcode == 0:
                raise LogBoundError(f"{where}: opcode 0x00 is not a record (zeros or garbage in the file)")
            self._unknown += 1
            if self._unknown > MAX_LOG_UNKNOWN_RECORDS:
                raise LogBoundError(
                    f"{where}: more than {MAX_LOG_UNKNOWN_RECORDS} records of unknown kinds (the limit); "
                    "not a flight log of this program"
                )
        return super()._read_record(opcode, length)


def _decompress_bounded(chunk: Chunk, where: str) -> bytes:
    """A chunk's records, decompressed to at most :data:`MAX_LOG_RECORD_BYTES` (a small chunk
    can declare, and inflate to, any size: neither is trusted)."""
    limit = MAX_LOG_RECORD_BYTES
    if chunk.uncompressed_size > limit:
        raise LogBoundError(
            f"{where}: a chunk of {chunk.uncompressed_size} bytes uncompressed, more than the {_mib(limit)} limit"
        )
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd":
            import zstandard

            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as zr:
                data = zr.read(limit + 1)
        elif chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=limit + 1)
        else:
            raise LogBoundError(
                f"{where}: a chunk compressed with {chunk.compression!r}, which this reader cannot read"
            )
    except ImportError as exc:
        raise LogBoundError(f"{where}: a chunk compressed with {chunk.compression!r}: {exc}") from None
    except LogBoundError:
        raise
    except Exception as exc:  # the decompressors' own errors (zstandard.ZstdError, RuntimeError)
        raise LogBoundError(f"{where}: a chunk that does not decompress ({exc})") from None
    if len(data) > limit:
        raise LogBoundError(f"{where}: a chunk that inflates beyond the {_mib(limit)} limit")
    return data


def _chunk_records(chunk: Chunk, where: str) -> list[McapRecord]:
    data = _decompress_bounded(chunk, where)
    try:
        return breakup_chunk(dataclasses.replace(chunk, compression="", data=data, uncompressed_size=len(data)))
    except (EndOfFile, struct.error, UnicodeDecodeError, McapError, ValueError) as exc:
        raise LogBoundError(f"{where}: a chunk whose records are garbled ({type(exc).__name__})") from None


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
    try:
        size = os.fstat(f.fileno()).st_size
    except OSError:  # pragma: no cover
        size = 0
    if size > MAX_LOG_BYTES:
        f.close()
        raise FlightLogError(
            f"{p}: {size / 2**30:.1f} GiB, larger than the {MAX_LOG_BYTES / 2**30:.0f} GiB limit of flight logs; "
            "is it the right file?"
        )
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
        self._strict = _Strict(self._file, str(self.path))
        self.header: Header | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.footer: Footer | None = None
        self.torn = False
        self.end_offset = 0
        self.bad_records = 0
        self._definitions = 0
        self._definition_bytes = 0
        self._records = self._iter()

    def _keep(self, size: int) -> None:
        """Account for a kept schema/channel/metadata record of ``size`` bytes (bounded)."""
        self._definitions += 1
        self._definition_bytes += size
        if self._definitions > MAX_LOG_DEFINITIONS or self._definition_bytes > MAX_LOG_DEFINITION_BYTES:
            raise LogBoundError(
                f"{self.path}: corrupt MCAP at byte {self.end_offset}: more than {MAX_LOG_DEFINITIONS} schema, "
                f"channel and metadata records or {_mib(MAX_LOG_DEFINITION_BYTES)} of them (the limits); "
                "not a flight log of this program"
            )

    def _flat(self) -> Iterator[tuple[McapRecord, int]]:
        """The file's records with chunks opened (bounded), each with its size in the file."""
        for record in _BoundedStreamReader(self._strict).records:
            start = self.end_offset
            self.end_offset = self._strict.offset
            if isinstance(record, Chunk):
                where = f"{self.path}: corrupt MCAP at byte {start}"
                for inner in _chunk_records(record, where):
                    yield inner, 0
                yield record, self.end_offset - start
            else:
                yield record, self.end_offset - start

    def _iter(self) -> Iterator[LogRecord]:
        try:
            for record, size in self._flat():
                if isinstance(record, Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is None:
                        self.bad_records += 1
                        continue
                    if self._topics is not None and channel.topic not in self._topics:
                        continue
                    if channel.message_encoding != "json":  # Foxglove's protobuf channels
                        yield LogRecord(channel.topic, record.log_time, None, {})
                        continue
                    try:
                        data = json.loads(record.data)
                    except (ValueError, UnicodeDecodeError, RecursionError):
                        self.bad_records += 1
                        continue
                    if not isinstance(data, dict):
                        self.bad_records += 1
                        continue
                    yield LogRecord(channel.topic, record.log_time, record_t_s(data), data)
                elif isinstance(record, Channel):
                    self._keep(size)
                    self.channels[record.id] = record
                elif isinstance(record, Schema):
                    self._keep(size)
                    self.schemas[record.id] = record
                elif isinstance(record, Metadata):
                    self._keep(size)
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
        except LogBoundError:
            self.torn = True
            raise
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
