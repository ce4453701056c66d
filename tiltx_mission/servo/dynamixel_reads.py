"""The state read of each cycle: one sync or fast sync read of the 18-byte state block.

:class:`StateReader` owns the read mode (``read_mode``: the one in use; ``auto`` probes the fast
read at configure and falls back to sync when fast reads keep failing where a sync retry works)
and turns blocks into :class:`~tiltx_mission.servo.bus.ServoReading`: the read with its retries
and the missing-servo check (:meth:`~StateReader.read`), the pipelined read of a stream
(:meth:`~StateReader.request`, then :meth:`~StateReader.take` at the next cycle), the probe of
the fast read, and the decoding of a block (multi-turn offset, watchdog trip). It asks the
:class:`~.dynamixel_setup.Configurator` for the state map before a read and for the recovery of
a servo whose canary says it lost its RAM; it tells :class:`~.dynamixel_setup.Offsets` each raw
position and the :class:`~.dynamixel_writes.Watchdog` each register 98 it read. The bytes go
through the :class:`~.dynamixel_transport.Transport`. See "Reads" in the module docstring of
:mod:`tiltx_mission.servo.dynamixel`."""

from __future__ import annotations

import time
from typing import Literal

from tiltx_mission.profile import ReadMode, Servos
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import BusCorrupt, BusError, BusTimeout, ServoMissing, ServoReading
from tiltx_mission.servo.dynamixel_setup import Configurator, Offsets
from tiltx_mission.servo.dynamixel_transport import Transport, log
from tiltx_mission.servo.dynamixel_writes import Watchdog

FAST_FALLBACK_LIMIT = 3  # auto mode: fast reads that failed where a sync retry worked, before sync for good


class StateReader:
    """The state reads and the read mode (see the module docstring). Owner-thread methods."""

    def __init__(
        self,
        transport: Transport,
        servos: Servos,
        read_mode: ReadMode,
        configurator: Configurator,
        offsets: Offsets,
        watchdog: Watchdog,
    ) -> None:
        self._transport = transport
        self._ids = servos.ids
        self._model_number = servos.model_number
        self._configurator = configurator
        self._offsets = offsets
        self._watchdog = watchdog
        self.read_mode_requested: ReadMode = read_mode
        self._mode: Literal["sync", "fast"] = "fast" if read_mode == "fast" else "sync"
        self._fast_fallbacks = 0

    @property
    def read_mode(self) -> Literal["sync", "fast"]:
        """The read in use: ``auto`` is sync until :meth:`choose_read_mode` found the fast one works."""
        return self._mode

    # ---- states -----------------------------------------------------------------------------
    def read(self, fast_failed: bool = False) -> dict[int, ServoReading]:
        """All servos' states in one transaction, with the retries; after them, the servos that
        do not answer a ping are :class:`ServoMissing`."""
        ids = list(self._ids)
        self._configurator.ensure_mapped(ids)
        try:
            blocks = self.read_blocks(ids, fast_failed)
        except (BusTimeout, BusCorrupt) as exc:
            t = self._transport
            missing = [i for i in ids if not t.answers(i, t.scan_timeout_ms())]
            if missing:
                raise ServoMissing(missing, t.missing_text(missing)) from exc
            raise
        return self._states(ids, blocks, time.monotonic())

    def request(self) -> tuple[bool, float]:
        """Send the state read's request and return without its reply (a stream takes it at its
        next cycle: :meth:`take`); (fast read?, request time)."""
        ids = list(self._ids)
        self._configurator.ensure_mapped(ids)
        fast = self._mode == "fast"
        self._transport.group_read_request(ids, fast)
        return fast, self._transport.last_tx

    def take(self, fast: bool, t_request: float) -> dict[int, ServoReading]:
        """The reply to :meth:`request`: it has come in meanwhile. A reply that is not there
        whole by its packet timeout, or is garbled, is read again the synchronous way, with the
        usual retries and the missing-servo check (:meth:`read`)."""
        ids = list(self._ids)
        t = self._transport
        try:
            blocks = t.group_read_reply(ids, fast)
        except (BusTimeout, BusCorrupt):
            t.count("retries")
            t.drain()
            return self.read(fast_failed=fast)
        return self._states(ids, blocks, t_request)

    def _states(self, ids: list[int], blocks: dict[int, tuple[bytes, int]], t: float) -> dict[int, ServoReading]:
        out: dict[int, ServoReading] = {}
        for i in ids:
            data, err = blocks[i]
            if data[ct.OFS_CANARY] != ct.STATE_CANARY:
                data, err = self._configurator.recover_lost_ram(i)
            out[i] = self._decode(i, data, bool(err & proto.ERR_ALERT), t)
        return out

    def read_blocks(self, ids: list[int], fast_failed: bool = False) -> dict[int, tuple[bytes, int]]:
        """The state blocks, with ``retries`` (:meth:`Transport.retrying`). In ``auto`` mode a
        retry after a failed fast read is a sync read; once sync retries have worked
        ``FAST_FALLBACK_LIMIT`` times where the fast read failed, the bus stays on sync (logged).
        ``fast_failed``: a fast read failed already (a stream's pipelined one)."""
        t = self._transport

        def attempt() -> dict[int, tuple[bytes, int]]:
            nonlocal fast_failed
            fast = self._mode == "fast" and not (fast_failed and self.read_mode_requested == "auto")
            try:
                blocks = t.group_read(ids, fast)
            except (BusTimeout, BusCorrupt):
                fast_failed = fast_failed or fast
                raise
            if fast_failed and not fast:
                self._fast_fallbacks += 1
                if self._fast_fallbacks >= FAST_FALLBACK_LIMIT:
                    self._mode = "sync"
                    log.warning(
                        "%s: %d fast sync reads failed where a sync read then worked; using sync read from now on",
                        t.port_name,
                        self._fast_fallbacks,
                    )
            return blocks

        return t.retrying(attempt)

    def _decode(self, dxl_id: int, d: bytes, alert: bool, t: float) -> ServoReading:
        hw_error, torque, moving, current, velocity, raw_pos, voltage, temperature, watchdog, _canary = (
            ct.STATE_STRUCT.unpack(d)
        )
        return ServoReading(
            id=dxl_id,
            position_rad=ct.ticks_to_rad(self._offsets.unfold(dxl_id, raw_pos)),
            velocity_rad_s=velocity * ct.RAD_S_PER_VELOCITY_UNIT,
            current_a=current * ct.CURRENT_UNIT_A,
            temperature_c=float(temperature),
            voltage_v=voltage * ct.VOLTAGE_UNIT_V,
            hardware_error=hw_error,
            alert=alert,
            moving=bool(moving),
            t_s=t,
            torque_enabled=bool(torque),
            watchdog_tripped=self._watchdog.report(dxl_id, watchdog < 0),
        )

    # ---- the read mode ---------------------------------------------------------------------------
    def probe_fast(self) -> str | None:
        """Do the servos answer a fast sync read? None if they do, else why not. The probe is one
        fast sync read of Model Number (read-only, no indirect map needed): it must come back
        whole (the SDK's CRC, every servo's segment in order with its own CRC) and every model
        number must be the profile's. The fast read is a newer instruction (ROBOTIS added it to
        the SDK in 3.8); firmware without it stays silent, which costs one packet timeout."""
        t = self._transport
        ids = list(self._ids)
        it = ct.BY_NAME["model_number"]
        try:
            blocks = t.group_read(ids, True, it.address, it.size)
        except BusError as exc:
            t.drain()
            return str(exc)
        wrong = [i for i in ids if int.from_bytes(blocks[i][0], "little") != self._model_number]
        if wrong:
            return f"{', '.join(t.name(i) for i in wrong)}: model number read back wrong"
        return None

    def choose_read_mode(self) -> None:
        """``auto``: the fast sync read if :meth:`probe_fast` finds that every servo answers it,
        else the sync read."""
        if self.read_mode_requested != "auto":
            return
        why = self.probe_fast()
        ok = why is None
        self._mode = "fast" if ok else "sync"
        if ok:
            log.info("%s: the servos answer a fast sync read; using it", self._transport.port_name)
        else:
            log.info("%s: no usable fast sync read (%s); using sync read", self._transport.port_name, why)
