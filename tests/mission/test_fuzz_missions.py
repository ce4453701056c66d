"""Hypothesis fuzzer: mutated and random mission files give a clear ConfigError, never a traceback."""

from __future__ import annotations

import copy
import io
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ruamel.yaml import YAML

from tiltx_mission.errors import ConfigError
from tiltx_mission.mission.plan import load_mission

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

BASE = Path(__file__).parents[2] / "missions" / "wall_inspection.yaml"
_yaml = YAML(typ="safe")
BASE_DATA = _yaml.load(BASE.read_text())

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
values = st.recursive(
    scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=8
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


PATHS = _paths(BASE_DATA)[1:]


def _set(data: Any, path: tuple[Any, ...], value: Any, mode: str) -> None:
    """One mutation at ``path``; TypeError/KeyError/IndexError when an earlier one took the path
    away (its parent replaced by a scalar or None, deleted, shortened): the mutation is skipped."""
    node = data
    for p in path[:-1]:
        node = node[p]
    if not isinstance(node, dict | list):
        raise TypeError(f"{path[:-1]} is no longer a mapping or a list")
    last = path[-1]
    if mode == "delete":
        del node[last]
    elif mode == "replace":
        node[last] = value
    elif isinstance(node, dict):
        node[f"{last}_x"] = value
    else:
        node.insert(last, value)


def _dump(data: Any) -> str:
    buf = io.StringIO()
    YAML(typ="safe").dump(data, buf)
    return buf.getvalue()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    mutations=st.lists(
        st.tuples(st.sampled_from(PATHS), values, st.sampled_from(["delete", "replace", "insert"])),
        min_size=1,
        max_size=3,
    )
)
def test_mutated_missions_fail_cleanly(tmp_path_factory: Any, mutations: list[Any]) -> None:
    data = copy.deepcopy(BASE_DATA)
    for path, value, mode in mutations:
        try:
            _set(data, path, value, mode)
        except (KeyError, IndexError, TypeError):
            continue
    f = tmp_path_factory.mktemp("fz") / "m.yaml"
    f.write_text(_dump(data))
    try:
        load_mission(f)
    except ConfigError as exc:
        assert str(exc).strip()
        assert all(line.startswith(str(f)) for line in exc.problems), exc.problems


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200) | st.binary(max_size=200).map(lambda b: b.decode("latin-1")))
def test_random_text_fails_cleanly(tmp_path_factory: Any, text: str) -> None:
    f = tmp_path_factory.mktemp("fz") / "m.yaml"
    f.write_text(text, encoding="utf-8", errors="surrogateescape")
    try:
        load_mission(f)
    except ConfigError as exc:
        assert str(exc).strip()
