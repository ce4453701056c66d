"""What `log audit` says: each rule's status, the violations with the records that show them
(:class:`Evidence`), each rule's result (:class:`RuleResult`: what a rule's ``check`` returns),
and the report of one log (:class:`AuditReport`: its text for the terminal, its dict for
``--json``). The audit itself is :func:`tiltx_mission.flightlog.audit.audit`; the rules are
``tiltx_mission.flightlog.audit.RULES``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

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


class ShowsEvidence(Protocol):
    """A record that can stand as evidence of a violation (the audit's view of a record)."""

    def evidence(self) -> Evidence: ...


@dataclass
class RuleResult:
    """One rule's verdict on one log: built by the rule's ``check`` and returned. Its status
    starts as ``pass``; :meth:`violate` makes it ``violated`` for good, :meth:`conclude` sets
    another status unless a violation was found."""

    rule: str
    status: Status
    notes: list[str] = field(default_factory=list)
    checked: int = 0  # how many records or situations were judged
    violations: list[Violation] = field(default_factory=list)  # in the order the rule found them

    def violate(self, t_s: float | None, message: str, *evidence: ShowsEvidence) -> None:
        self.violations.append(Violation(t_s, self.rule, message, tuple(e.evidence() for e in evidence)))
        self.status = "violated"

    def conclude(self, status: Status, note: str | None = None) -> None:
        """The rule's status (unless it is violated already), and a note saying why."""
        if self.status != "violated":
            self.status = status
        if note:
            self.notes.append(note)

    def note(self, note: str) -> None:
        self.notes.append(note)

    def to_dict(self) -> dict[str, Any]:
        """The rule's entry in ``--json`` (its violations are the report's)."""
        return {"rule": self.rule, "status": self.status, "notes": list(self.notes), "checked": self.checked}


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
            "rules": {r: res.to_dict() for r, res in self.rules.items()},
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
