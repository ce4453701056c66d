"""Fault specs for the emulator: ``KIND[:ID[:VALUE]]`` strings for the CLI, one parser.

====================  ==========================================================================
``unplug:ID``         the servo loses power and leaves the bus (no reply, no motion);
                      ``replug:ID`` powers it back (RAM defaults, position folded: a reboot)
``noreply:ID``        the servo obeys instructions but never sends a status packet
``corrupt:ID:RATE``   each status packet of servo ID is corrupted with probability RATE (0..1);
                      ``corrupt:RATE`` (no id) corrupts every servo's packets
``overload:ID``       overload now: register 70 bit 5, torque off, alert bit until REBOOT
``overheat:ID``       temperature jumps above the Temperature Limit: bit 2, torque off, alert
``low_voltage[:ID]``  the input voltage sags to 3.2 V (below Min Voltage 3.5 V): bit 0
``stall:ID``          the shaft is jammed: no motion, current climbs to the cap → overload
``load:ID:AMPS``      tendon load: the holding current the servo needs (not a fault)
``clear[:ID]``        remove the persistent conditions (stall, corrupt, noreply, low voltage,
                      load; cools an overheated servo). Register 70 still needs a REBOOT.
====================  ==========================================================================

``ID`` is the servo's Dynamixel id (0..252). ``run --fault`` also takes the profile's role names
(``tendon1``, ``tendon2``, ``tendon3``, ``tilt``, ``telescope``, the names the dashboard, the
flight log and the docs use); no other names or abbreviations. A servo field that is neither is
refused with the list of ids and names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from tiltx_mission.errors import UserError

KINDS = ("unplug", "replug", "noreply", "corrupt", "overload", "overheat", "low_voltage", "stall", "load", "clear")
_NEEDS_ID = {"unplug", "replug", "noreply", "overload", "overheat", "stall", "load"}


@dataclass(frozen=True)
class Fault:
    kind: str
    id: int | None = None  # None = every servo
    value: float | None = None


def _servo_list(roles: Mapping[str, int] | None) -> str:
    """``1 tendon1, 2 tendon2, ...``: the servos of ``roles`` (role → id), or of the shipped profile."""
    note = ""
    if roles is None:
        from tiltx_mission.profile import SERVO_ROLES, default_profile

        servos = default_profile().servos
        roles = {r: servos.axis(r).id for r in SERVO_ROLES}
        note = " (the ids of the shipped profile)"
    return ", ".join(f"{i} {r}" for r, i in sorted(roles.items(), key=lambda kv: kv[1])) + note


def parse_fault(spec: str, roles: Mapping[str, int] | None = None) -> Fault:
    """Parse ``KIND[:ID[:VALUE]]`` (see the module docstring). Raises UserError naming the problem.

    ``roles`` (role → id, the profile's servos) are accepted in place of ids and listed when a
    servo field is neither an id nor a role (without it, the shipped profile's are listed)."""
    parts = [s.strip() for s in spec.strip().split(":")]
    kind = parts[0].lower().replace("-", "_")
    if kind not in KINDS:
        raise UserError(f"fault {spec!r}: unknown kind {parts[0]!r}; choose one of: {', '.join(KINDS)}")
    args = parts[1:]
    if len(args) > 2:
        raise UserError(f"fault {spec!r}: too many fields (KIND[:ID[:VALUE]])")
    dxl_id: int | None = None
    value: float | None = None
    if kind == "corrupt" and len(args) == 1:
        value = _number(spec, args[0], "a corruption rate")
    else:
        if args:
            if roles is not None and args[0] in roles:
                dxl_id = roles[args[0]]
            else:
                try:
                    dxl_id = int(args[0])
                except ValueError:
                    raise UserError(
                        f"fault {spec!r}: no servo {args[0]!r}: expected an integer id or a role name; "
                        f"servos: {_servo_list(roles)}"
                    ) from None
        if len(args) == 2:
            value = _number(spec, args[1], "a number")
    if kind in _NEEDS_ID and dxl_id is None:
        raise UserError(f"fault {spec!r}: {kind} needs a servo id ({kind}:ID)")
    if kind == "corrupt":
        if value is None:
            raise UserError(f"fault {spec!r}: corrupt needs a rate (corrupt:ID:RATE or corrupt:RATE)")
        if not 0.0 <= value <= 1.0:
            raise UserError(f"fault {spec!r}: corruption rate must be within 0..1 (got {value})")
    if kind == "load" and value is None:
        raise UserError(f"fault {spec!r}: load needs a current in amperes (load:ID:AMPS)")
    if dxl_id is not None and not 0 <= dxl_id <= 252:
        raise UserError(f"fault {spec!r}: servo id {dxl_id} is outside 0..252")
    return Fault(kind, dxl_id, value)


def _number(spec: str, text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise UserError(f"fault {spec!r}: expected {what}, got {text!r}") from None
