"""SIGKILL of a process that is writing the flight log: the log stays readable and loses at
most the last 200 ms (a bound on data loss, not a speed assertion)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from tiltx_mission.flightlog import read_log, read_typed, recover
from tiltx_mission.messages import VehicleState

CHILD = r"""
import sys, time
from tiltx_mission.flightlog import FlightLogWriter, run_info
from tiltx_mission.messages import VehicleState
w = FlightLogWriter(sys.argv[1], run_info(mission="sigkill-drill"))
i = 0
while True:
    w.write("/vehicle/state", VehicleState(t_s=i * 0.005, position_ned_m=(float(i), 0.0, 0.0)))
    i += 1
    if i == 50:
        print("ready", flush=True)
    time.sleep(0.005)  # the writer's pace (~200 Hz), in the child
"""

BOUND_NS = 200_000_000


def test_sigkill_loses_at_most_200_ms(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        assert ready, "the writer did not start within 60 s"
        assert proc.stdout.readline().strip() == "ready"
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stream = read_log(path)
    recs = list(stream)
    assert stream.torn, "a killed writer leaves no footer"
    assert stream.metadata["run"]["mission"] == "sigkill-drill"
    assert len(recs) >= 50
    # no holes: every record up to the last one that reached the file is there
    typed = [r.msg for r in read_typed(path)]
    assert all(isinstance(m, VehicleState) and m.position_ned_m is not None for m in typed)
    xs = [m.position_ned_m[0] for m in typed if isinstance(m, VehicleState) and m.position_ned_m is not None]
    assert xs == [float(i) for i in range(len(typed))]
    last_ns = recs[-1].log_time_ns
    assert last_ns <= kill_ns
    assert kill_ns - last_ns <= BOUND_NS, f"lost {(kill_ns - last_ns) / 1e6:.1f} ms before the kill"
    # and the torn file recovers into one seeking tools open
    out = tmp_path / "recovered.mcap"
    report = recover(path, out)
    assert report.messages == len(recs)
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages(topics=["/vehicle/state"])) == len(recs)
