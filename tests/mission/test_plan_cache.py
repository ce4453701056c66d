"""The plan cache (tiltx_mission/mission/plan_cache.py): a plan kept by `validate` or a run is the
plan the compile gives, it is used only for exactly the same inputs and code, and a cache that is
broken, foreign or unwritable never stops a run (the plan is compiled, with a warning)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_approach_calibrated import calibrated

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.flightlog.reader import read_log
from tiltx_mission.mission import plan_cache
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.mission.plan_cache import load_plan
from tiltx_mission.profile import default_profile

ROOT = Path(__file__).parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "plans"
    monkeypatch.setenv(plan_cache.ENV, str(d))
    return d


@pytest.fixture
def mission(tmp_path: Path) -> Path:
    p = tmp_path / "m" / "wall.yaml"
    p.parent.mkdir()
    shutil.copy(WALL, p)
    return p


@pytest.fixture(scope="module")
def cal_profile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped arm's model marked calibrated (tests/mission/test_approach_calibrated.py's)."""
    path = tmp_path_factory.mktemp("cal") / "cal.yaml"
    write_profile(calibrated(), path)
    return path


def test_a_kept_plan_is_the_plan_the_compile_gives(cache: Path, mission: Path) -> None:
    first = load_plan(mission, keep_min_s=0.0)
    assert not first.from_cache and first.path is not None and first.path.parent == cache
    second = load_plan(mission, keep_min_s=0.0)
    assert second.from_cache and second.path == first.path
    assert second.compiled_at is not None and second.compile_s is None
    fresh = load_mission(mission)
    assert second.plan == fresh
    assert second.plan.steps == fresh.steps
    assert "taken from the plan cache" in second.describe() and second.origin().startswith("plan cache ")
    assert first.origin() == "compiled"


def test_a_calibrated_plan_keeps_its_lines_and_stow(cache: Path, cal_profile: Path) -> None:
    first = load_plan(WALL, cal_profile)
    assert first.path is not None, "a calibrated plan takes seconds to compile: it is kept"
    second = load_plan(WALL, cal_profile)
    assert second.from_cache
    lines = [(a.insert_line, b.insert_line) for a, b in zip(first.plan.steps, second.plan.steps, strict=True)]
    assert any(a is not None for a, _ in lines), "wall_inspection's insertion has a calibrated line"
    for a, b in lines:
        assert (a is None) == (b is None)
        if a is not None:
            assert a.matches(b.start, b.distance_m, b.direction_u)
            np.testing.assert_array_equal(a.line.configs, b.line.configs)
            np.testing.assert_array_equal(a.line.tips_u, b.line.tips_u)
    assert first.plan.arm_model is not None and second.plan.arm_model is not None
    assert second.plan.arm_model.stowed == first.plan.arm_model.stowed


@pytest.mark.parametrize("change", ["text", "path", "profile", "code"])
def test_any_change_of_the_inputs_or_the_code_compiles_again(
    cache: Path, mission: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, change: str
) -> None:
    assert load_plan(mission, keep_min_s=0.0).path is not None
    profile = None
    if change == "text":  # a comment only: the positions in its messages may move
        mission.write_text(mission.read_text() + "# a note\n")
    elif change == "path":
        other = tmp_path / "other.yaml"
        shutil.copy(mission, other)
        mission = other
    elif change == "profile":
        prof = default_profile()
        prof = prof.model_copy(
            update={
                "limits": prof.limits.model_copy(update={"tracking_error_deg": prof.limits.tracking_error_deg + 0.5})
            }
        )
        profile = tmp_path / "p.yaml"
        write_profile(prof, profile)
    else:
        monkeypatch.setattr(plan_cache, "_code_hash", "0" * 64)
    again = load_plan(mission, profile, keep_min_s=0.0)
    assert not again.from_cache
    assert len(list(cache.glob("*" + plan_cache.SUFFIX))) == 2


def test_a_broken_cache_file_is_left_out_and_replaced(cache: Path, mission: Path) -> None:
    path = load_plan(mission, keep_min_s=0.0).path
    assert path is not None
    path.write_bytes(b"not a pickle")
    got = load_plan(mission, keep_min_s=0.0)
    assert not got.from_cache
    assert got.warning is not None and "cannot load" in got.warning and str(path) in got.warning
    assert load_plan(mission, keep_min_s=0.0).from_cache  # written again


def test_a_file_others_may_write_is_never_loaded(cache: Path, mission: Path) -> None:
    path = load_plan(mission, keep_min_s=0.0).path
    assert path is not None
    os.chmod(path, 0o666)
    got = load_plan(mission, keep_min_s=0.0)
    assert not got.from_cache and got.warning is not None and "writable by others" in got.warning
    os.chmod(cache, 0o777)
    path.unlink()
    got = load_plan(mission, keep_min_s=0.0)
    assert not got.from_cache and got.path is None
    assert got.warning is not None and "cannot keep the plan" in got.warning and "writable by others" in got.warning
    assert not path.exists()


def test_a_link_in_place_of_a_plan_is_never_loaded(cache: Path, mission: Path, tmp_path: Path) -> None:
    path = load_plan(mission, keep_min_s=0.0).path
    assert path is not None
    target = tmp_path / "elsewhere.pickle"
    path.rename(target)
    path.symlink_to(target)
    got = load_plan(mission, keep_min_s=0.0)
    assert not got.from_cache and got.warning is not None and "not a regular file" in got.warning


def test_a_plan_of_another_key_is_not_taken(cache: Path, mission: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.yaml"
    shutil.copy(mission, other)
    a = load_plan(mission, keep_min_s=0.0).path
    b = load_plan(other, keep_min_s=0.0).path
    assert a is not None and b is not None and a != b
    shutil.copy(b, a)  # the file of another mission under this one's name
    got = load_plan(mission, keep_min_s=0.0)
    assert not got.from_cache and got.warning is not None and "not a plan of this mission" in got.warning


def test_no_cache_when_off_or_refused(tmp_path: Path, mission: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(plan_cache.ENV, "off")
    assert plan_cache.default_directory() is None
    got = load_plan(mission, keep_min_s=0.0)
    assert got.path is None and not got.from_cache and got.warning is None
    d = tmp_path / "plans"
    monkeypatch.setenv(plan_cache.ENV, str(d))
    assert load_plan(mission, keep_min_s=0.0, cache=False).path is None
    assert not d.exists()
    monkeypatch.delenv(plan_cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert plan_cache.default_directory() == tmp_path / "xdg" / "tiltx-mission" / "plans"


def test_a_quick_plan_is_not_kept(cache: Path, mission: Path) -> None:
    got = load_plan(mission)  # the shipped profile: a tenth of a second
    assert got.compile_s is not None and got.compile_s < plan_cache.KEEP_MIN_S
    assert got.path is None and not cache.exists()


def test_the_least_recently_used_plans_go(cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(plan_cache, "MAX_PLANS", 2)
    paths = []
    for i in range(3):
        p = tmp_path / f"m{i}.yaml"
        shutil.copy(WALL, p)
        got = load_plan(p, keep_min_s=0.0)
        assert got.path is not None
        os.utime(got.path, (1000.0 + i, 1000.0 + i))
        paths.append(got.path)
    assert [p.exists() for p in paths] == [False, True, True]


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tiltx_mission", *args], capture_output=True, text=True, timeout=300, env=env
    )


def test_validate_keeps_the_plan_and_run_takes_it(cal_profile: Path, tmp_path: Path) -> None:
    env = dict(os.environ, **{plan_cache.ENV: str(tmp_path / "plans")})
    v = _cli("validate", str(WALL), "--profile", str(cal_profile), env=env)
    assert v.returncode == 0, v.stderr
    assert "kept in the plan cache" in v.stdout
    log = tmp_path / "run.mcap"
    r = _cli(
        "run", str(WALL), "--profile", str(cal_profile), "--log", str(log), "--no-link", "--auto-confirm",
        "--time-scale", "8", env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "taken from the plan cache" in r.stdout
    stream = read_log(log, topics={"/mission/events"})
    for _ in stream:
        pass
    meta = stream.metadata["run"]
    assert meta["plan"].startswith("plan cache ") and "(compiled at " in meta["plan"]
    n = _cli("validate", str(WALL), "--profile", str(cal_profile), "--no-plan-cache", env=env)
    assert n.returncode == 0 and "plan cache" not in n.stdout
