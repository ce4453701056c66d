"""PX4 flight modes on the wire: HEARTBEAT ``custom_mode = main << 16 | sub << 24``.

Names are those of :class:`tiltx_mission.messages.FlightMode` (MAVSDK's names). Only the modes a
multirotor uses are listed.
"""

from __future__ import annotations

from tiltx_mission.messages import FlightMode

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

MODE_TO_PX4: dict[FlightMode, tuple[int, int]] = {
    FlightMode.manual: (MAIN_MANUAL, 0),
    FlightMode.altctl: (MAIN_ALTCTL, 0),
    FlightMode.posctl: (MAIN_POSCTL, 0),
    FlightMode.acro: (MAIN_ACRO, 0),
    FlightMode.offboard: (MAIN_OFFBOARD, 0),
    FlightMode.stabilized: (MAIN_STABILIZED, 0),
    FlightMode.ready: (MAIN_AUTO, SUB_AUTO_READY),
    FlightMode.takeoff: (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    FlightMode.hold: (MAIN_AUTO, SUB_AUTO_LOITER),
    FlightMode.mission: (MAIN_AUTO, SUB_AUTO_MISSION),
    FlightMode.return_to_launch: (MAIN_AUTO, SUB_AUTO_RTL),
    FlightMode.land: (MAIN_AUTO, SUB_AUTO_LAND),
}
PX4_TO_MODE: dict[tuple[int, int], FlightMode] = {v: k for k, v in MODE_TO_PX4.items()}


def encode_custom_mode(mode: FlightMode) -> int:
    main, sub = MODE_TO_PX4[mode]
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> FlightMode:
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main != MAIN_AUTO:
        sub = 0
    return PX4_TO_MODE.get((main, sub), FlightMode.unknown)


def decode_set_mode(main: int, sub: int) -> FlightMode:
    """The mode a DO_SET_MODE (param2 = main, param3 = sub) asks for; ``unknown`` if none."""
    return PX4_TO_MODE.get((main, sub if main == MAIN_AUTO else 0), FlightMode.unknown)
