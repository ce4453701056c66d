"""`log audit`: check a flight log against the safety invariants, from the log alone.

:func:`audit` is a pure function over the records of one log (in file order, which is write
order: the writer holds one lock per record) plus what the reader saw around them (metadata,
torn end, unreadable records). It reads no clock and no file; :func:`audit_file` reads a log and
calls it. Each rule says one of four things:

* ``pass`` — the log holds the evidence and no record breaks the rule;
* ``violated`` — with one :class:`Violation` per breach: its time, the rule, a message and the
  records that show it;
* ``not_applicable`` — the situation never arose (no failsafe, no takeover, no land command);
* ``cannot_check`` — the evidence the rule needs is not in the log (an older version of the
  program, a log cut short): never a pass.

The rules are ``RULES``, in the order the report lists them (docs/flightlog.md, section
"Audit", says what each checks for users; each rule's class docstring says it for the code):

=================================  ===========================================================
``arm_gate``                       :class:`~.audit_flight.ArmGate`
``after_failsafe``                 :class:`~.audit_failsafe.AfterFailsafe`
``retract_latency``                :class:`~.audit_failsafe.RetractLatency`
``stowed_before_vehicle_action``   :class:`~.audit_failsafe.StowedBeforeVehicleAction`
``no_disarm_in_air``               :class:`~.audit_flight.NoDisarmInAir`
``no_command_after_takeover``      :class:`~.audit_failsafe.NoCommandAfterTakeover`
``piloted_no_vehicle_command``     :class:`~.audit_piloted.PilotedNoVehicleCommand`
``state_gaps``                     :class:`~.audit_log.StateGaps`
``log_complete``                   :class:`~.audit_log.LogComplete`
``ground_clearance``               :class:`~.audit_flight.GroundClearance`
``positioning_lost``               :class:`~.audit_positioning.PositioningLost`
``back_out_first``                 :class:`~.audit_failsafe.BackOutFirst`
=================================  ===========================================================

Tolerant of additions: unknown topics, event kinds, fields and metadata are ignored; an event
whose ``data`` says ``refused: true`` or ``accepted: false`` is something that did not happen.

Where things live, as flake8's one parse and many small checks: :func:`audit` makes the
audit's view of each record (:mod:`~tiltx_mission.flightlog.audit_records`), analyses the log
once into a frozen :class:`~tiltx_mission.flightlog.audit_context.AuditContext` (records by
topic, decisions, ``--rate-hz``, the stow configuration), and asks each rule of ``RULES`` for
its :class:`~tiltx_mission.flightlog.audit_results.RuleResult` (``Rule.check(ctx)``: a rule owns
its result and sees no other rule); the report (:mod:`~tiltx_mission.flightlog.audit_results`)
gathers them. The rules: :mod:`~tiltx_mission.flightlog.audit_flight` (the flight itself),
:mod:`~tiltx_mission.flightlog.audit_failsafe` (the failsafe and what follows its decisions),
:mod:`~tiltx_mission.flightlog.audit_log` (the log itself). **A new invariant** is one new
:class:`~tiltx_mission.flightlog.audit_context.Rule` in the module of its concern (or a new
``audit_*.py``), added to ``RULES`` here, with its own test (tests/flightlog/test_audit_rules.py
shows the pattern) and its row in docs/flightlog.md.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from tiltx_mission.flightlog.audit_context import AuditContext, Rule
from tiltx_mission.flightlog.audit_failsafe import (
    AfterFailsafe,
    BackOutFirst,
    NoCommandAfterTakeover,
    RetractLatency,
    StowedBeforeVehicleAction,
)
from tiltx_mission.flightlog.audit_flight import ArmGate, GroundClearance, NoDisarmInAir
from tiltx_mission.flightlog.audit_log import LogComplete, StateGaps
from tiltx_mission.flightlog.audit_piloted import PilotedNoVehicleCommand
from tiltx_mission.flightlog.audit_positioning import PositioningLost
from tiltx_mission.flightlog.audit_records import _as_rec
from tiltx_mission.flightlog.audit_results import AuditReport

RULES: tuple[Rule, ...] = (
    ArmGate(),
    AfterFailsafe(),
    RetractLatency(),
    StowedBeforeVehicleAction(),
    NoDisarmInAir(),
    NoCommandAfterTakeover(),
    PilotedNoVehicleCommand(),
    StateGaps(),
    LogComplete(),
    GroundClearance(),
    PositioningLost(),
    BackOutFirst(),
)
"""Every rule of the audit, in the order the report lists them."""


def audit(
    records: Iterable[Any],
    *,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    torn: bool = False,
    end_offset: int | None = None,
    bad_records: int = 0,
    file: str | None = None,
    rules: Sequence[Rule] = RULES,
) -> AuditReport:
    """Audit the records of one log, in file order (:class:`~tiltx_mission.flightlog.LogRecord`
    or :class:`~tiltx_mission.flightlog.TypedRecord`, or anything with ``topic``,
    ``log_time_ns``, ``t_s`` and ``data`` or ``msg``). ``metadata`` (``run``, ``run_end``),
    ``torn``, ``end_offset`` and ``bad_records`` are what the reader saw; without ``run_end`` in
    the metadata the log counts as not closed. ``rules``: which rules to check (all by default;
    their names must differ)."""
    names = [r.name for r in rules]
    if len(set(names)) != len(names):
        raise ValueError(f"audit rules with the same name: {sorted({n for n in names if names.count(n) > 1})}")
    recs = [_as_rec(i, r) for i, r in enumerate(records)]
    ctx = AuditContext.of(recs, metadata if metadata is not None else {}, torn, end_offset, bad_records)
    results = [rule.check(ctx) for rule in rules]
    violations = [v for res in results for v in res.violations]
    violations.sort(key=lambda v: (math.inf if v.t_s is None else v.t_s, v.rule))
    return AuditReport(file=file, violations=violations, rules={r.rule: r for r in results}, records=len(recs))


def audit_file(path: str | os.PathLike[str]) -> AuditReport:
    """Read the log at ``path`` (complete or torn) and audit it. FlightLogError if it is not a
    readable MCAP file."""
    return audit_file_records(path)[0]


def audit_file_records(path: str | os.PathLike[str]) -> tuple[AuditReport, list[Any]]:
    """:func:`audit_file`, and the records it read (for callers that look at them too)."""
    from tiltx_mission.flightlog.reader import read_log

    stream = read_log(path)
    records = list(stream)
    report = audit(
        records,
        metadata=stream.metadata,
        torn=stream.torn,
        end_offset=stream.end_offset,
        bad_records=stream.bad_records,
        file=str(path),
    )
    return report, records
