"""`run --link-host`: a non-loopback link without a token (or with an unreadable token file) is
refused with the right flag, before anything is created — no flight log, no logs folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from tiltx_mission import cli

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

MISSION = Path(__file__).resolve().parents[2] / "missions" / "wall_inspection.yaml"


def run_cli(capsys, *argv: str) -> tuple[int, str]:
    code = cli.main(["run", str(MISSION), *argv])
    return code, capsys.readouterr().err


def test_any_address_without_a_token_is_refused_with_the_real_flag_and_no_log(capsys, tmp_path):
    logs = tmp_path / "logs"
    code, err = run_cli(capsys, "--link-host", "0.0.0.0", "--logs-dir", str(logs))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert "refusing to listen on '0.0.0.0' without a token" in lines[0]
    assert "--token-file FILE" in lines[0] and "--link-token-file" not in lines[0]
    assert not logs.exists()


def test_the_advised_flag_exists(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--token-file FILE" in out and "--link-token-file" not in out


@pytest.mark.parametrize("flag", ["--token-file", "--observer-token-file"])
def test_a_missing_token_file_is_refused_before_the_log(capsys, tmp_path, flag):
    log = tmp_path / "run.mcap"
    good = tmp_path / "op.token"
    good.write_text("s3cret-token\n")
    good.chmod(0o600)
    extra = ["--token-file", str(good)] if flag == "--observer-token-file" else []
    code, err = run_cli(
        capsys, "--link-host", "0.0.0.0", *extra, flag, str(tmp_path / "missing.token"), "--log", str(log)
    )
    assert code == 2
    assert "missing.token: no such file" in err and len(err.strip().splitlines()) == 1
    assert not log.exists()


def test_tui_checks_the_link_even_with_no_link(capsys, tmp_path):
    """--tui turns the link on (the dashboard reads it): the same check applies."""
    log = tmp_path / "run.mcap"
    code, err = run_cli(capsys, "--tui", "--no-link", "--link-host", "0.0.0.0", "--log", str(log))
    assert code == 2 and "--token-file FILE" in err
    assert not log.exists()


def test_identical_secrets_are_refused_with_the_arguments_before_the_log_and_the_simulators(
    capsys, tmp_path, monkeypatch
):
    """Issue 28: the same secret in both token files would let every observer command. Refused
    with the other argument checks: no flight log, no logs folder, nothing brought up."""
    from tiltx_mission.supervisor import bringup

    started: list[object] = []
    real_bring_up = bringup.bring_up

    async def spy(sup, stack):  # type: ignore[no-untyped-def]
        started.append(sup)
        return await real_bring_up(sup, stack)

    monkeypatch.setattr(bringup, "bring_up", spy)
    op, ob = tmp_path / "op.token", tmp_path / "ob.token"
    for f in (op, ob):
        f.write_text("the-same-s3cret\n")
        f.chmod(0o600)
    logs = tmp_path / "logs"
    code, err = run_cli(capsys, "--token-file", str(op), "--observer-token-file", str(ob), "--logs-dir", str(logs))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"--token-file {op} and --observer-token-file {ob} hold the same secret" in lines[0]
    assert not logs.exists() and started == []


@pytest.mark.parametrize(("mode", "who"), [(0o644, "everyone"), (0o640, "its group"), (0o604, "everyone")])
def test_a_token_file_others_can_read_is_warned_about_on_stderr(capsys, tmp_path, mode, who):
    """Issue 28: the warning reached only `logging`, which the CLI keeps quiet. It is printed with
    the argument checks (here the run then stops at a missing observer file: nothing starts)."""
    op = tmp_path / "op.token"
    op.write_text("s3cret-token\n")
    op.chmod(mode)
    code, err = run_cli(
        capsys,
        "--token-file",
        str(op),
        "--observer-token-file",
        str(tmp_path / "missing"),
        "--log",
        str(tmp_path / "r.mcap"),
    )
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[0] == (
        f"tiltx-mission run: warning: operator token file {op} can be read by {who} (mode {mode:o}); run chmod 600 {op}"
    )
    assert "missing: no such file" in lines[1] and len(lines) == 2


def test_a_private_token_file_gets_no_warning(capsys, tmp_path):
    op = tmp_path / "op.token"
    op.write_text("s3cret-token\n")
    op.chmod(0o600)
    code, err = run_cli(capsys, "--token-file", str(op), "--observer-token-file", str(tmp_path / "missing"))
    assert code == 2 and "warning" not in err and len(err.strip().splitlines()) == 1
