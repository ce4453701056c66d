"""``monitor --web [HOST:]PORT``: the dashboard served to web browsers (textual-serve).

Each browser tab gets its own dashboard process (``tiltx-mission monitor`` on the same link, under
textual-serve's web driver) that it drives through a WebSocket; the page is ours
(``web/index.html``, with textual-serve's terminal script and nothing fetched from outside the
ground station).

Who may do what (the link's tokens, :mod:`tiltx_mission.link.auth`):

* The web server binds to loopback by default; any other address needs the operator token file
  (``--token-file``, the link's), as the link does.
* Anyone who opens the page gets the **read-only observer view**: its dashboard process is
  started with ``--read-only`` (:class:`~tiltx_mission.dashboard.sources.ReadOnlySource`: the
  command keys disabled, any command refused in the view itself) and connects to the link with the
  observer token when there is one (so the supervisor refuses its commands too), else with the
  operator's under ``--read-only``.
* The operator's view needs the link's operator token: ``http://HOST:PORT/?token=SECRET`` (the
  observer token gives the observer view). A valid token is swapped at once for a session cookie
  (random, HttpOnly, SameSite=Strict) and the browser is sent to ``/``, so the secret does not stay
  in the address bar; a wrong one gets HTTP 401. Without token files there is no operator view
  on the web (use ``monitor`` in a terminal).
* The dashboard's WebSocket is refused (403) to a page of another origin (a cross-site page
  cannot drive an operator's session through the cookie), and beyond ``max_sessions`` browser
  sessions at once (503).
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import shlex
import sys
from collections import OrderedDict
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import web
from textual_serve.app_service import AppService
from textual_serve.server import Server, to_int

from tiltx_mission.errors import UserError
from tiltx_mission.link.auth import BEARER, Authenticator, check_bind, read_token_file

log = logging.getLogger(__name__)

COOKIE = "tiltx_session"
MAX_SESSIONS = 6
"""Browser sessions at once (each is a dashboard process of ≈ 60 MB)."""
MAX_COOKIES = 200
WEB_DIR = Path(__file__).with_name("web")


class WebDashboard(Server):
    """The web server of ``monitor --web`` (see the module docstring)."""

    def __init__(
        self,
        link_url: str,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        token_file: str | Path | None = None,
        observer_token_file: str | Path | None = None,
        ca_file: str | Path | None = None,
        profile_file: str | Path | None = None,
        stale_after_s: float = 2.0,
        max_sessions: int = MAX_SESSIONS,
    ) -> None:
        check_bind(host, Path(token_file) if token_file is not None else None)
        op = read_token_file(token_file, what="operator token file") if token_file else None
        ob = read_token_file(observer_token_file, what="observer token file") if observer_token_file else None
        self._auth = Authenticator(op, ob)
        super().__init__(command="tiltx-mission monitor", host=host, port=port, title="tiltx-mission")
        self.link_url = link_url
        self.token_file = Path(token_file) if token_file else None
        self.observer_token_file = Path(observer_token_file) if observer_token_file else None
        self.ca_file = ca_file
        self.profile_file = profile_file
        self.stale_after_s = stale_after_s
        self.max_sessions = max_sessions
        self._cookies: OrderedDict[str, str] = OrderedDict()
        self._active = 0
        import jinja2

        self._page = jinja2.Environment(loader=jinja2.FileSystemLoader(str(WEB_DIR)), autoescape=True).get_template(
            "index.html"
        )

    # ------------------------------------------------------------------ who is who
    def role_of(self, request: web.Request) -> str:
        """The role of a browser: its session cookie's, else the observer's."""
        return self._cookies.get(request.cookies.get(COOKIE, ""), "observer")

    def session_command(self, role: str, peer: str) -> str:
        """The dashboard process of one browser session."""
        cmd = [sys.executable, "-m", "tiltx_mission", "monitor", self.link_url, "--operator", f"web-{role}@{peer}"]
        cmd += ["--stale-after-s", f"{self.stale_after_s:g}"]
        if self.profile_file is not None:
            cmd += ["--profile", str(self.profile_file)]
        if self.ca_file is not None:
            cmd += ["--ca-file", str(self.ca_file)]
        if role == "operator":
            if self.token_file is not None:
                cmd += ["--token-file", str(self.token_file)]
        else:
            token = self.observer_token_file or self.token_file
            if token is not None:
                cmd += ["--token-file", str(token)]
            cmd += ["--read-only"]
        return shlex.join(cmd)

    # ------------------------------------------------------------------ aiohttp
    def initialize_logging(self) -> None:
        logging.getLogger("aiohttp.access").setLevel(logging.WARNING)

    async def on_startup(self, app: web.Application) -> None:
        print(f"web dashboard: http://{self.host}:{self.port}/  (link {self.link_url})", flush=True)

    async def handle_index(self, request: web.Request) -> web.StreamResponse:
        token = request.query.get("token")
        if token is not None:
            if self._auth.open:
                return web.Response(
                    status=401,
                    text="this web dashboard has no token files: every view is read-only; open / without a token\n",
                )
            role, reason = self._auth.role_for(BEARER + token)
            if role is None:
                log.warning("web dashboard: refused a token from %s (%s)", request.remote, reason)
                return web.Response(status=401, text=f"unauthorized ({reason})\n")
            session = secrets.token_urlsafe(24)
            self._cookies[session] = role
            while len(self._cookies) > MAX_COOKIES:
                self._cookies.popitem(last=False)
            response = web.HTTPSeeOther("/")
            response.set_cookie(COOKIE, session, httponly=True, samesite="Strict", path="/")
            return response
        who = self.role_of(request)
        scheme = "wss" if request.secure else "ws"
        observer = who != "operator"
        html = self._page.render(
            title=f"tiltx-mission dashboard ({'observer view' if observer else 'operator'})",
            static_url="/static/",
            websocket_url=f"{scheme}://{request.host}/ws",
            font_size=to_int(request.query.get("fontsize", "14"), 14),
            banner=(
                "tiltx-mission · observer view (read-only): commands need the operator token"
                if observer
                else "tiltx-mission · OPERATOR: p pause · r resume · c confirm · a abort"
            ),
            banner_colour="#30424d" if observer else "#7a1e1e",
        )
        return web.Response(text=html, content_type="text/html")

    async def handle_websocket(self, request: web.Request) -> web.WebSocketResponse:
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            log.warning("web dashboard: refused a session from a page of %s", origin)
            raise web.HTTPForbidden(text="cross-origin sessions are not allowed\n")
        if self._active >= self.max_sessions:
            raise web.HTTPServiceUnavailable(text=f"at most {self.max_sessions} dashboard sessions at once\n")
        role = self.role_of(request)
        websocket = web.WebSocketResponse(heartbeat=15)
        width = to_int(request.query.get("width", "80"), 80)
        height = to_int(request.query.get("height", "24"), 24)
        self._active += 1
        service: AppService | None = None

        async def close() -> None:
            await websocket.close()

        try:
            await websocket.prepare(request)
            service = AppService(
                self.session_command(role, str(request.remote)),
                write_bytes=websocket.send_bytes,
                write_str=websocket.send_str,
                close=close,
                download_manager=self.download_manager,
                debug=False,
            )
            await service.start(width, height)
            await self._process_messages(websocket, service)
        except asyncio.CancelledError:
            await websocket.close()
        except Exception:
            log.exception("web dashboard session failed")
        finally:
            self._active -= 1
            if service is not None:
                await service.stop()
        return websocket


def serve_web(link_url: str, address: tuple[str, int], **kw: Any) -> int:
    """Run the web dashboard until Ctrl-C / SIGTERM."""
    try:
        server = WebDashboard(link_url, address[0], address[1], **kw)
    except OSError as exc:  # pragma: no cover - a token file that vanished
        raise UserError(f"--web: {exc}") from None
    server.serve()
    return 0
