"""The flight log: one MCAP file per run that Foxglove, PlotJuggler and our own tools open.

Conventions (written once here, tested in ``tests/flightlog``):

* **Format.** Standard MCAP. One channel per topic of :data:`tiltx_mission.messages.TOPICS`,
  message encoding ``json`` (the model's ``model_dump_json``), schema encoding ``jsonschema``
  (the model's JSON schema with every ``$ref`` inlined, so that tools without ``$ref`` support
  see the full structure). Schema names are ``tiltx_mission.<ModelName>``.
* **Times.** Each record's MCAP ``log_time`` and ``publish_time`` are the wall clock (Unix
  nanoseconds) when the record was written. The supervisor's clock (``t_s``, seconds from the
  start of the run, simulated time with ``--time-scale``) is inside the message data; for
  :class:`~tiltx_mission.messages.BenchSample` the record's ``t_s`` is its ``t_end_s``.
* **Run information.** The first record after the header is an MCAP *metadata* record named
  ``run`` (mission, profile, command line, versions, start time; all strings). A clean
  :meth:`FlightLogWriter.close` adds a metadata record named ``run_end`` (outcome, exit code,
  end time) before the summary and footer. A log without ``run_end`` was not closed: the process
  died (SIGKILL, power) or is still running.
* **Crash safety.** Records are written unchunked and the file is flushed to the operating
  system after every record, so a SIGKILL of the writing process loses nothing that
  :meth:`FlightLogWriter.write` returned from (the bound we promise is 200 ms; the data on disk
  after a kill is what the kernel had). It does not fsync, so a power cut can lose more.
  A torn file (no summary, no footer) is read by :func:`read_log` (streaming) up to its last
  complete record; :func:`recover` rewrites it as a complete, chunked and indexed MCAP that
  seeking readers (``mcap.reader.make_reader``, Foxglove) open efficiently.
* **Threads.** :class:`FlightLogWriter` is thread-safe (one lock around each record): the
  supervisor's tasks and the loop-stall watchdog's thread may both write.
"""

from tiltx_mission.flightlog.reader import (
    FlightLogError,
    LogRecord,
    LogStream,
    TypedRecord,
    read_log,
    read_typed,
)
from tiltx_mission.flightlog.recover import RecoverReport, recover
from tiltx_mission.flightlog.writer import SCHEMA_PREFIX, FlightLogWriter, run_info

__all__ = [
    "SCHEMA_PREFIX",
    "FlightLogError",
    "FlightLogWriter",
    "LogRecord",
    "LogStream",
    "RecoverReport",
    "TypedRecord",
    "read_log",
    "read_typed",
    "recover",
    "run_info",
]
