"""`tiltx-mission monitor`: option errors are one-line user errors; the default port is the link's."""

from __future__ import annotations

import pytest

from tiltx_mission import cli
from tiltx_mission.commands import monitor
from tiltx_mission.link import DEFAULT_PORT, DEFAULT_URL

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def test_default_port_is_the_links():
    assert monitor.DEFAULT_PORT == DEFAULT_PORT == 8765
    assert DEFAULT_URL == "ws://127.0.0.1:8765"


def test_help_lists_the_options(capsys):
    try:
        cli.main(["monitor", "--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "--token-file" in out and "--stale-after-s" in out and "8765" in out


def test_bad_url_and_missing_token_file_are_user_errors(capsys, tmp_path):
    assert cli.main(["monitor", "http://127.0.0.1:8765"]) == 2
    err = capsys.readouterr().err
    assert "must start with ws://" in err and "Traceback" not in err
    assert cli.main(["monitor", "--token-file", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert cli.main(["monitor", "--stale-after-s", "0"]) == 2
    assert "--stale-after-s" in capsys.readouterr().err


def test_ca_file_needs_wss(capsys, tmp_path):
    assert cli.main(["monitor", "ws://127.0.0.1:8765", "--ca-file", str(tmp_path / "ca.pem")]) == 2
    assert "wss://" in capsys.readouterr().err
