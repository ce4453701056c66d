"""Hostile flight logs (issue 16, "Bad input"): arbitrary bytes, huge declared lengths, torn and
gigantic files, zip-bomb chunks — each gives a FlightLogError naming the file (or a torn read),
quickly and without allocating what the file claims."""

from __future__ import annotations

import contextlib
import io
import struct
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from tiltx_mission.flightlog import FlightLogError, FlightLogWriter, read_log, read_typed, recover, run_info
from tiltx_mission.flightlog.reader import (
    MAX_LOG_BYTES,
    MAX_LOG_DEFINITIONS,
    MAX_LOG_RECORD_BYTES,
    MAX_LOG_UNKNOWN_RECORDS,
)

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

MAGIC = b"\x89MCAP0\r\n"


def _s(text: str | bytes) -> bytes:
    data = text.encode() if isinstance(text, str) else text
    return struct.pack("<I", len(data)) + data


def record(opcode: int, body: bytes, length: int | None = None) -> bytes:
    return bytes([opcode]) + struct.pack("<Q", len(body) if length is None else length) + body


HEADER = record(0x01, _s("") + _s("hostile"))


def channel(cid: int, topic: str = "/t") -> bytes:
    return record(0x04, struct.pack("<HH", cid, 0) + _s(topic) + _s("json") + struct.pack("<I", 0))


def message(cid: int, data: bytes) -> bytes:
    return record(0x05, struct.pack("<HIQQ", cid, 0, 1, 1) + data)


def chunk(records: bytes, *, compression: str = "", declared: int | None = None) -> bytes:
    body = (
        struct.pack("<QQQI", 0, 0, len(records) if declared is None else declared, 0)
        + _s(compression)
        + struct.pack("<Q", len(records))
        + records
    )
    return record(0x06, body)


def write(tmp_path: Path, data: bytes, name: str = "hostile.mcap") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def drain(path: Path):
    return read_log(path).drain()


def peak_alloc_bytes(fn) -> int:
    tracemalloc.start()
    try:
        with contextlib.suppress(FlightLogError):
            fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ------------------------------------------------------------------ declared lengths


def test_record_longer_than_the_limit_is_corrupt_and_named(tmp_path: Path) -> None:
    p = write(tmp_path, MAGIC + HEADER + record(0x05, b"\0" * 30, length=2**62))
    with pytest.raises(FlightLogError, match=rf"^{p}: corrupt MCAP at byte \d+: .*(limit|length)"):
        drain(p)


def test_length_past_the_end_of_the_file_is_torn_without_allocating_it(tmp_path: Path) -> None:
    p = write(tmp_path, MAGIC + HEADER + record(0x05, b"\0" * 30, length=MAX_LOG_RECORD_BYTES - 1))
    stream = drain(p)
    assert stream.torn and stream.end_offset == len(MAGIC + HEADER)
    assert peak_alloc_bytes(lambda: drain(p)) < 4 * 2**20


def test_field_claiming_gigabytes_inside_a_small_record_is_not_allocated(tmp_path: Path) -> None:
    # A channel whose topic string claims 4 GiB - 1 bytes, in a record of 20.
    body = struct.pack("<HH", 1, 0) + struct.pack("<I", 2**32 - 1) + b"/t" + b"\0" * 12
    p = write(tmp_path, MAGIC + HEADER + record(0x04, body))
    at = len(MAGIC + HEADER) + 9 + 4 + 4  # the field itself: after opcode, length, ids and its own length
    with pytest.raises(FlightLogError, match=rf"^{p}: corrupt MCAP at byte {at}: a field of {2**32 - 1} bytes"):
        drain(p)
    body = struct.pack("<HH", 1, 0) + struct.pack("<I", MAX_LOG_RECORD_BYTES) + b"/t"
    p2 = write(tmp_path, MAGIC + HEADER + record(0x04, body), "past_end.mcap")
    assert drain(p2).torn
    assert peak_alloc_bytes(lambda: drain(p2)) < 4 * 2**20


# ------------------------------------------------------------------ garbage, zeros, floods of records


def test_zeros_after_the_magic_are_corrupt_at_once(tmp_path: Path) -> None:
    p = tmp_path / "zeros.mcap"
    with p.open("wb") as f:
        f.write(MAGIC + HEADER)
        f.truncate(2**30)  # sparse: 1 GiB of zeros, a billion-step loop of empty records before
    with pytest.raises(FlightLogError, match=rf"^{p}: corrupt MCAP at byte {len(MAGIC + HEADER)}: opcode 0x00"):
        drain(p)


def test_a_flood_of_unknown_records_ends_the_read(tmp_path: Path) -> None:
    ok = MAGIC + HEADER + record(0x80, b"") * MAX_LOG_UNKNOWN_RECORDS
    assert drain(write(tmp_path, ok, "ok.mcap")).torn
    p = write(tmp_path, ok + record(0x80, b""))
    with pytest.raises(FlightLogError, match=rf"^{p}: .*more than {MAX_LOG_UNKNOWN_RECORDS} records of unknown kinds"):
        drain(p)


def test_definitions_kept_while_reading_are_bounded(tmp_path: Path) -> None:
    data = MAGIC + HEADER + b"".join(channel(i % 65536, f"/t{i}") for i in range(MAX_LOG_DEFINITIONS + 1))
    p = write(tmp_path, data)
    with pytest.raises(FlightLogError, match=rf"^{p}: .*more than {MAX_LOG_DEFINITIONS} schema, channel and metadata"):
        drain(p)


def test_deeply_nested_json_message_is_a_bad_record(tmp_path: Path) -> None:
    p = write(tmp_path, MAGIC + HEADER + channel(1) + message(1, b"[" * 200_000) + message(1, b'{"t_s": 1.5}'))
    stream = read_log(p)
    recs = list(stream)
    assert [r.data for r in recs] == [{"t_s": 1.5}] and stream.bad_records == 1 and stream.torn


def test_gigantic_file_is_refused_before_reading(tmp_path: Path) -> None:
    p = tmp_path / "huge.mcap"
    with p.open("wb") as f:
        f.write(MAGIC + HEADER)
        f.truncate(MAX_LOG_BYTES + 1)  # sparse
    with pytest.raises(FlightLogError, match=rf"^{p}: 4\.0 GiB, larger than the 4 GiB limit of flight logs"):
        read_log(p)
    with pytest.raises(FlightLogError, match=rf"^{p}: 4\.0 GiB, larger than the 4 GiB limit"):
        recover(p, tmp_path / "out.mcap")


# ------------------------------------------------------------------ chunks (other tools' MCAP files)


def test_chunked_log_of_another_tool_is_read(tmp_path: Path) -> None:
    p = tmp_path / "chunked.mcap"
    with p.open("wb") as f:
        w = Writer(f, chunk_size=64)
        w.start()
        cid = w.register_channel("/t", "json", 0)
        for i in range(20):
            w.add_message(cid, i, b'{"t_s": %d}' % i, i)
        w.finish()
    stream = read_log(p)
    assert [r.t_s for r in stream] == [float(i) for i in range(20)] and not stream.torn


def test_chunk_declaring_a_huge_uncompressed_size_is_corrupt(tmp_path: Path) -> None:
    inner = channel(1) + message(1, b"{}")
    p = write(tmp_path, MAGIC + HEADER + chunk(inner, declared=2**40))
    with pytest.raises(FlightLogError, match=rf"^{p}: corrupt MCAP at byte \d+: a chunk of {2**40} bytes uncompressed"):
        drain(p)


def test_zstd_bomb_chunk_inflates_only_to_the_limit(tmp_path: Path) -> None:
    bomb = zstandard.compress(b"\0" * (MAX_LOG_RECORD_BYTES + 2**20))  # a few kB, declares 65 MiB
    p = write(tmp_path, MAGIC + HEADER + chunk(bomb, compression="zstd", declared=100))
    with pytest.raises(FlightLogError, match=rf"^{p}: .*a chunk that inflates beyond the 64 MiB limit"):
        drain(p)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "brotli"])
def test_chunk_of_garbage_is_corrupt(tmp_path: Path, compression: str) -> None:
    p = write(tmp_path, MAGIC + HEADER + chunk(b"\x12\x34garbage" * 10, compression=compression))
    with pytest.raises(FlightLogError, match=rf"^{p}: corrupt MCAP at byte \d+: a chunk "):
        drain(p)


# ------------------------------------------------------------------ torn at every offset; fuzz


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    from tiltx_mission.messages import Event, EventLevel, VehicleState

    p = tmp_path_factory.mktemp("good") / "run.mcap"
    w = FlightLogWriter(p, run_info(mission="m", profile="p", argv=["tiltx-mission", "run"]))
    for i in range(5):
        w.write("/vehicle/state", VehicleState(t_s=float(i), connected=True))
        w.write("/mission/events", Event(t_s=float(i), level=EventLevel.info, source="t", kind="k", message="m"))
    w.close(outcome="completed", exit_code=0)
    return p.read_bytes()


def test_log_cut_at_any_offset_reads_as_torn(good_log: bytes, tmp_path: Path) -> None:
    full = write(tmp_path, good_log, "full.mcap")
    n_full = len(list(read_log(full)))
    assert n_full == 10
    for cut in range(8, len(good_log), max(1, len(good_log) // 200)):
        p = write(tmp_path, good_log[:cut], "cut.mcap")
        stream = read_log(p)
        n = len(list(stream))
        assert stream.torn and n <= n_full, cut


_FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _check_reads(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.mcap"
        p.write_bytes(data)
        for read in (lambda: read_log(p).drain(), lambda: list(read_typed(p))):
            try:
                read()
            except FlightLogError as exc:
                assert str(exc).startswith(f"{p}: "), str(exc)


@_FUZZ
@given(st.binary(max_size=400), st.sampled_from([b"", MAGIC, MAGIC + HEADER]))
def test_fuzz_random_bytes_give_only_flight_log_errors(data: bytes, prefix: bytes) -> None:
    _check_reads(prefix + data)


@_FUZZ
@given(st.data())
def test_fuzz_mutated_log_gives_only_flight_log_errors(good_log: bytes, data: st.DataObject) -> None:
    buf = bytearray(good_log)
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(buf)))
    _check_reads(bytes(buf[:cut]))


def test_log_info_on_garbage_is_one_line_naming_the_file(tmp_path: Path) -> None:
    p = write(tmp_path, MAGIC + HEADER + record(0x05, b"", length=2**62))
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "log", "info", str(p)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and str(p) in r.stderr and "corrupt MCAP" in r.stderr


def test_bounded_reader_works_on_an_in_memory_stream() -> None:
    from tiltx_mission.flightlog.reader import _Strict

    s = _Strict(io.BytesIO(b"abc"), "mem")
    assert s.read(2) == b"ab" and s.offset == 2
