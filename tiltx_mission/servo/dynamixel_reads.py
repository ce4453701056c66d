"""The state read of each cycle: one sync or fast sync read of the 18-byte state block.

Here: the indirect map that gathers the state items into one block (``_ensure_map``); the read's
request and reply (``_group_read_request``, ``_group_read_reply``: a fast read's reply checked
segment by segment), its retries and the fall-back from fast to sync read (``_read_blocks``);
the probe of the fast read and the choice at configure (``_choose_read_mode``); the decoding of a
block into a :class:`~tiltx_mission.servo.bus.ServoReading` (multi-turn offset, watchdog trip);
and a servo that lost its RAM behind our back (the canary, ``_recover_lost_ram``). See "Reads"
in the module docstring of :mod:`tiltx_mission.servo.dynamixel`."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import dynamixel_sdk as sdk

from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.bus import BusCorrupt, BusError, BusTimeout, ServoMissing, ServoReading
from tiltx_mission.servo.dynamixel_core import DynamixelCore, log

FAST_FALLBACK_LIMIT = 3  # auto mode: fast reads that failed where a sync retry worked, before sync for good


class StateReads(DynamixelCore):
    """The bus's state reads (see the module docstring)."""

    if TYPE_CHECKING:  # the setup layer's (dynamixel_setup.py)

        def desired_settings(self) -> dict[int, list[tuple[str, int]]]: ...

    # ---- states -----------------------------------------------------------------------------
    async def read_states(self) -> dict[int, ServoReading]:
        return await self._call(self._read_states)

    def _read_states(self, fast_failed: bool = False) -> dict[int, ServoReading]:
        ids = list(self.ids)
        self._ensure_map([i for i in ids if i not in self._mapped])
        try:
            blocks = self._read_blocks(ids, fast_failed)
        except (BusTimeout, BusCorrupt) as exc:
            missing = [i for i in ids if not self._answers(i, self.scan_timeout_ms())]
            if missing:
                raise ServoMissing(missing, self._missing_text(missing)) from exc
            raise
        return self._states(ids, blocks, time.monotonic())

    def _request_states(self) -> tuple[bool, float]:
        """Send the state read's request and return without its reply (a stream takes it at its
        next cycle: :meth:`_take_states`); (fast read?, request time)."""
        ids = list(self.ids)
        self._ensure_map([i for i in ids if i not in self._mapped])
        fast = self.read_mode == "fast"
        self.port_handler.is_using = False
        self._group_read_request(ids, fast)
        return fast, self._last_tx

    def _take_states(self, fast: bool, t_request: float) -> dict[int, ServoReading]:
        """The reply to :meth:`_request_states`: it has come in meanwhile. A reply that is not
        there whole by its packet timeout, or is garbled, is read again the synchronous way,
        with the usual retries and the missing-servo check (:meth:`_read_states`)."""
        ids = list(self.ids)
        try:
            blocks = self._group_read_reply(ids, fast)
        except (BusTimeout, BusCorrupt):
            self.stats["retries"] += 1
            self._drain()
            return self._read_states(fast_failed=fast)
        finally:
            self.port_handler.is_using = False
        return self._states(ids, blocks, t_request)

    def _states(self, ids: list[int], blocks: dict[int, tuple[bytes, int]], t: float) -> dict[int, ServoReading]:
        out: dict[int, ServoReading] = {}
        for i in ids:
            data, err = blocks[i]
            if data[ct.OFS_CANARY] != ct.STATE_CANARY:
                data, err = self._recover_lost_ram(i)
            out[i] = self._decode(i, data, bool(err & proto.ERR_ALERT), t)
        return out

    def _ensure_map(self, ids: list[int]) -> None:
        """Point Indirect Address 1..17 at the state items (:data:`ct.STATE_MAP`): RAM, so after
        every reboot or power cycle again."""
        if not ids:
            return
        data = list(b"".join(a.to_bytes(2, "little") for a in ct.STATE_MAP))

        def write(i: int) -> None:
            result, error = self._ph.writeTxRx(self.port_handler, i, ct.ADDR_INDIRECT_ADDRESS, len(data), data)
            self._check(i, result, error, "write indirect addresses")

        for i in ids:
            # retried like every other transaction (the write is idempotent): one late reply on a
            # loaded machine must not fail the setup
            try:
                self._retrying(lambda i=i: write(i))  # type: ignore[misc]
            except BusTimeout as exc:
                raise ServoMissing([i], f"{self._missing_text([i])} (writing the indirect addresses)") from exc
            self._mapped.add(i)

    def _recover_lost_ram(self, dxl_id: int) -> tuple[bytes, int]:
        """The canary says the servo lost its RAM without our REBOOT (a power cycle or brown-out):
        its turn count is gone too. Restore the map and our RAM settings, and the multi-turn offset
        from the last position we read (best effort: right if the shaft moved less than half a
        turn meanwhile). Torque stays off, as the servo left it."""
        self.stats["ram_lost"] = self.stats.get("ram_lost", 0) + 1
        self._mapped.discard(dxl_id)
        after = self._read_item(dxl_id, "present_position")
        before = self._last_raw.get(dxl_id)
        if before is not None:
            turns = round((before - after) / ct.TICKS_PER_REV)
            self.offset_ticks[dxl_id] = self.offset_ticks.get(dxl_id, 0) + turns * ct.TICKS_PER_REV
        self._restore_ram(dxl_id, after)
        log.warning(
            "%s lost its RAM (power cycle?): position %s before, %d after; multi-turn offset now %d ticks; torque off",
            self._name(dxl_id),
            before,
            after,
            self.offset_ticks.get(dxl_id, 0),
        )
        data, result, error = self._ph.readTxRx(self.port_handler, dxl_id, ct.STATE_BLOCK_ADDRESS, ct.STATE_BLOCK_SIZE)
        self._check(dxl_id, result, error & ~proto.ERR_ALERT, "read state block")
        return bytes(data), int(error)

    def _restore_ram(self, dxl_id: int, raw_position: int) -> None:
        for name, value in self.desired_settings().get(dxl_id, []):
            if not ct.BY_NAME[name].eeprom and value != 0:
                self._write_item(dxl_id, name, value)
        self._write_item(dxl_id, "goal_position", raw_position)  # hold in place when torque comes on
        self._ensure_map([dxl_id])

    async def probe_fast_read(self) -> str | None:
        """Do the servos answer a fast sync read? None if they do, else why not. The probe is one
        fast sync read of Model Number (read-only, no indirect map needed): it must come back
        whole (the SDK's CRC, every servo's segment in order with its own CRC) and every model
        number must be the profile's. The fast read is a newer instruction (ROBOTIS added it to
        the SDK in 3.8); firmware without it stays silent, which costs one packet timeout."""
        return await self._call(self._probe_fast)

    def _probe_fast(self) -> str | None:
        ids = list(self.ids)
        it = ct.BY_NAME["model_number"]
        self.port_handler.is_using = False
        try:
            blocks = self._group_read(ids, True, it.address, it.size)
        except BusError as exc:
            self._drain()
            return str(exc)
        wrong = [i for i in ids if int.from_bytes(blocks[i][0], "little") != self.servos.model_number]
        if wrong:
            return f"{', '.join(self._name(i) for i in wrong)}: model number read back wrong"
        return None

    def _read_blocks(self, ids: list[int], fast_failed: bool = False) -> dict[int, tuple[bytes, int]]:
        """The state blocks, with ``retries`` (:meth:`_retrying`). In ``auto`` mode a retry after
        a failed fast read is a sync read; once sync retries have worked ``FAST_FALLBACK_LIMIT``
        times where the fast read failed, the bus stays on sync (logged). ``fast_failed``: a
        fast read failed already (a stream's pipelined one)."""

        def attempt() -> dict[int, tuple[bytes, int]]:
            nonlocal fast_failed
            fast = self.read_mode == "fast" and not (fast_failed and self.read_mode_requested == "auto")
            try:
                blocks = self._group_read(ids, fast)
            except (BusTimeout, BusCorrupt):
                fast_failed = fast_failed or fast
                raise
            if fast_failed and not fast:
                self._fast_fallbacks += 1
                if self._fast_fallbacks >= FAST_FALLBACK_LIMIT:
                    self.read_mode = "sync"
                    log.warning(
                        "%s: %d fast sync reads failed where a sync read then worked; using sync read from now on",
                        self.port_name,
                        self._fast_fallbacks,
                    )
            return blocks

        return self._retrying(attempt)

    def _group_read(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """``n`` bytes at ``addr`` of each servo (the state block by default) and its status
        error byte, with a sync read or a fast sync read."""
        self._group_read_request(ids, fast, addr, n)
        return self._group_read_reply(ids, fast, n)

    def _group_read_request(
        self, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
    ) -> None:
        """Send a (fast) sync read's instruction packet; its packet timeout runs from now."""
        port = self.port_handler
        result = self._ph.syncReadTx(port, addr, n, ids, len(ids), fast)
        self.stats["transactions"] += 1
        self._last_tx = time.monotonic()
        if result != sdk.COMM_SUCCESS:
            port.is_using = False
            raise BusError(f"{self.port_name}: sync read request failed: {self._ph.getTxRxResult(result)}")

    def _group_read_reply(
        self, ids: list[int], fast: bool, n: int = ct.STATE_BLOCK_SIZE
    ) -> dict[int, tuple[bytes, int]]:
        """The reply to :meth:`_group_read_request`: what has come in, then waiting up to the
        packet timeout that started with the request."""
        port = self.port_handler
        out: dict[int, tuple[bytes, int]] = {}
        if fast:
            rx, result = self._ph.rxPacket(port, True)
            self._raise_comm(ids[0], result, "fast sync read")
            # Each servo's segment ends in a CRC over the packet so far. The SDK checks the last
            # one only, which a garbled byte on the line need not break (the servos after it
            # compute theirs over what they heard): check each, as one running CRC.
            raw = bytes(rx)
            view = memoryview(raw)
            idx, crc, done = 8, 0, 0
            for i in ids:
                end = idx + 2 + n  # this segment's CRC starts here
                if end + 2 > len(raw) or raw[idx + 1] != i:
                    self.stats["corrupt"] += 1
                    raise BusCorrupt(f"fast sync read: segment of {self._name(i)} missing or out of order")
                crc = proto.crc16(view[done:end], crc)
                if crc != raw[end] | raw[end + 1] << 8:
                    self.stats["corrupt"] += 1
                    raise BusCorrupt(f"fast sync read: the segment of {self._name(i)} fails its CRC")
                crc = proto.crc16(view[end : end + 2], crc)
                done = end + 2
                out[i] = (raw[idx + 2 : end], raw[idx])
                idx = done
            return out
        for i in ids:
            data, result, error = self._ph.readRx(port, i, n)
            self._raise_comm(i, result, "sync read")
            out[i] = (bytes(data), int(error))
        return out

    def _raise_comm(self, dxl_id: int, result: int, what: str) -> None:
        if result == sdk.COMM_SUCCESS:
            return
        if result == sdk.COMM_RX_TIMEOUT:
            self.stats["timeouts"] += 1
            raise BusTimeout(f"{self._name(dxl_id)}: no status packet in {what}")
        if result == sdk.COMM_RX_CORRUPT:
            self.stats["corrupt"] += 1
            raise BusCorrupt(f"{self._name(dxl_id)}: corrupt status packet in {what}")
        raise BusError(f"{self._name(dxl_id)}: {what}: {self._ph.getTxRxResult(result)}")

    def _decode(self, dxl_id: int, d: bytes, alert: bool, t: float) -> ServoReading:
        hw_error, torque, moving, current, velocity, raw_pos, voltage, temperature, watchdog, _canary = (
            ct.STATE_STRUCT.unpack(d)
        )
        self._last_raw[dxl_id] = raw_pos
        tripped = watchdog < 0
        if tripped:
            self._tripped.add(dxl_id)
        if dxl_id in self._rearmed_unread:  # tripped since the last read, re-armed before this one
            self._rearmed_unread.discard(dxl_id)
            tripped = True
        return ServoReading(
            id=dxl_id,
            position_rad=ct.ticks_to_rad(raw_pos + self.offset_ticks.get(dxl_id, 0)),
            velocity_rad_s=velocity * ct.RAD_S_PER_VELOCITY_UNIT,
            current_a=current * ct.CURRENT_UNIT_A,
            temperature_c=float(temperature),
            voltage_v=voltage * ct.VOLTAGE_UNIT_V,
            hardware_error=hw_error,
            alert=alert,
            moving=bool(moving),
            t_s=t,
            torque_enabled=bool(torque),
            watchdog_tripped=tripped,
        )

    def _choose_read_mode(self) -> None:
        """``auto``: the fast sync read if :meth:`probe_fast_read` finds that every servo answers
        it, else the sync read."""
        if self.read_mode_requested != "auto":
            return
        why = self._probe_fast()
        ok = why is None
        self.read_mode = "fast" if ok else "sync"
        if ok:
            log.info("%s: the servos answer a fast sync read; using it", self.port_name)
        else:
            log.info("%s: no usable fast sync read (%s); using sync read", self.port_name, why)
