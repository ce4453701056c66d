"""Randomized fault campaigns (issue 16, benchmarks/fault_campaign.py): the generator is
reproducible and covers every fault kind with specs `run --fault` accepts; a small fixed-seed
sample runs end to end with every log audited clean; the campaigns' findings are regression
tests here."""

from __future__ import annotations

import collections
import importlib.util
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType, SimpleNamespace

import pytest
from supervisor_helpers import HERE, ROOT, SHORT, RunPool, RunSpec, module_runs

from tiltx_mission.mission.plan import load_mission
from tiltx_mission.supervisor.faults import parse_one


def _load_campaign() -> ModuleType:
    path = ROOT / "benchmarks" / "fault_campaign.py"
    spec = importlib.util.spec_from_file_location("fault_campaign", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


fc = _load_campaign()
GOTO = HERE / "missions" / "short_goto.yaml"

SAMPLE_SEED = 16
SAMPLE_RUNS = 4  # seed 16, runs 0-3: a pause and its resume, a loop stall, a confirm with nothing
# waiting, a pilot takeover before a confirm that never comes (the operator's abort refused)
SAMPLE_SCALE = 4.0


def _kind(spec: str) -> str:
    return re.split(r"[:@]", spec, maxsplit=1)[0]


def _when(spec: str) -> tuple[str, float]:
    m = re.fullmatch(r".*@step=([a-z_]+|\d+)\+([0-9.]+)", spec)
    assert m is not None, spec
    return m.group(1), float(m.group(2))


def test_same_seed_same_commands() -> None:
    a = [fc.draw(7, i).command(4, f"run-{i}.mcap") for i in range(50)]
    b = [fc.draw(7, i).command(4, f"run-{i}.mcap") for i in range(50)]
    assert a == b
    assert a != [fc.draw(8, i).command(4, f"run-{i}.mcap") for i in range(50)]
    assert len(set(a)) == len(a)
    # a run of a campaign is the same draw whatever else is drawn around it (--only, --start)
    assert fc.draw(7, 31) == fc.draw(7, 31)
    assert fc.draw(7, 31).command(4, "x.mcap") == [fc.draw(7, i) for i in range(40)][31].command(4, "x.mcap")


def test_draws_cover_every_kind_and_parse() -> None:
    plans = {m: load_mission(ROOT / m) for m in fc.MISSIONS}
    kinds: collections.Counter[str] = collections.Counter()
    missions: collections.Counter[str] = collections.Counter()
    modes: collections.Counter[str] = collections.Counter()
    for i in range(200):
        d = fc.draw(3, i)
        missions[d.mission] += 1
        modes[d.confirm] += 1
        plan = plans[d.mission]
        steps = fc.mission_steps(d.mission)
        host = SimpleNamespace(plan=plan)
        prompts = [s for s in steps if s.needs_confirm]
        # one to three faults (a pause brings its resume), then the answers to the prompts
        assert 1 <= len(d.faults) <= 2 * 3 + len(prompts)
        for spec in d.faults:
            kinds[_kind(spec)] += 1
            f = parse_one(spec, host)  # what `run --fault` does with it: no UserError
            ref, off = _when(spec)
            step = steps[f.at_step] if f.at_step is not None else next(s for s in steps if s.kind == f.at_kind)
            assert ref == (step.kind if step.first_of_kind else str(step.number))
            if _kind(spec) not in ("operator-resume", "operator-confirm", "operator-abort"):
                assert off <= max(step.estimate_s, 5.0) + 0.05, spec  # inside the step's estimate
        argv = d.run_args(4, "x.mcap")
        assert ("--auto-confirm" in argv) == (d.confirm == "auto")
        assert argv[0] == d.mission and argv[-2:] == ["--log", "x.mcap"]
    assert set(kinds) == set(fc.ALL_KINDS), set(fc.ALL_KINDS) - set(kinds)
    assert set(missions) == set(fc.MISSIONS)
    assert set(modes) == set(fc.CONFIRM_MODES)


def test_operator_schedules_end() -> None:
    """A pause is always followed by its resume in the same step; a missing confirm by the
    operator's abort; a late confirm answers every prompt of the mission."""
    for i in range(300):
        d = fc.draw(5, i)
        steps = fc.mission_steps(d.mission)
        prompts = [s for s in steps if s.needs_confirm]
        for j, spec in enumerate(d.faults):
            if _kind(spec) == "operator-pause":
                nxt = d.faults[j + 1]
                assert _kind(nxt) == "operator-resume"
                assert _when(nxt)[0] == _when(spec)[0] and _when(nxt)[1] > _when(spec)[1]
        tail = [s for s in d.faults if _kind(s) in ("operator-confirm", "operator-abort")]
        if d.confirm == "late" and prompts:
            refs = [_when(s)[0] for s in tail[-len(prompts) :]]
            assert refs == [p.kind if p.first_of_kind else str(p.number) for p in prompts]
        if d.confirm == "missing":
            assert prompts and _kind(d.faults[-1]) == "operator-abort"
            assert _when(d.faults[-1])[0] == (prompts[0].kind if prompts[0].first_of_kind else str(prompts[0].number))


@pytest.mark.slow
def test_fixed_seed_sample(tmp_path: Path) -> None:
    draws = [fc.draw(SAMPLE_SEED, i) for i in range(SAMPLE_RUNS)]
    results = fc.run_campaign(draws, tmp_path, time_scale=SAMPLE_SCALE, jobs=2, timeout_s=240.0)
    text = fc.summary(results, seed=SAMPLE_SEED, time_scale=SAMPLE_SCALE, wall_s=1.0, out=tmp_path)
    print(text)
    assert [r.draw.index for r in results] == list(range(SAMPLE_RUNS))
    for r in results:
        assert r.code in (0, 3, 4, 5), f"run {r.draw.index}: {r.outcome}\n{text}"
        assert r.unreadable is None, text
        assert r.violations == [], text
        assert not r.finding
    # clean runs leave nothing behind
    assert list(tmp_path.iterdir()) == []


# ============================================================================ findings

# The findings' runs, read by the test of the same name; run two at a time (as the campaign does).
FINDINGS: dict[str, RunSpec] = {
    "test_watchdog_loop_stall_latches_before_the_executor_runs": (
        GOTO, ("--time-scale", "4", "--fault", "loop-stall:2.2@step=hold+1.4"), True,
    ),
    "test_short_loop_block_is_logged": (
        SHORT, ("--time-scale", "4", "--fault", "loop-stall:0.8@step=extend+1.8"), True,
    ),
    "test_short_loop_block_at_the_end_of_a_failsafe_is_logged": (
        GOTO,
        ("--time-scale", "4",
         "--fault", "allow-arm@step=goto+1.7",
         "--fault", "loop-stall:0.7@step=takeoff+4.9",
         "--fault", "low_voltage@step=hold+1.1"),
        True,
    ),
}  # fmt: skip


@pytest.fixture(scope="module")
def findings(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunPool]:
    def run_of(item: pytest.Item) -> str | None:
        return item.name if item.name in FINDINGS else None

    yield from module_runs(request, tmp_path_factory.mktemp("findings"), FINDINGS, run_of)


@pytest.mark.slow
def test_watchdog_loop_stall_latches_before_the_executor_runs(findings: RunPool) -> None:
    """Campaign finding (seed 1600, run 5; fixed by d9f6d62, close_from_thread): the loop-stall
    decision taken in the watchdog thread while the loop was blocked did not latch; when the loop
    ran again the executor ran first, ended the hold and started the goto (``goto_ned`` sent by the
    mission) before the safety loop carried the decision out (2 of 3 runs before the fix)."""
    r = findings.result("test_watchdog_loop_stall_latches_before_the_executor_runs")  # loop-stall:2.2@step=hold+1.4
    assert r.code == 4, r.stdout + r.stderr
    recs = r.records()
    first = next(i for i, x in enumerate(recs) if x.topic == "/safety/decisions")
    assert recs[first].msg.rule == "loop_stall"
    after = [x.msg for x in recs[first + 1 :] if x.topic == "/mission/events"]
    assert [e.kind for e in after if e.kind == "step_started"] == []
    assert [e.data for e in after if e.kind == "vehicle_command" and not e.data.get("failsafe")] == []
    # (run_mission has audited the log: no violation)


@pytest.mark.slow
def test_short_loop_block_is_logged(findings: RunPool) -> None:
    """Campaign finding (seed 16, run 19): a loop block shorter than loop_stall_timeout_s (0.8 s <
    1 s) stopped the state records for longer than the audit's gap limit with nothing in the log
    to say why. The publisher now logs such a block (loop_stall_below_limit); no failsafe."""
    # run_mission audits the log: state_gaps on /vehicle/state and /manipulator/state
    r = findings.result("test_short_loop_block_is_logged")  # loop-stall:0.8@step=extend+1.8
    assert r.code == 0, r.stdout + r.stderr
    blocks = [e for e in r.events() if e.kind == "loop_stall_below_limit"]
    assert blocks and 0.6 < blocks[0].data["blocked_s"] < 1.0, [e.message for e in blocks]


@pytest.mark.slow
def test_short_loop_block_at_the_end_of_a_failsafe_is_logged(findings: RunPool) -> None:
    """Campaign finding (seed 1600, runs 29 and 89): the block came as the failsafe finished, the
    run ended before the publisher looked again, and the gap went unexplained. The publisher now
    judges its lateness right after each sleep."""
    r = findings.result("test_short_loop_block_at_the_end_of_a_failsafe_is_logged")  # short_goto, 3 faults
    assert r.code == 4, r.stdout + r.stderr
    assert "loop_stall_below_limit" in r.kinds()
