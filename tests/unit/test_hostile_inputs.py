"""Hostile input files (issue 16, "Bad input"): every reader of a user file is bounded and answers
with a clear error naming the file — alias expansion, size, depth, encoding — never a traceback,
a hang or a ballooning process."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltx_mission import yamlio
from tiltx_mission.errors import ConfigError, UserError
from tiltx_mission.link.auth import MAX_TOKEN_FILE_BYTES, read_token_file
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.mocap.config import load_mocap_config
from tiltx_mission.profile import load_profile
from tiltx_mission.yamlio import (
    MAX_YAML_ALIASES,
    MAX_YAML_BYTES,
    MAX_YAML_DEPTH,
    MAX_YAML_NODES,
    parse_yaml,
    read_yaml,
)

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

ROOT = Path(__file__).parents[2]
BAD = ROOT / "tests" / "mission" / "bad"
LAUGHS = BAD / "billion_laughs.yaml"
SHIPPED = sorted((ROOT / "missions").glob("*.yaml"))
PROFILE = ROOT / "tiltx_mission" / "profiles" / "tiltx_paper.yaml"


def laughs(levels: int = 9, width: int = 9, key: str = "lol") -> str:
    lines = [f'{key}0: &{key}0 "lol"']
    for i in range(1, levels + 1):
        lines.append(f"{key}{i}: &{key}{i} [" + ", ".join([f"*{key}{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ the billion laughs


def test_billion_laughs_mission_is_refused_at_the_alias_that_crosses_the_limit() -> None:
    with pytest.raises(ConfigError) as ei:
        load_mission(LAUGHS)
    msg = str(ei.value)
    assert msg.startswith(f"{LAUGHS}:10:12: ")  # *l4 in the line of lol5
    assert f"YAML aliases expand this document to more than {MAX_YAML_NODES} nodes" in msg
    assert "alias *l4" in msg


def _run_measured(args: list[str], timeout_s: float = 120.0) -> tuple[int, str, int]:
    """Run the CLI in a child of a small wrapper process, so the child's peak RSS is its own
    (RUSAGE_CHILDREN of the wrapper), not that of another test's subprocess."""
    wrapper = textwrap.dedent(
        """
        import json, resource, subprocess, sys
        r = subprocess.run(sys.argv[1:], capture_output=True, text=True)
        rss_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        print(json.dumps({"rc": r.returncode, "stderr": r.stderr, "rss_kib": rss_kib}))
        """
    )
    r = subprocess.run(
        [sys.executable, "-c", wrapper, sys.executable, "-m", "tiltx_mission", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    out = json.loads(r.stdout)
    return out["rc"], out["stderr"], out["rss_kib"]


def test_billion_laughs_through_validate_answers_without_ballooning() -> None:
    rc, stderr, rss_kib = _run_measured(["validate", str(LAUGHS)])
    assert rc == 1, stderr  # validate's exit code for an invalid file (see test_bad_missions)
    assert "Traceback" not in stderr
    assert f"{LAUGHS}:10:12: YAML aliases expand this document to more than {MAX_YAML_NODES} nodes" in stderr
    assert rss_kib < 500 * 1024, f"validate grew to {rss_kib / 1024:.0f} MB"


def test_billion_laughs_through_run_is_a_setup_error(tmp_path: Path) -> None:
    rc, stderr, rss_kib = _run_measured(["run", str(LAUGHS), "--logs-dir", str(tmp_path)])
    assert rc == 2, stderr
    assert "Traceback" not in stderr
    assert str(LAUGHS) in stderr and "YAML aliases expand" in stderr
    assert rss_kib < 500 * 1024, f"run grew to {rss_kib / 1024:.0f} MB"
    assert not list(tmp_path.iterdir())


def test_laughs_through_merge_keys_are_counted_too() -> None:
    text = "a: &a {x: 1, y: 2}\n"
    for i in range(1, 8):
        text += f"m{i}: &m{i}\n  <<: [" + ", ".join([f"*{'a' if i == 1 else f'm{i - 1}'}"] * 9) + "]\n"
    with pytest.raises(ConfigError, match=r"^m\.yaml:\d+:\d+: YAML aliases expand this document to more than"):
        parse_yaml(text, "m.yaml")


def test_recursive_alias_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"^r\.yaml:1:8: recursive YAML alias \*a"):
        parse_yaml("a: &a [*a]\n", "r.yaml")
    with pytest.raises(ConfigError, match=r"^r\.yaml:2:6: recursive YAML alias \*m"):
        parse_yaml("m: &m\n  x: *m\n", "r.yaml")


def test_expanded_node_count_is_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    # root map, key a, list &a of 9 scalars, key b, list of 50 aliases to &a: 1+1+10+1+1+50*10 nodes.
    text = "a: &a [1, 2, 3, 4, 5, 6, 7, 8, 9]\nb: [" + ", ".join(["*a"] * 50) + "]\n"
    expanded = 1 + 1 + 10 + 1 + 1 + 50 * 10
    monkeypatch.setattr(yamlio, "MAX_YAML_NODES", expanded)
    data = parse_yaml(text, "n.yaml")
    assert len(data["b"]) == 50 and data["b"][0] is data["a"]  # shared, never copied
    monkeypatch.setattr(yamlio, "MAX_YAML_NODES", expanded - 1)
    with pytest.raises(ConfigError, match=rf"n\.yaml:2:\d+: .*more than {expanded - 1} nodes"):
        parse_yaml(text, "n.yaml")


def test_plain_nodes_count_against_the_node_limit() -> None:
    text = "a: [" + "1, " * MAX_YAML_NODES + "1]\n"
    with pytest.raises(ConfigError, match=rf"^f\.yaml:1:\d+: more than {MAX_YAML_NODES} YAML nodes in one document"):
        parse_yaml(text, "f.yaml")
    parse_yaml("a: [" + "1, " * (MAX_YAML_NODES - 10) + "1]\n", "f.yaml")


def test_alias_count_limit() -> None:
    ok = "x: &x 1\nmany: [" + ", ".join(["*x"] * MAX_YAML_ALIASES) + "]\n"
    assert len(parse_yaml(ok, "a.yaml")["many"]) == MAX_YAML_ALIASES
    with pytest.raises(ConfigError, match=rf"^a\.yaml:2:\d+: more than {MAX_YAML_ALIASES} YAML aliases"):
        parse_yaml(ok.replace("]", ", *x]"), "a.yaml")


# ------------------------------------------------------------------ depth and size


@pytest.mark.parametrize(
    "text",
    [
        "a: " + "[" * 100_000,  # unbalanced: the limit comes before the syntax error
        "a: " + "[" * (MAX_YAML_DEPTH + 5) + "]" * (MAX_YAML_DEPTH + 5),
        "a: " + "{b: " * (MAX_YAML_DEPTH + 5) + "}" * (MAX_YAML_DEPTH + 5),
        "".join("  " * i + f"k{i}:\n" for i in range(MAX_YAML_DEPTH + 5)),
        "".join("  " * i + "-\n" for i in range(MAX_YAML_DEPTH + 5)),
    ],
    ids=["flow-unbalanced", "flow-lists", "flow-maps", "block-maps", "block-lists"],
)
def test_deep_nesting_is_refused(text: str) -> None:
    with pytest.raises(ConfigError, match=rf"^d\.yaml:\d+:\d+: nested more than {MAX_YAML_DEPTH} levels deep"):
        parse_yaml(text, "d.yaml")


def test_nesting_at_the_limit_is_read() -> None:
    depth = MAX_YAML_DEPTH - 1  # the root mapping is one level
    data = parse_yaml("a: " + "[" * depth + "1" + "]" * depth, "d.yaml")
    for _ in range(depth):
        data = data["a"] if isinstance(data, dict) else data[0]
    assert data == [1]
    depth += 1
    with pytest.raises(ConfigError, match=rf"^d\.yaml:1:{3 + depth}: nested more than {MAX_YAML_DEPTH} levels"):
        parse_yaml("a: " + "[" * depth + "1" + "]" * depth, "d.yaml")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("a: 2020-02-30\n", "day is out of range for month"),
        ("a: !!int x\n", "invalid literal for int()"),
        ("a: !!float x\n", "could not convert string to float"),
    ],
)
def test_values_a_constructor_rejects_are_config_errors(text: str, problem: str) -> None:
    with pytest.raises(ConfigError, match=rf"^v\.yaml: YAML value that cannot be read: {re.escape(problem)}"):
        parse_yaml(text, "v.yaml")


def test_oversize_yaml_file_is_refused_without_reading_it(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:
        f.write(b"mission: big\n")
        f.truncate(2**30)  # sparse: 1 GiB that costs nothing unless it is read
    with pytest.raises(ConfigError) as ei:
        load_mission(big)
    assert str(ei.value) == (
        f"{big}: 1048576 KiB, larger than the {MAX_YAML_BYTES // 1024} KiB limit of YAML files; is it the right file?"
    )
    just = tmp_path / "just.yaml"
    just.write_bytes(b"a: 1\n" + b"#" * (MAX_YAML_BYTES - 6) + b"\n")
    assert read_yaml(just) == {"a": 1}
    just.write_bytes(just.read_bytes() + b"\n")
    with pytest.raises(ConfigError, match="larger than the 256 KiB limit"):
        read_yaml(just)


def test_endless_device_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"^/dev/zero: more than 256 KiB, larger than the 256 KiB limit"):
        read_yaml("/dev/zero")


def test_binary_file_is_refused_naming_the_byte(tmp_path: Path) -> None:
    p = tmp_path / "m.yaml"
    p.write_bytes(b"mission: x\n\xff\xfe")
    with pytest.raises(ConfigError, match=rf"^{p}: not a UTF-8 text file \(invalid start byte at byte 11\)"):
        load_mission(p)


def test_crlf_positions_are_those_of_an_editor(tmp_path: Path) -> None:
    p = tmp_path / "m.yaml"
    p.write_bytes(b"mission: x\r\nflies: false\r\nsteps: [\r\n  {do: dwell, duration_s: 1, bogus: 2}]\r\n")
    with pytest.raises(ConfigError, match=rf"^{p}:4:30: "):
        load_mission(p)


# ------------------------------------------------------------------ every reader goes through the bounds


def test_profile_mocap_and_mission_profile_readers_are_bounded(tmp_path: Path) -> None:
    hostile = tmp_path / "laughs.yaml"
    hostile.write_text(laughs())
    with pytest.raises(ConfigError, match=rf"^{hostile}:\d+:\d+: YAML aliases expand"):
        load_profile(hostile)
    with pytest.raises(ConfigError, match=rf"^{hostile}:\d+:\d+: YAML aliases expand"):
        load_mocap_config(hostile)
    mission = tmp_path / "m.yaml"
    mission.write_text((ROOT / "missions" / "wall_inspection.yaml").read_text())
    with pytest.raises(ConfigError, match=rf"{hostile}:\d+:\d+: YAML aliases expand"):
        load_mission(mission, profile=hostile)


def test_shipped_files_are_well_inside_the_limits() -> None:
    for path in [*SHIPPED, PROFILE]:
        assert path.stat().st_size * 20 < MAX_YAML_BYTES, path
        read_yaml(path)  # no limit crossed
        load_mission(path) if path in SHIPPED else load_profile(path)


# ------------------------------------------------------------------ token files


def test_token_file_bounds(tmp_path: Path) -> None:
    big = tmp_path / "big.token"
    big.write_text("x" * (MAX_TOKEN_FILE_BYTES + 1))
    with pytest.raises(UserError, match=rf"^token file {big}: larger than the {MAX_TOKEN_FILE_BYTES}-byte limit"):
        read_token_file(big)
    ok = tmp_path / "ok.token"
    ok.write_text("s3cret\n" + "#" * (MAX_TOKEN_FILE_BYTES - 7))
    assert read_token_file(ok) == "s3cret"
    binary = tmp_path / "bin.token"
    binary.write_bytes(b"\x80\x81secret")
    with pytest.raises(UserError, match=rf"^token file {binary}: not a UTF-8 text file .*at byte 0"):
        read_token_file(binary)
    with pytest.raises(UserError, match=rf"^token file {tmp_path}: is a directory"):
        read_token_file(tmp_path)
    with pytest.raises(UserError, match=r"^operator token file /dev/zero: larger than"):
        read_token_file("/dev/zero", what="operator token file")


# ------------------------------------------------------------------ fuzz

_FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

yaml_pieces = st.sampled_from(
    [
        "a: ",
        "&x ",
        "&y ",
        "*x",
        "*y",
        "<<: ",
        "[",
        "]",
        "{",
        "}",
        ", ",
        "- ",
        "\n",
        "  ",
        ": ",
        "? ",
        "!!str ",
        "!!binary ",
        "!!timestamp ",
        "!tag ",
        "2020-02-30",
        "a: 2020-02-30\n",
        "a: !!int x\n",
        "a: !!float 0x\n",
        "? [a, *x]\n: 1\n",
        "1e999",
        "0x",
        "'",
        '"',
        "\\",
        "#",
        "---\n",
        "...\n",
        "%YAML 1.2\n",
        "\t",
        "\x00",
        "\ufeff",
        "mission: m\n",
        "steps:\n",
        "  - do: dwell\n",
        "    duration_s: 1\n",
        "profile: ",
    ]
)
yaml_texts = st.one_of(
    st.text(max_size=200),
    st.lists(yaml_pieces | st.text(max_size=4), max_size=60).map("".join),
    st.builds(
        lambda lv, w, tail: laughs(lv, w) + tail,
        st.integers(1, 9),
        st.integers(1, 12),
        st.sampled_from(["", "steps: *lol3\n", "mission: *lol1\n"]),
    ),
)


@_FUZZ
@given(yaml_texts)
def test_fuzz_parse_yaml_gives_only_config_errors(text: str) -> None:
    try:
        parse_yaml(text, "fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml"), str(exc)


@_FUZZ
@given(yaml_texts | st.binary(max_size=300).map(lambda b: b.decode("latin-1")), st.booleans())
def test_fuzz_mission_and_profile_loaders_give_only_config_errors(text: str, as_profile: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.yaml"
        p.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            load_profile(p) if as_profile else load_mission(p)
        except ConfigError as exc:
            assert str(p) in str(exc), str(exc)


@_FUZZ
@given(st.binary(max_size=MAX_TOKEN_FILE_BYTES + 64))
def test_fuzz_token_file_gives_a_secret_or_a_user_error(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.token"
        p.write_bytes(data)
        try:
            token = read_token_file(p)
        except UserError as exc:
            assert str(p) in str(exc)
        else:
            assert token and token == token.strip() and "\n" not in token
