"""The serial port under dynamixel-sdk: :class:`SelectPortHandler`, which waits for a reply in
``select()`` on the port's fd instead of the SDK's busy spin and writes with ``os.write``; and the
FTDI latency timer of a USB serial port (Linux sysfs), from which the packet timeouts follow."""

from __future__ import annotations

import contextlib
import os
import select
import time
from pathlib import Path

import dynamixel_sdk as sdk
import serial
from dynamixel_sdk import port_handler as sdk_port_handler

WRITE_TIMEOUT_S = 0.1  # a packet that the OS cannot take within this is a TX failure


SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


def latency_timer_path(port: str) -> Path:
    """Where Linux keeps the FTDI latency timer of ``port`` (symlinks resolved)."""
    return SYSFS_USB_SERIAL / Path(os.path.realpath(port)).name / "latency_timer"


def read_latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer of a USB serial port (Linux sysfs), or None (pty, other OS)."""
    try:
        path = latency_timer_path(port)
    except OSError:
        return None
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


class SelectPortHandler(sdk.PortHandler):
    """``PortHandler`` that sleeps in ``select()`` until bytes arrive or the packet deadline
    passes, instead of spinning. Packet timeouts use ``latency_timer_ms`` (the SDK hard-codes
    16 ms) plus ``extra_timeout_ms`` (return delays of a group read)."""

    def __init__(self, port_name: str, latency_timer_ms: float = sdk_port_handler.LATENCY_TIMER) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = float(latency_timer_ms)
        self.extra_timeout_ms = 0.0
        self.low_latency = False
        self.waits = 0
        self._rx = bytearray()  # read from the OS, not yet asked for by the SDK
        self.cleared = False  # cleared (clearPort) and nothing read since: a packet after it needs no clearing

    def setupPort(self, cflag_baud: int) -> bool:
        ok = bool(super().setupPort(cflag_baud))
        # FTDI low-latency flag: a real ttyUSB accepts it, a pty raises (ENOTTY). Guarded.
        try:
            self.ser.set_low_latency_mode(True)
            self.low_latency = True
        except (ValueError, OSError, AttributeError, NotImplementedError):
            self.low_latency = False
        return ok

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + 2.0 * self.latency_timer_ms + 2.0 + self.extra_timeout_ms
        )

    def clearPort(self) -> None:
        self._rx.clear()
        super().clearPort()
        self.cleared = True

    def readPort(self, length: int) -> bytes:
        """At most ``length`` bytes. What the OS has is read in one go and kept: the status
        packets of a sync read come back to back, and the SDK asks for each in two or more
        pieces (header, then the rest) — one ``read()`` serves several of those asks."""
        buf = self._rx
        self.cleared = False
        if len(buf) < length:
            self._fill()
            if not buf:
                remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
                if remaining_ms <= 0:
                    return b""
                self.waits += 1
                select.select([self.ser.fd], [], [], remaining_ms / 1000.0 + 0.0002)
                self._fill()
        out = bytes(buf[:length])
        del buf[:length]
        return out

    def peek(self, length: int) -> bytes:
        """The first ``length`` bytes that came in, waiting in ``select()`` until they are all
        there or the packet deadline (``setPacketTimeout``) has passed — fewer then. They stay
        in the buffer: :meth:`consume` takes them, or the SDK's ``rxPacket`` reads them as
        usual (a reply the stream's own parse does not take: late, garbled, stuffed)."""
        buf = self._rx
        self.cleared = False
        while len(buf) < length:
            self._fill()
            if len(buf) >= length:
                break
            remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
            if remaining_ms <= 0:
                break
            self.waits += 1
            select.select([self.ser.fd], [], [], remaining_ms / 1000.0 + 0.0002)
        return bytes(buf[:length])

    def consume(self, length: int) -> None:
        """Drop the first ``length`` bytes of what :meth:`peek` returned."""
        del self._rx[:length]

    def _fill(self) -> None:
        with contextlib.suppress(BlockingIOError):
            self._rx += os.read(self.ser.fd, 4096)

    def writePort(self, packet: list[int] | bytes) -> int:
        """``os.write`` on the port's fd; bytes written. pyserial's ``write`` follows every write
        with a ``select()`` for writability even when all of it went out; this waits only when
        the OS buffer is full, at most ``WRITE_TIMEOUT_S`` (then the SDK reports a TX failure)."""
        data = memoryview(bytes(packet))
        fd = self.ser.fd
        sent = 0
        deadline = None
        while sent < len(data):
            try:
                sent += os.write(fd, data[sent:])
            except BlockingIOError:
                now = time.monotonic()
                deadline = now + WRITE_TIMEOUT_S if deadline is None else deadline
                if now >= deadline:
                    break
                select.select([], [fd], [], deadline - now)
            except OSError as exc:  # the adapter went away (EIO): what pyserial raises
                raise serial.SerialException(f"write failed: {exc}") from exc
        return sent
