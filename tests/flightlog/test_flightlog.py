"""Flight log: round trip of every topic, torn files, recovery, thread safety, the conventions."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tiltx_mission.flightlog import (
    SCHEMA_PREFIX,
    FlightLogError,
    FlightLogWriter,
    read_log,
    read_typed,
    recover,
    run_info,
)
from tiltx_mission.messages import TOPICS, OperatorCommand, VehicleState

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def write_samples(path: Path, samples: dict, repeat: int = 1) -> FlightLogWriter:
    w = FlightLogWriter(path, run_info(mission="wall_inspection", profile="tiltx_paper", argv=["tiltx-mission", "run"]))
    for _ in range(repeat):
        for topic, msg in samples.items():
            w.write(topic, msg)
    return w


def test_every_topic_round_trips(tmp_path: Path, samples: dict) -> None:
    assert set(samples) == set(TOPICS), "the samples must cover every flight-log topic"
    path = tmp_path / "run.mcap"
    write_samples(path, samples).close(outcome="completed", exit_code=0)
    typed = list(read_typed(path))
    assert [r.topic for r in typed] == list(samples)
    for rec in typed:
        assert rec.msg == samples[rec.topic], rec.topic
    raw = list(read_log(path))
    assert raw[0].data == json.loads(samples[raw[0].topic].model_dump_json())
    # t_s convention: the message's t_s, or t_end_s for bench samples
    by_topic = {r.topic: r for r in raw}
    assert by_topic["/vehicle/state"].t_s == 12.5
    assert by_topic["/bench/samples"].t_s == 13.1


def test_complete_file_is_standard_mcap_with_schemas(tmp_path: Path, samples: dict) -> None:
    path = tmp_path / "run.mcap"
    write_samples(path, samples).close(outcome="completed", exit_code=0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(TOPICS)
        for topic, channel in topics.items():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == SCHEMA_PREFIX + TOPICS[topic].__name__
            text = schema.data.decode()
            assert "$ref" not in text and "$defs" not in text, topic
            props = json.loads(text)["properties"]
            assert set(props) == set(TOPICS[topic].model_fields)
        vec = json.loads(summary.schemas[topics["/vehicle/state"].schema_id].data)["properties"]["position_ned_m"]
        tuple_schema = next(v for v in vec["anyOf"] if v.get("type") == "array")
        assert tuple_schema["items"] == {"type": "number"} and tuple_schema["minItems"] == tuple_schema["maxItems"] == 3
        assert summary.statistics is not None
        assert summary.statistics.message_count == len(samples)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        # the summary CRC checks out
        f.seek(0)
        assert make_reader(f, validate_crcs=True).get_summary() is not None
        # log_time and publish_time are the wall clock, in ns
        times = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
    assert all(lt == pt for lt, pt in times)
    assert meta["run"]["mission"] == "wall_inspection"
    assert meta["run"]["profile"] == "tiltx_paper"
    assert json.loads(meta["run"]["command_line"]) == ["tiltx-mission", "run"]
    assert meta["run"]["tiltx_mission_version"]
    assert meta["run_end"]["outcome"] == "completed"
    assert meta["run_end"]["exit_code"] == "0"
    stream = read_log(path).drain()
    assert not stream.torn
    assert stream.metadata["run_end"]["records"] == str(len(samples))


def test_run_info_extras_become_text(tmp_path: Path) -> None:
    info = run_info(mission="m", mission_file=tmp_path / "m.yaml", time_scale=10.0, faults=["servo:tilt@5s"])
    assert info["mission_file"] == str(tmp_path / "m.yaml")
    assert info["time_scale"] == "10.0" and json.loads(info["faults"]) == ["servo:tilt@5s"]
    path = tmp_path / "run.mcap"
    FlightLogWriter(path, info).close(outcome="completed", exit_code=0, reason=None, log_path=path)
    meta = read_log(path).drain().metadata
    assert meta["run"]["mission_file"] == str(tmp_path / "m.yaml")
    assert meta["run_end"]["log_path"] == str(path) and meta["run_end"]["reason"] == "null"


def test_t_s_argument_fills_the_message_time(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with FlightLogWriter(path) as w:
        w.write("/operator/commands", OperatorCommand(command="abort"), t_s=4.25)
    (rec,) = read_typed(path)
    assert rec.t_s == 4.25
    assert isinstance(rec.msg, OperatorCommand) and rec.msg.t_s == 4.25


def test_writer_rejects_misuse(tmp_path: Path, samples: dict) -> None:
    w = FlightLogWriter(tmp_path / "run.mcap")
    with pytest.raises(KeyError, match="unknown flight-log topic"):
        w.write("/nope", samples["/vehicle/state"])
    with pytest.raises(TypeError, match="takes VehicleState"):
        w.write("/vehicle/state", samples["/mocap/poses"])
    w.close()
    w.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        w.write("/vehicle/state", samples["/vehicle/state"])


def test_records_are_on_disk_as_soon_as_write_returns(tmp_path: Path, samples: dict) -> None:
    """No buffering inside the process: another reader sees every written record before close."""
    path = tmp_path / "run.mcap"
    w = write_samples(path, samples)
    seen = read_log(path)
    assert [r.topic for r in seen] == list(samples)
    assert seen.torn  # not closed yet: no footer
    w.close()


def test_torn_at_any_byte_reads_a_clean_prefix(tmp_path: Path, samples: dict) -> None:
    path = tmp_path / "run.mcap"
    w = write_samples(path, samples, repeat=2)
    data_end = path.stat().st_size
    w.close()
    full = [(r.topic, r.data) for r in read_log(path)]
    blob = path.read_bytes()
    first_msg_at = blob.index(samples["/vehicle/state"].model_dump_json().encode()) - 40
    cut_path = tmp_path / "cut.mcap"
    offsets = [*range(first_msg_at, data_end, 11), *range(data_end - 64, data_end + 1)]
    for cut in offsets:
        cut_path.write_bytes(blob[:cut])
        stream = read_log(cut_path)
        got = [(r.topic, r.data) for r in stream]
        assert stream.torn, cut
        assert got == full[: len(got)], cut
    # cut exactly at the end of the data (a kill after the last flush): nothing lost
    cut_path.write_bytes(blob[:data_end])
    assert len(list(read_log(cut_path))) == len(full)


def test_recover_makes_a_torn_file_seekable(tmp_path: Path, samples: dict) -> None:
    path = tmp_path / "run.mcap"
    w = write_samples(path, samples, repeat=3)
    torn_size = path.stat().st_size
    w.close()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[: torn_size - 100])  # the last record cut in the middle
    with open(torn, "rb") as f, pytest.raises(Exception):  # noqa: B017 - any error: the seeking reader needs a footer
        make_reader(f).get_summary()
    expected = [(r.topic, r.log_time_ns, r.data) for r in read_log(torn)]
    assert len(expected) == 3 * len(samples) - 1
    out = tmp_path / "fixed.mcap"
    report = recover(torn, out)
    assert report.was_torn and report.messages == len(expected) and report.bytes_dropped > 0
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "recovered file must be indexed"
        assert summary.statistics is not None and summary.statistics.message_count == len(expected)
        got = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in reader.iter_messages()]
        # seeking works: only one topic, from the index
        vehicle = list(reader.iter_messages(topics=["/vehicle/state"]))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert got == expected
    assert len(vehicle) == 3
    assert meta["run"]["mission"] == "wall_inspection"
    assert meta["recovered"]["was_torn"] == "true"
    assert "run_end" not in meta
    # and our own reader reads the recovered file as complete
    assert not read_log(out).drain().torn
    with pytest.raises(FlightLogError, match="different file"):
        recover(out, out)


def test_concurrent_writers_from_threads(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    w = FlightLogWriter(path)
    n_threads, n_each = 4, 200
    start = threading.Barrier(n_threads)

    def work(k: int) -> None:
        start.wait()
        for i in range(n_each):
            w.write("/vehicle/state", VehicleState(t_s=float(i), yaw_rad=float(k)))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    w.close()
    recs = list(read_typed(path))
    assert len(recs) == n_threads * n_each
    for k in range(n_threads):
        assert [r.t_s for r in recs if r.msg.yaw_rad == k] == [float(i) for i in range(n_each)]  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "no such file"), (b"", "empty file"), (b"hello world, not mcap", "not an MCAP file")],
)
def test_bad_files_are_user_errors(tmp_path: Path, content: bytes | None, message: str) -> None:
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FlightLogError, match=message):
        list(read_log(path))
    with pytest.raises(FlightLogError, match="is a folder"):
        read_log(tmp_path)
