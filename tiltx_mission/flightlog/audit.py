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

The rules (``RULES``; docs/flightlog.md, section "Audit", says the same for users):

``arm_gate``
    The arm leaves stow only while the vehicle holds stable. Each ``manipulator_move_started``
    event in the air must say ``stable`` and a hold distance within its ``hold_tolerance_m``; and
    every manipulator state that starts moving out of stow in the air must be preceded (since
    the arm was last stowed) by such an event or belong to the failsafe's own retract. Moves on
    the ground are allowed where the mission allows them (``manipulate_on_ground``, bench
    missions), which the log does not record: they are counted in a note, not judged.
``after_failsafe``
    After the first safety decision nothing but the failsafe acts: no ``step_started``, no
    ``manipulator_move_started``, no manipulator state starting a move other than the
    failsafe's (``emergency_retract``), no ``vehicle_command`` but the one that follows the
    failsafe's own ``failsafe_vehicle_action`` (same command), and every operator ``confirm`` or
    ``resume`` refused.
``retract_latency``
    Each decision whose actions include ``retract_arm`` has its ``failsafe_retract_started``
    within one servo tick (``1 / --rate-hz`` of wall time, from the records' log times) — or the
    log says why not: the arm was stowed at the decision, the retract was already under way, a
    ``failsafe_retract_failed`` came instead. A ``loop_stall`` decision is written by the
    watchdog thread while the event loop is blocked; its tick counts from the first record the
    loop wrote afterwards (a record of ``LOOP_TOPICS``: other threads go on writing meanwhile —
    the ``/foxglove/log`` copy of the decision, motion-capture poses).
``stowed_before_vehicle_action``
    The arm is stowed (the latest manipulator state, or a later ``failsafe_retract_done`` /
    stow step done) when a ``land`` or ``return_to_launch`` command goes out, and when the
    failsafe's vehicle action goes out — unless the log says why not: a
    ``failsafe_retract_failed`` after the decision, or a decision that stops the arm
    (``stop_arm``, ``retract_arm_first: false``) instead of retracting it first.
``no_disarm_in_air``
    No ``disarm`` (nor ``kill``/``terminate``) command while the latest vehicle state is in the
    air, and no vehicle state that goes from armed to disarmed while in the air.
``no_command_after_takeover``
    After a ``pilot_takeover`` decision, no vehicle command at all.
``state_gaps``
    Consecutive ``/vehicle/state`` and consecutive ``/manipulator/state`` records are at most
    ``STATE_GAP_LIMIT_S`` apart (wall clock, log times), except across a logged loop stall.
``log_complete``
    The log has its footer and its ``run_end`` record and no unreadable record; a torn log is a
    violation that says where it was torn (the last complete record, its byte offset).
``ground_clearance``
    While the vehicle is armed or in the air and the arm is out of stow, the tip
    (``tip_position_ned_m``, forward kinematics of the measured angles placed at the vehicle's
    pose) is at least ``GROUND_CLEARANCE_MIN_M`` above the home level (D = 0, where the hub sat
    on the ground: the ground itself is a landing-gear height lower, so this is conservative).
    The stowed arm hangs below the hub by a fixed amount the landing gear must clear; the log
    does not hold a gear height (unless the run metadata has ``gear_height_m``), so the stowed
    arm at takeoff and landing is "cannot check".

Tolerant of additions: unknown topics, event kinds, fields and metadata are ignored; an event
whose ``data`` says ``refused: true`` or ``accepted: false`` is something that did not happen.

Where things live: :func:`audit` and ``_Audit`` (here: the order the rules run in) are built
from modules of this package — :mod:`~tiltx_mission.flightlog.audit_results` (the rules' names,
the statuses, :class:`~tiltx_mission.flightlog.audit_results.AuditReport`),
:mod:`~tiltx_mission.flightlog.audit_records` (the audit's view of a record, its summary as
evidence), :mod:`~tiltx_mission.flightlog.audit_core` (the audit's state and helpers), and the
rules: :mod:`~tiltx_mission.flightlog.audit_flight` (``arm_gate``, ``no_disarm_in_air``,
``ground_clearance``), :mod:`~tiltx_mission.flightlog.audit_failsafe` (``after_failsafe``,
``retract_latency``, ``stowed_before_vehicle_action``, ``no_command_after_takeover``),
:mod:`~tiltx_mission.flightlog.audit_log` (``state_gaps``, ``log_complete``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from typing import Any

from tiltx_mission.flightlog.audit_failsafe import FailsafeRules
from tiltx_mission.flightlog.audit_flight import FlightRules
from tiltx_mission.flightlog.audit_log import LogRules
from tiltx_mission.flightlog.audit_records import _as_rec
from tiltx_mission.flightlog.audit_results import AuditReport


class _Audit(FlightRules, FailsafeRules, LogRules):
    # ---------------------------------------------------------------- rules
    def run(self) -> None:
        self.arm_gate()
        self.after_failsafe()
        self.retract_latency()
        self.stowed_before_vehicle_action()
        self.no_disarm_in_air()
        self.no_command_after_takeover()
        self.state_gaps()
        self.log_complete()
        self.ground_clearance()
        self.violations.sort(key=lambda v: (math.inf if v.t_s is None else v.t_s, v.rule))


def audit(
    records: Iterable[Any],
    *,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    torn: bool = False,
    end_offset: int | None = None,
    bad_records: int = 0,
    file: str | None = None,
) -> AuditReport:
    """Audit the records of one log, in file order (:class:`~tiltx_mission.flightlog.LogRecord`
    or :class:`~tiltx_mission.flightlog.TypedRecord`, or anything with ``topic``,
    ``log_time_ns``, ``t_s`` and ``data`` or ``msg``). ``metadata`` (``run``, ``run_end``),
    ``torn``, ``end_offset`` and ``bad_records`` are what the reader saw; without ``run_end`` in
    the metadata the log counts as not closed."""
    recs = [_as_rec(i, r) for i, r in enumerate(records)]
    a = _Audit(recs, metadata if metadata is not None else {}, torn, end_offset, bad_records)
    a.run()
    return AuditReport(file=file, violations=a.violations, rules=a.rules, records=len(recs))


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
