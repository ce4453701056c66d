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
