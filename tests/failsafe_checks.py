"""What every failsafe must show in a flight log, shared by the simulator suite
(tests/supervisor/test_failsafes.py) and the whole missions on PX4 SITL (tests/sitl): the same
assertions on our MCAP log whichever vehicle flew.

``tests/`` is on ``sys.path`` through its conftest (pytest's default import mode), so any test
imports this as ``failsafe_checks``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

RETRACT_ENDS = ("failsafe_retract_done", "failsafe_retract_failed")


def check_failsafe_log(
    decisions: Sequence[Any], events: Sequence[Any], rule: str, action: str | None, retract: str = "done"
) -> Any:
    """Assert one failsafe in the log's decisions and events: the first decision is ``rule``; the
    arm retract started and ended as ``retract`` ("done": stowed; "failed": a servo that cannot
    move, the arm holds its last safe goal and the failsafe goes on); the vehicle commands after
    the decision are exactly ``[action]`` (None: no vehicle command at all), each after the retract
    ended; no arm move started after the decision. Returns the first decision."""
    assert decisions, "no safety decision logged"
    first = decisions[0]
    assert first.rule == rule, [(d.rule, d.reason) for d in decisions]
    kinds = [e.kind for e in events]
    t_decision = first.t_s
    # the arm retracted (or, where it could not, said why) before any vehicle command
    assert "failsafe_retract_started" in kinds, kinds
    i_retract = kinds.index("failsafe_retract_started")
    retract_end = next((i for i, k in enumerate(kinds) if k in RETRACT_ENDS and i > i_retract), None)
    assert retract_end is not None, [e.message for e in events[i_retract:]]
    assert kinds[retract_end] == f"failsafe_retract_{retract}", [e.message for e in events[i_retract:]]
    vehicle_cmds_after = [(i, e) for i, e in enumerate(events) if e.kind == "vehicle_command" and e.t_s >= t_decision]
    if action is None:
        assert not vehicle_cmds_after, [e.message for _, e in vehicle_cmds_after]
    else:
        assert [e.data["command"] for _, e in vehicle_cmds_after] == [action], [
            e.message for _, e in vehicle_cmds_after
        ]
        assert vehicle_cmds_after[0][0] > retract_end
    # nothing else was commanded: no arm move started after the decision
    assert not [e.message for e in events if e.kind == "manipulator_move_started" and e.t_s >= t_decision]
    return first


def check_states_continue(t_states: Sequence[float], events: Sequence[Any], t_decision: float, rule: str) -> None:
    """The manipulator state records go on at the publish period while the failsafe runs (the
    safety loop is busy with it, the publisher loop publishes: PUBLISH_FALLBACK_S = 0.75 s of
    mission time at scale 5 after the last record at most). A loop stall is decided while the loop
    is blocked: no record until the stall ends. ``t_states``: the records' ``t_s`` (mission clock)."""
    after = [t for t in t_states if t >= t_decision]
    t_end = next(e.t_s for e in reversed(events) if e.kind == "mission_ended")
    assert len(after) > 10 and t_end - t_decision > 2.0, (len(after), t_end - t_decision)
    gaps = np.diff([*([] if rule == "loop_stall" else [t_decision]), *after, t_end])
    assert np.max(gaps) < 1.5, np.round(gaps, 2)
    assert np.median(gaps) < 0.2, np.round(gaps, 2)  # 0.1 s: the publisher's own period
