"""Reading a flight log for the analysis: the one place the analysis touches the log's storage.

The flight log (:mod:`tiltx_mission.flightlog`) is an MCAP file, one channel per topic of
:data:`tiltx_mission.messages.TOPICS`, message encoding ``json``; it is read with
:func:`tiltx_mission.flightlog.read_log` (streaming, so a log torn by a crash is read up to its
last complete record). Times come from the messages' own ``t_s`` / ``t_start_s`` / ``t_end_s``
(the supervisor's clock), never from MCAP's log time (the wall clock at writing).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tiltx_mission.errors import UserError
from tiltx_mission.flightlog import LogRecord, read_log
from tiltx_mission.messages import BenchSample, ManipulatorState, MocapPose


def iter_records(path: str | Path, topics: set[str] | None = None) -> Iterator[LogRecord]:
    """Every message of the log (optionally only ``topics``), in file order, JSON-decoded."""
    yield from read_log(path, topics)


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
