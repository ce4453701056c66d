"""Who may connect and command: tokens, roles, bind address, browsers."""

from __future__ import annotations

import os

import pytest
from link_helpers import FakeSupervisor, next_of, vehicle, wait_for
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from tiltx_mission.errors import UserError
from tiltx_mission.link import LinkClient, LinkServer, LinkStatus, is_loopback, read_token_file, write_token_file
from tiltx_mission.messages import CommandKind, HelloMsg, OperatorCommand, StateMsg


@pytest.fixture
def tokens(tmp_path):
    op = tmp_path / "operator.token"
    ob = tmp_path / "observer.token"
    return op, write_token_file(op), ob, write_token_file(ob)


@pytest.fixture
async def secured(tokens):
    op_file, op_tok, ob_file, ob_tok = tokens
    sup = FakeSupervisor()
    server = LinkServer(
        token_file=op_file, observer_token_file=ob_file, on_command=sup.on_command, on_event=sup.on_event
    )
    await server.start()
    server.publish(vehicle(1.0))
    yield sup, server, op_tok, ob_tok
    await server.stop()


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer not-the-token"}, {"Authorization": "Basic eDp5"}])
async def test_missing_or_wrong_token_gets_401_and_no_message(secured, headers):
    sup, server, _, _ = secured
    with pytest.raises(InvalidStatus) as err:
        async with connect(server.url, additional_headers=headers, proxy=None):
            pytest.fail("connection must be refused")
    assert err.value.response.status_code == 401
    assert b"state" not in (err.value.response.body or b"")
    refused = [e for e in sup.events if e.kind == "auth_refused"]
    assert len(refused) == 1 and refused[0].level == "warning" and refused[0].data["peer"].startswith("127.0.0.1:")
    assert server.clients == []


async def test_client_with_wrong_token_reports_refusal_and_cannot_command(secured):
    sup, server, _, _ = secured
    client = LinkClient(server.url, token="wrong", reconnect=False)
    try:
        status = await next_of(aiter(client), LinkStatus)
        assert not status.connected and "401" in status.reason and "token" in status.reason
        with pytest.raises(Exception, match="not connected"):
            await client.send_command(OperatorCommand(command=CommandKind.abort))
    finally:
        await client.close()
    assert sup.commands == []


async def test_operator_token_commands_and_observer_token_only_watches(secured):
    sup, server, op_tok, ob_tok = secured
    async with LinkClient(server.url, token=op_tok) as op, LinkClient(server.url, token=ob_tok) as ob:
        assert (await next_of(aiter(op), HelloMsg)).role == "operator"
        ob_it = aiter(ob)
        assert (await next_of(ob_it, HelloMsg)).role == "observer"
        state = await next_of(ob_it, StateMsg)
        assert state.vehicle is not None  # observers see the state
        reply = await ob.send_command(OperatorCommand(command=CommandKind.abort))
        assert not reply.accepted and "observer" in reply.reason
        assert sup.commands == []
        assert "command_refused" in sup.kinds()
        reply = await op.send_command(OperatorCommand(command=CommandKind.abort))
        assert reply.accepted and len(sup.commands) == 1


async def test_token_from_file_on_the_client(secured, tokens):
    _sup, server, _, _ = secured
    async with LinkClient(server.url, token_file=tokens[0]) as client:
        assert (await next_of(aiter(client), HelloMsg)).role == "operator"


async def test_loopback_without_token_files_makes_everyone_operator():
    async with LinkServer() as server, LinkClient(server.url) as client:
        assert (await next_of(aiter(client), HelloMsg)).role == "operator"


async def test_loopback_with_token_file_still_requires_the_token(tokens):
    async with LinkServer(token_file=tokens[0]) as server:
        with pytest.raises(InvalidStatus) as err:
            async with connect(server.url, proxy=None):
                pass
        assert err.value.response.status_code == 401


async def test_browser_origin_is_refused():
    sup = FakeSupervisor()
    async with LinkServer(on_event=sup.on_event) as server:
        with pytest.raises(InvalidStatus) as err:
            async with connect(server.url, origin="http://evil.example", proxy=None):
                pass
        assert err.value.response.status_code == 403
        assert "auth_refused" in sup.kinds()


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.10", "example.org", ""])
def test_non_loopback_bind_without_token_is_refused(host):
    with pytest.raises(UserError, match="without a token"):
        LinkServer(host=host)


async def test_non_loopback_bind_with_token_serves_with_auth(tokens):
    op_file, op_tok, _, _ = tokens
    async with LinkServer(host="0.0.0.0", token_file=op_file) as server:
        url = f"ws://127.0.0.1:{server.port}"
        with pytest.raises(InvalidStatus):
            async with connect(url, proxy=None):
                pass
        async with LinkClient(url, token=op_tok) as client:
            assert (await next_of(aiter(client), HelloMsg)).role == "operator"


def test_loopback_detection():
    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("::1") and is_loopback("localhost")
    assert not any(is_loopback(h) for h in ("0.0.0.0", "::", "10.0.0.2", "", "myhost"))


def test_token_file_errors_name_the_file(tmp_path):
    with pytest.raises(UserError, match=r"nothere.*no such file"):
        read_token_file(tmp_path / "nothere")
    empty = tmp_path / "empty"
    empty.write_text("\n  \n")
    with pytest.raises(UserError, match=r"empty.*is empty"):
        LinkServer(token_file=empty)
    same = tmp_path / "same"
    same.write_text("s3cret\n")
    with pytest.raises(UserError, match="same secret"):
        LinkServer(token_file=same, observer_token_file=same)


def test_written_token_files_are_private(tmp_path):
    tok = write_token_file(tmp_path / "t")
    assert len(tok) >= 32 and read_token_file(tmp_path / "t") == tok
    assert os.stat(tmp_path / "t").st_mode & 0o077 == 0


async def test_refused_attempt_does_not_disturb_a_connected_operator(secured):
    sup, server, op_tok, _ = secured
    async with LinkClient(server.url, token=op_tok) as op:
        it = aiter(op)
        await next_of(it, HelloMsg)
        for _ in range(3):
            with pytest.raises(InvalidStatus):
                async with connect(server.url, proxy=None):
                    pass
        await wait_for(lambda: sup.kinds().count("auth_refused") == 3)
        server.publish(vehicle(2.0))
        while (await next_of(it, StateMsg)).vehicle.t_s != 2.0:
            pass
        assert (await op.send_command(OperatorCommand(command=CommandKind.pause))).accepted


@pytest.fixture(scope="module")
def tls_pair(tmp_path_factory):
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make a test certificate")
    d = tmp_path_factory.mktemp("tls")
    cert, key = d / "cert.pem", d / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(cert), "-days", "2", "-subj", "/CN=127.0.0.1",
         "-addext", "subjectAltName=IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


async def test_tls_link_with_token_and_verified_certificate(tls_pair, tokens):
    from tiltx_mission.link import client_tls_context, server_tls_context

    cert, key = tls_pair
    op_file, op_tok, _, _ = tokens
    sup = FakeSupervisor()
    async with LinkServer(
        host="0.0.0.0", token_file=op_file, on_command=sup.on_command, ssl_context=server_tls_context(cert, key)
    ) as server:
        url = f"wss://127.0.0.1:{server.port}"
        assert server.url.startswith("wss://")
        async with LinkClient(url, token=op_tok, ssl_context=client_tls_context(cert)) as client:
            assert (await next_of(aiter(client), HelloMsg)).role == "operator"
            assert (await client.send_command(OperatorCommand(command=CommandKind.pause))).accepted
        # a client that does not trust the certificate gets nothing
        untrusting = LinkClient(url, token=op_tok, ssl_context=client_tls_context(None), reconnect=False)
        status = await next_of(aiter(untrusting), LinkStatus)
        await untrusting.close()
        assert not status.connected and "TLS" in status.reason
        # nor does a plain ws:// client
        plain = LinkClient(f"ws://127.0.0.1:{server.port}", token=op_tok, reconnect=False, open_timeout_s=2)
        status = await next_of(aiter(plain), LinkStatus)
        await plain.close()
        assert not status.connected
    assert len(sup.commands) == 1


def test_tls_file_errors_are_user_errors(tmp_path):
    from tiltx_mission.link import client_tls_context, server_tls_context

    with pytest.raises(UserError, match="no such file"):
        server_tls_context(tmp_path / "c.pem", tmp_path / "k.pem")
    (tmp_path / "junk.pem").write_text("not a certificate\n")
    with pytest.raises(UserError, match="cannot load"):
        server_tls_context(tmp_path / "junk.pem", tmp_path / "junk.pem")
    with pytest.raises(UserError, match="no such file"):
        client_tls_context(tmp_path / "nope.pem")
    with pytest.raises(UserError, match="wss://"):
        LinkClient("ws://127.0.0.1:1", ssl_context=client_tls_context(None))


async def test_a_flood_of_refused_attempts_is_reported_without_flooding_the_log(tokens):
    from tiltx_mission.link import server as server_mod

    now = [1000.0]
    sup = FakeSupervisor()
    async with LinkServer(token_file=tokens[0], on_event=sup.on_event, rate_clock=lambda: now[0]) as server:
        for _ in range(50):
            with pytest.raises(InvalidStatus):
                async with connect(server.url, proxy=None):
                    pass
        refused = [e for e in sup.events if e.kind == "auth_refused"]
        assert len(refused) == server_mod.AUTH_EVENT_BURST
        now[0] += server_mod.AUTH_EVENT_PERIOD_S  # later, the next one carries the count
        with pytest.raises(InvalidStatus):
            async with connect(server.url, proxy=None):
                pass
        last = [e for e in sup.events if e.kind == "auth_refused"][-1]
        assert last.data["suppressed"] == 50 - server_mod.AUTH_EVENT_BURST
        assert "30 more refused attempts" in last.message
