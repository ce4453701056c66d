"""Who may connect to the supervisor link, and with which rights.

Rules (tested in tests/link):

* The server binds to loopback (127.0.0.1) by default. Binding to any other address (a LAN
  interface, ``0.0.0.0``, ``::``) needs an operator token file; without one the server refuses to
  start (:class:`~tiltx_mission.errors.UserError`).
* A token file holds one secret on its first non-empty line (whitespace around it is ignored).
  An empty file is an error, and so is one larger than :data:`MAX_TOKEN_FILE_BYTES` or not
  UTF-8 text (it is not a token file; only that many bytes are read). A file that others than
  its owner can read is accepted with a warning (:func:`token_file_warning`; ``run`` prints it
  with its argument checks: ``chmod 600`` the file).
* The operator and the observer secret must differ (:func:`check_distinct_tokens`; ``run``
  checks it with its other arguments, before anything starts).
* With no token file at all (only possible on loopback) every client is an operator.
  As soon as a token file is configured, every client must present a valid token: the operator
  token gives the ``operator`` role (may command), the observer token the ``observer`` role
  (state only; its commands are refused with a reply).
* The client sends the token in the opening handshake, as ``Authorization: Bearer <token>``.
  A missing or wrong token is answered with HTTP 401 and the connection closes before any link
  message is sent; the attempt is reported (server ``on_event``) and logged.
* Requests that carry an ``Origin`` header (i.e. from a web browser) are refused, so a web page
  open on the ground station cannot drive a token-less loopback link.
* A request with two ``Authorization`` or two ``Origin`` headers is refused (HTTP 400): which one
  counts would be a guess.

Tokens are compared in constant time (:func:`hmac.compare_digest`). On plain ``ws://`` the token
crosses the network readable by anyone on it: off loopback, use TLS (``wss://``, see
:func:`server_tls_context` and :func:`client_tls_context`) on any network you do not control.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import ssl
import stat
from pathlib import Path

from tiltx_mission.errors import UserError
from tiltx_mission.link.source import Role

AUTH_HEADER = "Authorization"
BEARER = "Bearer "
MAX_TOKEN_FILE_BYTES = 4096
"""Largest token file read (a generated token has 43 characters)."""


def is_loopback(host: str) -> bool:
    """True if binding ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def read_token_file(path: str | Path, *, what: str = "token file") -> str:
    """The secret in ``path``; :class:`UserError` naming the file if it is missing or empty.
    (Whether others can read it: :func:`token_file_warning`.)"""
    p = Path(path)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_TOKEN_FILE_BYTES + 1)
    except FileNotFoundError:
        raise UserError(f"{what} {p}: no such file") from None
    except IsADirectoryError:
        raise UserError(f"{what} {p}: is a directory, expected a file holding the secret") from None
    except OSError as exc:
        raise UserError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    if len(raw) > MAX_TOKEN_FILE_BYTES:
        raise UserError(
            f"{what} {p}: larger than the {MAX_TOKEN_FILE_BYTES}-byte limit of token files; "
            "is it the right file? (it holds one secret on its first line)"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{what} {p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    token = next((line.strip() for line in text.splitlines() if line.strip()), "")
    if not token:
        raise UserError(f"{what} {p}: the file is empty; put the secret on its first line")
    return token


def token_file_warning(path: str | Path, *, what: str = "token file") -> str | None:
    """What to tell the user about a token file that users other than its owner may read (its
    group or everyone), or None. The secret is still used: the warning is for the person who
    starts the run, to be printed where they see it (``run`` does, with its argument checks)."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except OSError:
        return None  # read_token_file says what is wrong with it
    if not mode & (stat.S_IRGRP | stat.S_IROTH):
        return None
    who = "everyone" if mode & stat.S_IROTH else "its group"
    return f"{what} {p} can be read by {who} (mode {stat.S_IMODE(mode):o}); run chmod 600 {p}"


def check_distinct_tokens(
    operator_token: str | None, observer_token: str | None, where: str = "the operator and observer token files"
) -> None:
    """:class:`UserError` if the operator and the observer secret are the same (then every
    observer could command)."""
    if operator_token is not None and observer_token is not None and operator_token == observer_token:
        raise UserError(f"{where} hold the same secret; use two different secrets")


def write_token_file(path: str | Path, token: str | None = None) -> str:
    """Create ``path`` (mode 600) holding a new random token (or ``token``); return the token."""
    token = token or secrets.token_urlsafe(32)
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    os.chmod(p, 0o600)
    return token


class Authenticator:
    """Decides the role of a client from the ``Authorization`` header value (or None)."""

    def __init__(self, operator_token: str | None, observer_token: str | None) -> None:
        check_distinct_tokens(operator_token, observer_token)
        self._operator = operator_token
        self._observer = observer_token

    @property
    def open(self) -> bool:
        """No token configured: every client is an operator (loopback only)."""
        return self._operator is None and self._observer is None

    def role_for(self, authorization: str | None) -> tuple[Role | None, str]:
        """(role, reason): role None means refused, and reason says why."""
        if self.open:
            return "operator", "no token required on loopback"
        if authorization is None:
            return None, "missing token"
        if not authorization.startswith(BEARER):
            return None, "malformed Authorization header (expected 'Bearer <token>')"
        given = authorization[len(BEARER) :].strip().encode("utf-8", "surrogateescape")
        # Compare against both secrets every time so timing says nothing about which matched.
        op = self._operator is not None and hmac.compare_digest(given, self._operator.encode())
        ob = self._observer is not None and hmac.compare_digest(given, self._observer.encode())
        if op:
            return "operator", "operator token"
        if ob:
            return "observer", "observer token"
        return None, "wrong token"


def check_bind(host: str, operator_token_file: Path | None) -> None:
    """Refuse a non-loopback bind without an operator token file (clear error)."""
    if not is_loopback(host) and operator_token_file is None:
        raise UserError(
            f"refusing to listen on {host!r} without a token: only loopback (127.0.0.1) may be used "
            "without one; pass a token file (--token-file FILE; create it with "
            "`python -c 'import secrets; print(secrets.token_urlsafe(32))' > FILE; chmod 600 FILE`)"
        )


def server_tls_context(cert_file: str | Path, key_file: str | Path) -> ssl.SSLContext:
    """A TLS server context from a PEM certificate and key (``wss://``); UserError naming the file."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        ctx.load_cert_chain(str(cert_file), str(key_file))
    except FileNotFoundError as exc:
        raise UserError(f"TLS certificate/key: {exc.filename}: no such file") from None
    except ssl.SSLError as exc:
        raise UserError(
            f"TLS certificate {cert_file} / key {key_file}: cannot load them ({exc.reason or exc})"
        ) from None
    return ctx


def client_tls_context(ca_file: str | Path | None = None) -> ssl.SSLContext:
    """A TLS client context that verifies the server: against ``ca_file`` (e.g. the supervisor's
    self-signed certificate) or the system's trust store."""
    try:
        ctx = ssl.create_default_context(cafile=str(ca_file) if ca_file is not None else None)
    except FileNotFoundError:
        raise UserError(f"TLS CA file {ca_file}: no such file") from None
    except ssl.SSLError as exc:
        raise UserError(f"TLS CA file {ca_file}: cannot load it ({exc.reason or exc})") from None
    return ctx
