"""Turning a torn flight log (a killed writer left no summary and no footer) into a complete one.

The output is rewritten from everything the streaming reader could read: the same schemas,
channels (same topics, in the same order), metadata and messages, as a chunked, indexed MCAP
(zstd-compressed when ``zstandard`` is installed) that seeking readers open without scanning. A
``recovered`` metadata record says where it came from and what was lost. Works on complete
files too (it then just re-indexes them).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from tiltx_mission.flightlog.reader import FlightLogError, _Strict, open_checked
from tiltx_mission.flightlog.writer import LIBRARY


@dataclass(frozen=True)
class RecoverReport:
    path_in: Path
    path_out: Path
    messages: int
    was_torn: bool
    bytes_read: int
    bytes_dropped: int
    """Bytes after the last complete record (the torn tail), 0 for a complete file."""


def _compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401
    except ImportError:  # pragma: no cover - zstandard comes with mcap's extras here
        return CompressionType.NONE
    return CompressionType.ZSTD


def recover(path_in: str | os.PathLike[str], path_out: str | os.PathLike[str]) -> RecoverReport:
    """Write a complete MCAP at ``path_out`` with every complete record of ``path_in``.

    ``path_out`` may not be ``path_in``. The output is written to a temporary file beside it and
    renamed into place, so a failure never leaves a half-written output."""
    src = Path(path_in)
    dst = Path(path_out)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise FlightLogError(f"{dst}: the output must be a different file from the input")
    size = src.stat().st_size if src.exists() else 0
    f = open_checked(src)
    strict = _Strict(f)
    tmp = dst.with_name(dst.name + ".part")
    dst.parent.mkdir(parents=True, exist_ok=True)
    messages = 0
    torn = True
    good_offset = 0
    try:
        with open(tmp, "wb") as out:
            writer = Writer(out, compression=_compression())
            started = False
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            try:
                for record in StreamReader(strict, record_size_limit=1 << 30).records:  # type: ignore[arg-type]
                    good_offset = strict.offset
                    if not started:
                        profile = getattr(record, "profile", "")
                        writer.start(profile=profile, library=f"{LIBRARY} (recovered)")
                        started = True
                    if isinstance(record, Schema):
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                    elif isinstance(record, Channel):
                        channel_ids[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            schema_ids.get(record.schema_id, 0),
                            dict(record.metadata),
                        )
                    elif isinstance(record, Message):
                        new_id = channel_ids.get(record.channel_id)
                        if new_id is None:
                            continue
                        writer.add_message(new_id, record.log_time, record.data, record.publish_time, record.sequence)
                        messages += 1
                    elif isinstance(record, Metadata):
                        writer.add_metadata(record.name, dict(record.metadata))
                    elif isinstance(record, Attachment):
                        writer.add_attachment(
                            record.create_time, record.log_time, record.name, record.media_type, record.data
                        )
                    elif isinstance(record, Footer):
                        torn = False
            except (EndOfFile, InvalidMagic, struct.error, UnicodeDecodeError):
                pass
            if not started:
                writer.start(library=f"{LIBRARY} (recovered)")
            dropped = max(0, size - good_offset) if torn else 0
            writer.add_metadata(
                "recovered",
                {
                    "source": str(src),
                    "was_torn": str(torn).lower(),
                    "messages": str(messages),
                    "bytes_dropped": str(dropped),
                },
            )
            writer.finish()
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        f.close()
    return RecoverReport(src, dst, messages, torn, good_offset, dropped)
