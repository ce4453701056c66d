"""The audit's state and its helpers: :class:`_AuditCore` holds the records of one log sorted by
topic, the run's metadata and command line (``--rate-hz``), the stow configuration learned from
the log, and the result of each rule; its helpers tell whether a manipulator state is out of
stow and record a violation, a status or a note.

:class:`~tiltx_mission.flightlog.audit._Audit` is built from layers, each a subclass of
:class:`_AuditCore` holding the rules of one concern (:mod:`~tiltx_mission.flightlog.audit_flight`,
:mod:`~tiltx_mission.flightlog.audit_failsafe`, :mod:`~tiltx_mission.flightlog.audit_log`)."""

from __future__ import annotations

import json
from collections.abc import Mapping

from tiltx_mission.flightlog.audit_records import _ev, _num, _Rec
from tiltx_mission.flightlog.audit_results import RULES, RuleResult, Status, Violation

DEFAULT_RATE_HZ = 100.0
"""Servo streaming rate when the command line does not give ``--rate-hz``."""
STOW_TOL = {"tilt_rad": 0.02, "extension_m": 0.002, "kappa_per_m": 0.5}
"""How far the commanded configuration may be from the stow configuration and still be stowed
(the stow configuration is learned from the log: the commanded one while ``stowed`` is true)."""
FAILSAFE_MOVES = ("emergency_retract",)


class _AuditCore:
    """The audit of one log: its records, metadata and rule results (see the module docstring)."""

    def __init__(
        self,
        recs: list[_Rec],
        metadata: Mapping[str, Mapping[str, str]],
        torn: bool,
        end_offset: int | None,
        bad_records: int,
    ) -> None:
        self.recs = recs
        self.metadata = metadata
        self.torn = torn
        self.end_offset = end_offset
        self.bad_records = bad_records
        self.violations: list[Violation] = []
        self.rules = {r: RuleResult(r, "pass") for r in RULES}
        self.events = [r for r in recs if r.topic == "/mission/events"]
        self.decisions = [r for r in recs if r.topic == "/safety/decisions"]
        if not self.decisions:  # older logs may have only the rule_* events
            self.decisions = [r for r in self.events if r.kind.startswith("rule_")]
        self.vstates = [r for r in recs if r.topic == "/vehicle/state"]
        self.mstates = [r for r in recs if r.topic == "/manipulator/state"]
        run = metadata.get("run", {})
        self.argv: list[str] = []
        try:
            cl = json.loads(run.get("command_line", "[]"))
            self.argv = [str(a) for a in cl] if isinstance(cl, list) else []
        except ValueError:
            pass
        self.rate_hz = self._arg_float("--rate-hz") or DEFAULT_RATE_HZ
        self.stow_cfg = self._learn_stow()

    # ---------------------------------------------------------------- helpers
    def _arg_float(self, name: str) -> float | None:
        for i, a in enumerate(self.argv):
            value = None
            if a == name and i + 1 < len(self.argv):
                value = self.argv[i + 1]
            elif a.startswith(name + "="):
                value = a.split("=", 1)[1]
            if value is not None:
                try:
                    return float(value)
                except ValueError:
                    return None
        return None

    def _learn_stow(self) -> dict[str, float] | None:
        for r in self.mstates:
            cmd = r.data.get("commanded")
            if r.data.get("stowed") is True and isinstance(cmd, Mapping):
                vals = {k: _num(cmd.get(k)) for k in STOW_TOL}
                if all(v is not None for v in vals.values()):
                    return {k: float(v) for k, v in vals.items() if v is not None}
        return None

    def out_of_stow(self, r: _Rec) -> bool | None:
        """Is the arm of this manipulator state out of stow (commanded away from the stow
        configuration)? None when the record cannot tell."""
        if r.data.get("stowed") is True:
            return False
        cmd = r.data.get("commanded")
        if self.stow_cfg is None or not isinstance(cmd, Mapping):
            return None if "stowed" not in r.data else True
        for k, tol in STOW_TOL.items():
            v = _num(cmd.get(k))
            if v is None:
                return None
            if abs(v - self.stow_cfg[k]) > tol:
                return True
        return False

    def violate(self, rule: str, t_s: float | None, message: str, *evidence: _Rec) -> None:
        self.violations.append(Violation(t_s, rule, message, tuple(_ev(e) for e in evidence)))
        self.rules[rule].status = "violated"

    def status(self, rule: str, status: Status, note: str | None = None) -> None:
        res = self.rules[rule]
        if res.status != "violated":
            res.status = status
        if note:
            res.notes.append(note)

    def note(self, rule: str, note: str) -> None:
        self.rules[rule].notes.append(note)

    def vehicle_commands(self) -> list[_Rec]:
        return [r for r in self.events if r.kind == "vehicle_command" and not r.did_not_happen()]

    @staticmethod
    def command(r: _Rec) -> str:
        return str(r.ddata.get("command", ""))
