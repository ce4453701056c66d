"""Cost of the flight log's flush-per-record policy: ``python -m tiltx_mission.flightlog.bench``.

Prints the time per record of :class:`FlightLogWriter.write` (serialise + write + flush) for a
full ManipulatorState with five servos, against the same MCAP writes without the flush, measured
in the same run. A benchmark, not a test: figures are noisy on a shared machine.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from tiltx_mission.flightlog.writer import FlightLogWriter
from tiltx_mission.messages import ArmConfig, ManipulatorState, MoveStatus, ServoState


def sample() -> ManipulatorState:
    cfg = ArmConfig(tilt_rad=1.57, extension_m=0.1, kappa_per_m=2.0, phi_rad=0.3)
    servos = [
        ServoState(role=r, id=i + 1, position_rad=0.1 * i, velocity_rad_s=0.0, current_a=0.1, temperature_c=35.0)
        for i, r in enumerate(("tendon1", "tendon2", "tendon3", "tilt", "telescope"))
    ]
    return ManipulatorState(
        t_s=1.0,
        status=MoveStatus.moving,
        commanded=cfg,
        measured=cfg,
        tip_position_u_m=(0.1, 0.0, 0.3),
        tip_q_u=(1.0, 0.0, 0.0, 0.0),
        tip_position_ned_m=(1.0, 2.0, -1.5),
        tracking_error_rad=0.01,
        servos=servos,
    )


def main(n: int = 5000) -> None:
    msg = sample()
    data = msg.model_dump_json().encode()
    with tempfile.TemporaryDirectory() as d:
        w = FlightLogWriter(Path(d) / "a.mcap")
        t0 = time.perf_counter()
        for _ in range(n):
            w.write("/manipulator/state", msg)
        per_flushed = (time.perf_counter() - t0) / n
        w.close()
        with open(Path(d) / "b.mcap", "wb") as f:
            raw = Writer(f, use_chunking=False, compression=CompressionType.NONE)
            raw.start()
            ch = raw.register_channel("/x", "json", raw.register_schema("x", "jsonschema", b"{}"))
            t0 = time.perf_counter()
            for _ in range(n):
                msg.model_dump_json()
                raw.add_message(ch, time.time_ns(), data, time.time_ns())
            per_unflushed = (time.perf_counter() - t0) / n
            raw.finish()
    print(f"record size: {len(data)} bytes, {n} records")
    print(f"FlightLogWriter.write (flush per record): {per_flushed * 1e6:8.1f} µs/record")
    print(f"same serialise + MCAP write, no flush:     {per_unflushed * 1e6:8.1f} µs/record")
    print(f"ratio flushed / unflushed: {per_flushed / per_unflushed:.2f}")
    print(f"at 200 records/s the flushed writer uses {per_flushed * 200 * 100:.3f} % of a core")


if __name__ == "__main__":
    main()
