"""The emulator's Protocol 2.0, driven through the unmodified dynamixel-sdk on the pty."""

from __future__ import annotations

import dynamixel_sdk as sdk
import pytest

from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as p
from tiltx_mission.servo.emulator import Emulator


def test_ping_every_id_and_a_missing_one(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    for i in (1, 2, 3, 4, 5):
        model, result, error = dxl.ph.ping(dxl.port, i)
        assert (model, result, error) == (1200, sdk.COMM_SUCCESS, 0)
    _, result, _ = dxl.ph.ping(dxl.port, 9)
    assert result == sdk.COMM_RX_TIMEOUT


def test_broadcast_ping_lists_all(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    found, result = dxl.ph.broadcastPing(dxl.port)
    assert result == sdk.COMM_SUCCESS
    assert found == {i: [1200, 46] for i in (1, 2, 3, 4, 5)}


def test_read_write_sizes_and_signed_values(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    assert ph.read2ByteTxRx(port, 1, 0) == (1200, 0, 0)
    assert ph.read1ByteTxRx(port, 1, 7) == (1, 0, 0)
    assert ph.write1ByteTxRx(port, 2, 65, 1) == (0, 0)
    assert emulator.servo(2).get("led") == 1
    assert ph.write4ByteTxRx(port, 2, 112, 300) == (0, 0)
    assert ph.read4ByteTxRx(port, 2, 112) == (300, 0, 0)
    assert ph.write2ByteTxRx(port, 2, 102, -200 & 0xFFFF) == (0, 0)
    value, _, _ = ph.read2ByteTxRx(port, 2, 102)
    assert ct.to_signed(value, 2) == -200


def test_eeprom_locked_while_torque_on(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_TORQUE_ENABLE, 1) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_OPERATING_MODE, 4) == (0, p.ERR_ACCESS)
    assert emulator.servo(1).mode == ct.MODE_POSITION
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_TORQUE_ENABLE, 0) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_OPERATING_MODE, 4) == (0, 0)
    assert emulator.servo(1).mode == ct.MODE_EXTENDED_POSITION


@pytest.mark.parametrize(
    ("address", "size", "value", "error"),
    [
        (ct.ADDR_TORQUE_ENABLE, 1, 2, p.ERR_DATA_RANGE),  # 0/1 only
        (ct.ADDR_OPERATING_MODE, 1, 17, p.ERR_DATA_RANGE),
        (ct.ADDR_GOAL_CURRENT, 2, 1800, p.ERR_DATA_RANGE),  # beyond ±1750
        (ct.ADDR_GOAL_POSITION, 4, 5000, p.ERR_DATA_LIMIT),  # position mode: outside 0..4095 limits
        (ct.ADDR_PRESENT_POSITION, 4, 0, p.ERR_ACCESS),  # read-only
        (ct.ADDR_GOAL_POSITION, 2, 0, p.ERR_DATA_LENGTH),  # half an item
        (90 + 2, 1, 0, p.ERR_ACCESS),  # reserved address
    ],
)
def test_write_errors(emulator: Emulator, dxl, address: int, size: int, value: int, error: int) -> None:  # type: ignore[no-untyped-def]
    data = list(ct.to_unsigned(value, size).to_bytes(size, "little"))
    result, err = dxl.ph.writeTxRx(dxl.port, 3, address, size, data)
    assert (result, err) == (sdk.COMM_SUCCESS, error)


def test_goal_current_above_current_limit_is_a_limit_error(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    assert dxl.ph.write2ByteTxRx(dxl.port, 3, ct.ADDR_CURRENT_LIMIT, 500) == (0, 0)
    assert dxl.ph.write2ByteTxRx(dxl.port, 3, ct.ADDR_GOAL_CURRENT, 600) == (0, p.ERR_DATA_LIMIT)


def test_status_return_level(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    assert ph.write1ByteTxRx(port, 4, ct.ADDR_STATUS_RETURN_LEVEL, 1) == (0, 0)  # level 2 answers this write
    # level 1: a write gets no status packet (the SDK times out) but is applied; reads answer
    assert ph.write1ByteTxRx(port, 4, ct.ADDR_LED, 1)[0] == sdk.COMM_RX_TIMEOUT
    assert emulator.servo(4).get("led") == 1
    assert ph.read1ByteTxRx(port, 4, ct.ADDR_LED) == (1, 0, 0)
    ph.write1ByteTxOnly(port, 4, ct.ADDR_STATUS_RETURN_LEVEL, 0)
    assert emulator.wait_for(lambda: emulator.servo(4).get("status_return_level") == 0)
    # level 0: only PING answers
    assert ph.read1ByteTxRx(port, 4, ct.ADDR_LED)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 4)[1] == sdk.COMM_SUCCESS


def test_sync_write_and_sync_read(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    w = sdk.GroupSyncWrite(port, ph, ct.ADDR_PROFILE_VELOCITY, 4)
    for i in (1, 2, 3, 4, 5):
        assert w.addParam(i, list((100 + i).to_bytes(4, "little")))
    assert w.txPacket() == sdk.COMM_SUCCESS
    r = sdk.GroupSyncRead(port, ph, ct.ADDR_PROFILE_VELOCITY, 4)
    for i in (1, 2, 3, 4, 5):
        r.addParam(i)
    assert r.txRxPacket() == sdk.COMM_SUCCESS
    assert [r.getData(i, ct.ADDR_PROFILE_VELOCITY, 4) for i in (1, 2, 3, 4, 5)] == [101, 102, 103, 104, 105]


def test_fast_sync_read(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    for i in (1, 2, 3, 4, 5):
        emulator.servo(i).pos = 1000.0 * i
        emulator.servo(i).sync_output()
    r = sdk.GroupSyncRead(dxl.port, dxl.ph, ct.ADDR_PRESENT_POSITION, 4)
    for i in (1, 2, 3, 4, 5):
        r.addParam(i)
    assert r.fastSyncRead() == sdk.COMM_SUCCESS
    assert [r.getData(i, ct.ADDR_PRESENT_POSITION, 4) for i in (1, 2, 3, 4, 5)] == [1000, 2000, 3000, 4000, 5000]


def test_fast_sync_read_breaks_at_a_missing_servo(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    emulator.inject(3, "unplug")
    r = sdk.GroupSyncRead(dxl.port, dxl.ph, ct.ADDR_PRESENT_POSITION, 4)
    for i in (1, 2, 3, 4, 5):
        r.addParam(i)
    assert r.fastSyncRead() == sdk.COMM_RX_CORRUPT  # the reply stops before servo 3


def test_bulk_read_and_fast_bulk_read_and_bulk_write(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    bw = sdk.GroupBulkWrite(port, ph)
    assert bw.addParam(1, ct.ADDR_LED, 1, [1])
    assert bw.addParam(2, ct.ADDR_PROFILE_VELOCITY, 4, list((77).to_bytes(4, "little")))
    assert bw.txPacket() == sdk.COMM_SUCCESS
    for fast in (False, True):
        br = sdk.GroupBulkRead(port, ph)
        assert br.addParam(1, ct.ADDR_LED, 1)
        assert br.addParam(2, ct.ADDR_PROFILE_VELOCITY, 4)
        assert br.addParam(5, ct.ADDR_MODEL_NUMBER, 2)
        assert (br.fastBulkRead() if fast else br.txRxPacket()) == sdk.COMM_SUCCESS
        assert br.getData(1, ct.ADDR_LED, 1) == 1
        assert br.getData(2, ct.ADDR_PROFILE_VELOCITY, 4) == 77
        assert br.getData(5, ct.ADDR_MODEL_NUMBER, 2) == 1200


def test_reg_write_then_action(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    assert dxl.ph.regWriteTxRx(dxl.port, 1, ct.ADDR_LED, 1, [1]) == (0, 0)
    assert emulator.servo(1).get("led") == 0
    assert dxl.ph.action(dxl.port, sdk.BROADCAST_ID) == sdk.COMM_SUCCESS
    assert emulator.wait_for(lambda: emulator.servo(1).get("led") == 1)


def test_stuffed_instruction_and_status(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    assert ph.write1ByteTxRx(port, 5, ct.ADDR_OPERATING_MODE, 4) == (0, 0)
    value = -131073  # FF FF FD FF on the wire, both ways
    assert ph.write4ByteTxRx(port, 5, ct.ADDR_GOAL_POSITION, value & 0xFFFFFFFF) == (0, 0)
    assert emulator.servo(5).get("goal_position") == value
    emulator.servo(5).pos = float(value)
    emulator.servo(5).sync_output()
    raw, result, _ = ph.read4ByteTxRx(port, 5, ct.ADDR_PRESENT_POSITION)
    assert result == sdk.COMM_SUCCESS and ct.to_signed(raw, 4) == value


def test_reboot_restores_ram_keeps_eeprom_and_folds_position(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    s = emulator.servo(2)
    assert ph.write1ByteTxRx(port, 2, ct.ADDR_OPERATING_MODE, 4) == (0, 0)
    assert ph.write4ByteTxRx(port, 2, ct.ADDR_PROFILE_VELOCITY, 50) == (0, 0)
    s.pos = 3 * 4096 + 1234.0
    emulator.inject(2, "overload")
    _, _, err = ph.read1ByteTxRx(port, 2, ct.ADDR_HARDWARE_ERROR)
    assert err & p.ERR_ALERT
    assert ph.read1ByteTxRx(port, 2, ct.ADDR_HARDWARE_ERROR)[0] == ct.HW_OVERLOAD
    assert ph.reboot(port, 2) == (sdk.COMM_SUCCESS, p.ERR_ALERT)  # the status still carries the alert
    assert any(ph.ping(port, 2)[1] == sdk.COMM_SUCCESS for _ in range(200))  # back after its boot time
    assert ph.read1ByteTxRx(port, 2, ct.ADDR_HARDWARE_ERROR) == (0, 0, 0)
    assert ph.read4ByteTxRx(port, 2, ct.ADDR_PROFILE_VELOCITY)[0] == 0  # RAM default
    assert ph.read1ByteTxRx(port, 2, ct.ADDR_OPERATING_MODE)[0] == 4  # EEPROM kept
    assert ph.read4ByteTxRx(port, 2, ct.ADDR_PRESENT_POSITION)[0] == 1234  # folded into one turn


def test_strict_baud_and_baud_change(emulator: Emulator, open_sdk) -> None:  # type: ignore[no-untyped-def]
    Sdk = open_sdk
    wrong = Sdk(emulator.port, 57600)
    try:
        assert wrong.ph.ping(wrong.port, 1)[1] == sdk.COMM_RX_TIMEOUT
        assert emulator.stats["wrong_baud"] >= 1
    finally:
        wrong.close()
    right = Sdk(emulator.port, 1_000_000)
    try:
        assert right.ph.write1ByteTxRx(right.port, 1, ct.ADDR_BAUD, 1) == (0, 0)  # 57600 from now on
        assert right.ph.ping(right.port, 1)[1] == sdk.COMM_RX_TIMEOUT
        assert right.ph.ping(right.port, 2)[1] == sdk.COMM_SUCCESS
        assert right.port.setBaudRate(57600)
        assert right.ph.ping(right.port, 1)[0:2] == (1200, sdk.COMM_SUCCESS)
    finally:
        right.close()


def test_indirect_addresses_alias_bytes(emulator: Emulator, dxl) -> None:  # type: ignore[no-untyped-def]
    ph, port = dxl.ph, dxl.port
    assert ph.write2ByteTxRx(port, 1, ct.ADDR_INDIRECT_ADDRESS, ct.ADDR_LED) == (0, 0)
    assert ph.write2ByteTxRx(port, 1, ct.ADDR_INDIRECT_ADDRESS + 2, ct.ADDR_HARDWARE_ERROR) == (0, 0)
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_INDIRECT_DATA, 1) == (0, 0)  # writes through to LED
    assert emulator.servo(1).get("led") == 1
    emulator.inject(1, "overload")
    data, result, err = ph.readTxRx(port, 1, ct.ADDR_INDIRECT_DATA, 2)
    assert result == sdk.COMM_SUCCESS and data == [1, ct.HW_OVERLOAD] and err & p.ERR_ALERT
    # (the alert bit rides on every status packet now)
    assert ph.write1ByteTxRx(port, 1, ct.ADDR_INDIRECT_DATA + 1, 0) == (0, p.ERR_ALERT | p.ERR_ACCESS)  # read-only
    assert ph.write2ByteTxRx(port, 1, ct.ADDR_INDIRECT_ADDRESS, 20) == (0, p.ERR_ALERT | p.ERR_DATA_RANGE)  # 64..227
