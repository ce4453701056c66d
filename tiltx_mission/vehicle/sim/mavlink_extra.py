"""MAVLink messages PX4 main sends that pymavlink's bundled ``common`` dialect does not know yet.

Only what the simulated vehicle needs: ``CURRENT_MODE`` (id 436, common.xml), which PX4 streams
with the mode it is in (``custom_mode``) and the mode the user last asked for
(``intended_custom_mode``); the two differ while a failsafe has taken over. The wire layout
(fields ordered by size, CRC extra 193) is the MAVLink definition's; register the class in a
parser with :func:`register` to decode it.
"""

from __future__ import annotations

import struct
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mav

MAVLINK_MSG_ID_CURRENT_MODE = 436


class MAVLink_current_mode_message(mav.MAVLink_message):
    """CURRENT_MODE: ``standard_mode`` (MAV_STANDARD_MODE), ``custom_mode`` and
    ``intended_custom_mode`` (PX4 custom modes, 0 = unknown)."""

    id = MAVLINK_MSG_ID_CURRENT_MODE
    msgname = "CURRENT_MODE"
    fieldnames: ClassVar[list[str]] = ["standard_mode", "custom_mode", "intended_custom_mode"]
    ordered_fieldnames: ClassVar[list[str]] = ["custom_mode", "intended_custom_mode", "standard_mode"]
    fieldtypes: ClassVar[list[str]] = ["uint8_t", "uint32_t", "uint32_t"]
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format = bytearray(b"<IIB")
    orders: ClassVar[list[int]] = [2, 0, 1]
    lengths: ClassVar[list[int]] = [1, 1, 1]
    array_lengths: ClassVar[list[int]] = [0, 0, 0]
    crc_extra = 193
    unpacker = struct.Struct("<IIB")
    instance_field = None
    instance_offset = -1

    def __init__(self, standard_mode: int, custom_mode: int, intended_custom_mode: int) -> None:
        mav.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.standard_mode = standard_mode
        self.custom_mode = custom_mode
        self.intended_custom_mode = intended_custom_mode

    def pack(self, mav_: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.custom_mode, self.intended_custom_mode, self.standard_mode)
        return bytes(self._pack(mav_, self.crc_extra, payload, force_mavlink1))


def register() -> None:
    """Teach pymavlink's ``common`` parser the messages of this module (idempotent)."""
    mav.mavlink_map.setdefault(MAVLINK_MSG_ID_CURRENT_MODE, MAVLink_current_mode_message)
