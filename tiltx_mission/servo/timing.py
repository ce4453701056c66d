"""Bus timing: how long a servo cycle takes on the wire, and the loop rate a bus allows.

One formula, used by three parts that must agree: the emulator's wire model (how long it holds a
reply back), ``servo check`` (the rate these settings allow) and the benchmark (the limit it
measures against). From ``shared/notes/dynamixel.md``:

* A byte costs 10 bit times (8N1): ``bytes × 10 / baud`` seconds.
* Each status packet is preceded by the servo's Return Delay Time (register 9, 2 µs units).
* The USB adapter (FTDI in the U2D2) hands received bytes to the host on its latency-timer grid:
  a transaction that is over on the wire after ``t`` is seen by the host at ``ceil(t / L) · L``
  (``L`` = latency timer; 16 ms by default, 1 ms when set; 0 = no adapter, as on a bare pty).

Packet sizes (Protocol 2.0, without stuffing): instruction header+id+len+inst+crc = 10 bytes;
a status packet is 11 + N bytes for N data bytes; sync write = 14 + n·(1 + N); sync read =
14 + n; fast sync read reply = 8 + n·(N + 4) (one packet; one return delay, see the emulator).

Example, the notes' table: five servos, 4-byte goal and 4-byte position: 39 + 19 + 5·15 = 133
bytes; at 1 Mbaud and RDT 0 that is 1.33 ms, 752 Hz without an adapter, 500 Hz with a 1 ms
latency timer, 62.5 Hz with the default 16 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

BITS_PER_BYTE = 10


def byte_time_s(baud: int) -> float:
    return BITS_PER_BYTE / float(baud)


def status_packet_bytes(n_data: int) -> int:
    return 11 + n_data


def sync_write_bytes(n_servos: int, n_data: int) -> int:
    return 14 + n_servos * (1 + n_data)


def sync_read_bytes(n_servos: int) -> int:
    return 14 + n_servos


def fast_sync_read_reply_bytes(n_servos: int, n_data: int) -> int:
    return 8 + n_servos * (n_data + 4)


def round_up_to_latency(t_s: float, latency_s: float) -> float:
    """When the host sees bytes that were complete on the wire ``t_s`` after the transaction
    started: the next tick of the adapter's latency timer (no rounding when ``latency_s`` is 0)."""
    if latency_s <= 0:
        return t_s
    # tolerate float noise so that exactly 2 ms stays 2 ms
    return math.ceil(t_s / latency_s - 1e-9) * latency_s


@dataclass(frozen=True)
class CycleTiming:
    """One control cycle: sync write of goals + (fast) sync read of states."""

    baud: int
    return_delay_s: float
    latency_s: float
    n_servos: int = 5
    write_bytes_per_servo: int = 4
    read_bytes_per_servo: int = 4
    fast_read: bool = False

    @property
    def wire_bytes(self) -> int:
        n = self.n_servos
        write = sync_write_bytes(n, self.write_bytes_per_servo)
        req = sync_read_bytes(n)
        if self.fast_read:
            reply = fast_sync_read_reply_bytes(n, self.read_bytes_per_servo)
        else:
            reply = n * status_packet_bytes(self.read_bytes_per_servo)
        return write + req + reply

    @property
    def status_packets(self) -> int:
        return 1 if self.fast_read else self.n_servos

    @property
    def wire_s(self) -> float:
        """Time on the wire: bytes at this baud plus one return delay per status packet."""
        return self.wire_bytes * byte_time_s(self.baud) + self.status_packets * self.return_delay_s

    @property
    def period_s(self) -> float:
        """Shortest cycle the bus allows, the latency timer included."""
        return round_up_to_latency(self.wire_s, self.latency_s)

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s


def bus_limit_hz(
    baud: int,
    return_delay_s: float,
    latency_s: float,
    *,
    n_servos: int = 5,
    write_bytes_per_servo: int = 4,
    read_bytes_per_servo: int = 4,
    fast_read: bool = False,
) -> float:
    """Loop rate the bus allows (the notes' formula for these settings)."""
    return CycleTiming(
        baud, return_delay_s, latency_s, n_servos, write_bytes_per_servo, read_bytes_per_servo, fast_read
    ).rate_hz
