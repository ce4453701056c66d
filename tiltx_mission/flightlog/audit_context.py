"""The audit's one analysis pass, and the interface of its rules.

:class:`AuditContext` is what every rule reads: the records of one log (in file order) and what
the reader saw around them (metadata, a torn end, unreadable records), and what is worked out
from them once for all rules — the records by topic, the safety decisions, the run's command
line and ``--rate-hz``, the stow configuration learned from the log — with the small questions
several rules ask (is this manipulator state out of stow? which vehicle commands went out?).
It is frozen: :meth:`AuditContext.of` builds it, no rule changes it.

:class:`Rule` is the interface, as flake8's checks over one shared parse: a ``name``, a
one-line ``summary``, and ``check(ctx) -> RuleResult``. A rule owns its result (status, notes,
how many situations it judged, its violations) and sees no other rule; a rule is any class
with those three (a :class:`~typing.Protocol`: no base class to inherit, nothing shared). The rules are in
:mod:`~tiltx_mission.flightlog.audit_flight`, :mod:`~tiltx_mission.flightlog.audit_failsafe`
and :mod:`~tiltx_mission.flightlog.audit_log`; ``tiltx_mission.flightlog.audit.RULES`` lists
them in the order they are reported. A new invariant is one new :class:`Rule` there, added to
``RULES``, with its own test.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

from tiltx_mission.flightlog.audit_records import _num, _Rec
from tiltx_mission.flightlog.audit_results import RuleResult

DEFAULT_RATE_HZ = 100.0
"""Servo streaming rate when the command line does not give ``--rate-hz``."""
STOW_TOL = {"tilt_rad": 0.02, "extension_m": 0.002, "kappa_per_m": 0.5}
"""How far the commanded configuration may be from the stow configuration and still be stowed
(the stow configuration is learned from the log: the commanded one while ``stowed`` is true)."""
FAILSAFE_MOVES = ("emergency_retract",)


@dataclass(frozen=True)
class AuditContext:
    """One log, analysed once for every rule (see the module docstring)."""

    recs: tuple[_Rec, ...]
    metadata: Mapping[str, Mapping[str, str]]
    torn: bool
    end_offset: int | None
    bad_records: int
    events: tuple[_Rec, ...]  # /mission/events
    decisions: tuple[_Rec, ...]  # /safety/decisions, or the rule_* events of an older log
    vstates: tuple[_Rec, ...]  # /vehicle/state
    mstates: tuple[_Rec, ...]  # /manipulator/state
    argv: tuple[str, ...]  # the run's command line (metadata run.command_line)
    rate_hz: float  # --rate-hz of the run, else DEFAULT_RATE_HZ
    stow_cfg: Mapping[str, float] | None  # the commanded configuration while stowed, if the log shows it

    @classmethod
    def of(
        cls,
        recs: Iterable[_Rec],
        metadata: Mapping[str, Mapping[str, str]],
        torn: bool = False,
        end_offset: int | None = None,
        bad_records: int = 0,
    ) -> AuditContext:
        """The analysis of one log's records (in file order) and what the reader saw."""
        recs = tuple(recs)
        events = tuple(r for r in recs if r.topic == "/mission/events")
        decisions = tuple(r for r in recs if r.topic == "/safety/decisions")
        if not decisions:  # older logs may have only the rule_* events
            decisions = tuple(r for r in events if r.kind.startswith("rule_"))
        mstates = tuple(r for r in recs if r.topic == "/manipulator/state")
        argv: tuple[str, ...] = ()
        try:
            cl = json.loads(metadata.get("run", {}).get("command_line", "[]"))
            argv = tuple(str(a) for a in cl) if isinstance(cl, list) else ()
        except ValueError:
            pass
        return cls(
            recs=recs,
            metadata=metadata,
            torn=torn,
            end_offset=end_offset,
            bad_records=bad_records,
            events=events,
            decisions=decisions,
            vstates=tuple(r for r in recs if r.topic == "/vehicle/state"),
            mstates=mstates,
            argv=argv,
            rate_hz=_arg_float(argv, "--rate-hz") or DEFAULT_RATE_HZ,
            stow_cfg=_learn_stow(mstates),
        )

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

    def vehicle_commands(self) -> list[_Rec]:
        """The ``vehicle_command`` events that happened (not refused)."""
        return [r for r in self.events if r.kind == "vehicle_command" and not r.did_not_happen()]

    @staticmethod
    def command(r: _Rec) -> str:
        """The command of a ``vehicle_command`` event."""
        return str(r.ddata.get("command", ""))

    @staticmethod
    def decision_rule(d: _Rec) -> str:
        """The safety rule of a decision (a ``/safety/decisions`` record or a ``rule_*`` event)."""
        return str(d.data.get("rule") or d.kind.removeprefix("rule_"))

    @staticmethod
    def actions(d: _Rec) -> list[str]:
        """The actions of a decision."""
        acts = d.data.get("actions")
        if acts is None:
            acts = d.ddata.get("actions")
        return [str(a) for a in acts] if isinstance(acts, list) else []


def _arg_float(argv: tuple[str, ...], name: str) -> float | None:
    for i, a in enumerate(argv):
        value = None
        if a == name and i + 1 < len(argv):
            value = argv[i + 1]
        elif a.startswith(name + "="):
            value = a.split("=", 1)[1]
        if value is not None:
            try:
                return float(value)
            except ValueError:
                return None
    return None


def _learn_stow(mstates: tuple[_Rec, ...]) -> dict[str, float] | None:
    for r in mstates:
        cmd = r.data.get("commanded")
        if r.data.get("stowed") is True and isinstance(cmd, Mapping):
            vals = {k: _num(cmd.get(k)) for k in STOW_TOL}
            if all(v is not None for v in vals.values()):
                return {k: float(v) for k, v in vals.items() if v is not None}
    return None


class Rule(Protocol):
    """One invariant of the audit (see the module docstring): a class with a ``name``, a
    ``summary`` and ``check``. Duck-typed, as flake8's checks are: a rule needs no base class,
    and there is none to share state through."""

    @property
    def name(self) -> str:
        """The rule's name in the report (``arm_gate``)."""
        ...

    @property
    def summary(self) -> str:
        """What it asks of a log, in one line."""
        ...

    def check(self, ctx: AuditContext) -> RuleResult:
        """Judge one log: a fresh ``RuleResult(self.name, "pass")`` with its status, notes, the
        situations judged and the violations."""
        ...
