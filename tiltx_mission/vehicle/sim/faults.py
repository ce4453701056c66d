"""Faults the simulated vehicle can be told to have, from the command line or from a test.

A fault spec is ``KIND[:VALUE][@AT_S]``; ``AT_S`` is simulated seconds after the start
(default: at once). The kinds (this list is also the ``--fault`` help text):
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tiltx_mission.errors import UserError
from tiltx_mission.messages import FlightMode

# kind → (value description, help). Value "" = takes no value; "[x]" = optional.
FAULT_KINDS: dict[str, tuple[str, str]] = {
    "deny-arm": ("", "every arm request is denied (PX4: 'Arming denied')"),
    "allow-arm": ("", "undo deny-arm"),
    "gps-loss": (
        "[SECONDS]",
        "no GPS fix and no position estimate (for SECONDS of sim time, default: until gps-restore)",
    ),
    "gps-restore": ("", "GPS and position come back"),
    "battery": ("FRACTION", "set the remaining charge, 0..1 (PX4 warns below 0.15, returns home below 0.07)"),
    "battery-drain": ("FRACTION_PER_S", "drain this fraction of a full battery per sim second while armed"),
    "link-drop": ("SECONDS", "send and receive nothing for SECONDS of wall-clock time (MAVSDK disconnects after ~3 s)"),
    "pilot-mode": (
        "MODE",
        "the safety pilot flips the RC mode switch: POSCTL, ALTCTL, MANUAL, HOLD, LAND, RETURN_TO_LAUNCH",
    ),
    "slow-acks": ("SECONDS", "every COMMAND_ACK is sent SECONDS of wall-clock time late (0 = normal)"),
    "no-acks": (
        "[COMMAND]",
        "COMMAND_ACKs are not sent (all, or one command: ARM, TAKEOFF, LAND, SET_MODE, REPOSITION or a number); commands still act",
    ),
    "acks": ("", "acks back to normal"),
    "force": ("N,E,D", "constant external force on the vehicle in newtons, local NED (e.g. the arm pushing on a wall)"),
    "wind": ("N,E,D", "wind velocity in m/s, local NED"),
    "gusts": ("ACCEL_M_S2", "turbulence: random acceleration with this standard deviation"),
}

COMMAND_NAMES: dict[str, int] = {
    "ARM": 400,
    "DISARM": 400,
    "TAKEOFF": 22,
    "LAND": 21,
    "SET_MODE": 176,
    "HOLD": 176,
    "RTL": 176,
    "REPOSITION": 192,
    "GOTO": 192,
}

PILOT_MODES = {
    "POSCTL": FlightMode.posctl,
    "POSITION": FlightMode.posctl,
    "ALTCTL": FlightMode.altctl,
    "ALTITUDE": FlightMode.altctl,
    "MANUAL": FlightMode.manual,
    "STABILIZED": FlightMode.stabilized,
    "HOLD": FlightMode.hold,
    "LOITER": FlightMode.hold,
    "LAND": FlightMode.land,
    "RTL": FlightMode.return_to_launch,
    "RETURN_TO_LAUNCH": FlightMode.return_to_launch,
}


def fault_help() -> str:
    lines = ["fault specs, KIND[:VALUE][@AT_S] (AT_S: sim seconds after start):"]
    for kind, (value, text) in FAULT_KINDS.items():
        head = kind + (f":{value}" if value and not value.startswith("[") else (f"[:{value[1:-1]}]" if value else ""))
        lines.append(f"  {head:<28} {text}")
    return "\n".join(lines)


@dataclass(frozen=True)
class VehicleFault:
    """One fault: ``kind`` (a key of :data:`FAULT_KINDS`), its parsed ``value``, and when."""

    kind: str
    value: Any = None
    at_s: float | None = None

    @classmethod
    def parse(cls, spec: str) -> VehicleFault:
        """Parse ``KIND[:VALUE][@AT_S]``; raise :class:`UserError` naming the problem."""
        text = spec.strip()
        where = f"fault spec {spec!r}"
        at_s: float | None = None
        if "@" in text:
            text, _, at = text.rpartition("@")
            try:
                at_s = float(at)
            except ValueError:
                raise UserError(f"{where}: time after '@' must be seconds, got {at!r}") from None
            if at_s < 0:
                raise UserError(f"{where}: time after '@' must not be negative")
        kind, sep, raw = text.partition(":")
        kind = kind.strip().lower()
        if kind not in FAULT_KINDS:
            raise UserError(f"{where}: unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        desc = FAULT_KINDS[kind][0]
        raw = raw.strip()
        if not desc and sep:
            raise UserError(f"{where}: {kind} takes no value")
        if desc and not desc.startswith("[") and not raw:
            raise UserError(f"{where}: {kind} needs a value {desc}")
        return cls(kind, _parse_value(kind, raw, where) if raw else None, at_s)

    def __str__(self) -> str:
        v = (
            ""
            if self.value is None
            else ":" + (",".join(map(str, self.value)) if isinstance(self.value, tuple) else str(self.value))
        )
        return f"{self.kind}{v}" + (f"@{self.at_s:g}" if self.at_s is not None else "")


def _float(raw: str, where: str, *, lo: float | None = None, hi: float | None = None) -> float:
    try:
        x = float(raw)
    except ValueError:
        raise UserError(f"{where}: expected a number, got {raw!r}") from None
    if (lo is not None and x < lo) or (hi is not None and x > hi) or x != x:
        raise UserError(
            f"{where}: {x:g} is outside {lo if lo is not None else '-inf'}..{hi if hi is not None else 'inf'}"
        )
    return x


def _parse_value(kind: str, raw: str, where: str) -> Any:
    if kind == "battery":
        return _float(raw, where, lo=0.0, hi=1.0)
    if kind in ("gps-loss", "link-drop", "slow-acks", "battery-drain", "gusts"):
        return _float(raw, where, lo=0.0)
    if kind in ("force", "wind"):
        parts = raw.split(",")
        if len(parts) != 3:
            raise UserError(f"{where}: expected three numbers N,E,D, got {raw!r}")
        return tuple(_float(p, where) for p in parts)
    if kind == "pilot-mode":
        mode = PILOT_MODES.get(raw.upper())
        if mode is None:
            raise UserError(f"{where}: unknown mode {raw!r}; choose one of {', '.join(PILOT_MODES)}")
        return mode.value
    if kind == "no-acks":
        name = raw.upper()
        if name == "ALL":
            return None
        if name in COMMAND_NAMES:
            return COMMAND_NAMES[name]
        try:
            return int(name)
        except ValueError:
            raise UserError(
                f"{where}: unknown command {raw!r}; use all, {', '.join(COMMAND_NAMES)} or a MAV_CMD number"
            ) from None
    raise UserError(f"{where}: {kind} takes no value")  # pragma: no cover - guarded by parse()
