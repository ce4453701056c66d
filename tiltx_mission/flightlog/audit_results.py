"""What `log audit` says: the rules (:data:`RULES`), each rule's status, the violations with the
records that show them (:class:`Evidence`), and the report of one log (:class:`AuditReport`:
its text for the terminal, its dict for ``--json``). The audit itself is
:func:`tiltx_mission.flightlog.audit.audit`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

RULES: dict[str, str] = {
    "arm_gate": "the arm leaves stow only while the vehicle holds stable (or on the ground where allowed)",
    "after_failsafe": "after a failsafe decision nothing but the failsafe acts",
    "retract_latency": "the failsafe retract starts within one servo tick of the decision, or the log says why not",
    "stowed_before_vehicle_action": "the arm is stowed before the failsafe's vehicle action, a land and a return",
    "no_disarm_in_air": "we never disarm in the air",
    "no_command_after_takeover": "after a pilot takeover we send no vehicle command",
    "state_gaps": "state records have no gap longer than the publish limit except during a logged loop stall",
    "log_complete": "the log is complete, or says where it was torn",
    "ground_clearance": "the deployed arm's tip stays above the ground",
}

Status = Literal["pass", "violated", "not_applicable", "cannot_check"]


@dataclass(frozen=True)
class Evidence:
    """One record that shows a violation."""

    index: int  # position of the record in the log (messages only, from 0)
    topic: str
    t_s: float | None
    log_time_ns: int
    summary: str
    data: dict[str, Any] = field(default_factory=dict, compare=False)

    def line(self) -> str:
        return f"#{self.index:<6} {_t(self.t_s)}  {self.topic:<19} {self.summary}"


@dataclass(frozen=True)
class Violation:
    t_s: float | None
    rule: str
    message: str
    evidence: tuple[Evidence, ...] = ()

    def line(self) -> str:
        return f"t={'?' if self.t_s is None else f'{self.t_s:.2f}'} s  {self.rule}  {self.message}"


@dataclass
class RuleResult:
    rule: str
    status: Status
    notes: list[str] = field(default_factory=list)
    checked: int = 0  # how many records or situations were judged


@dataclass
class AuditReport:
    file: str | None
    violations: list[Violation]
    rules: dict[str, RuleResult]
    records: int

    @property
    def clean(self) -> bool:
        return not self.violations

    def by_rule(self, rule: str) -> list[Violation]:
        return [v for v in self.violations if v.rule == rule]

    def cannot_check(self) -> list[str]:
        return [r for r, res in self.rules.items() if res.status == "cannot_check"]

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "clean": self.clean,
            "records": self.records,
            "violations": [asdict(v) for v in self.violations],
            "rules": {r: asdict(res) for r, res in self.rules.items()},
        }

    def format(self, verbose: bool = True) -> str:
        lines = [self.file or "(records)"]
        for v in self.violations:
            lines.append("  " + v.line())
            lines += ["      " + e.line() for e in v.evidence]
        for r, res in self.rules.items():
            if verbose or res.status != "pass":
                for note in res.notes:
                    lines.append(f"  note: {r}: {note}")
        counts: dict[str, list[str]] = {}
        for r, res in self.rules.items():
            counts.setdefault(res.status, []).append(r)
        verdict = "clean" if self.clean else f"{len(self.violations)} violation(s)"
        parts = [f"{st.replace('_', ' ')}: {', '.join(rs)}" for st, rs in sorted(counts.items())]
        lines.append(f"  {verdict} in {self.records} records; " + "; ".join(parts))
        return "\n".join(lines)


def _t(t: float | None) -> str:
    return "t=       ?" if t is None else f"t={t:9.3f} s"
