"""`tiltx-mission monitor [URL]`: the ground-station dashboard, connected to a supervisor's link."""

from __future__ import annotations

import argparse
import asyncio
import getpass
import socket
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tiltx_mission.link.source import DashboardSource

DEFAULT_PORT = 8765  # the same as tiltx_mission.link.DEFAULT_PORT (checked by a test); no import for a fast --help


def run(args: argparse.Namespace) -> int:
    from tiltx_mission.dashboard import DashboardApp
    from tiltx_mission.dashboard.app import RENDER_INTERVAL_S, TICK_S
    from tiltx_mission.errors import UserError
    from tiltx_mission.link import DEFAULT_URL, LinkClient, client_tls_context
    from tiltx_mission.profile import load_profile

    url = args.url or DEFAULT_URL
    if "://" not in url:
        url = f"ws://{url}" if ":" in url else f"ws://{url}:{DEFAULT_PORT}"
    if args.stale_after_s <= 0:
        raise UserError(f"--stale-after-s must be positive (got {args.stale_after_s})")
    tls = client_tls_context(args.ca_file) if url.startswith("wss://") else None
    if args.ca_file and tls is None:
        raise UserError("--ca-file needs a wss:// URL")
    web_address = _address(args.web, "--web") if args.web is not None else None
    fox_address = _address(args.foxglove, "--foxglove") if args.foxglove is not None else None
    if args.observer_token_file and web_address is None and fox_address is None:
        raise UserError("--observer-token-file is for --web and --foxglove (the secrets their viewers present)")
    profile = load_profile(args.profile)
    if web_address is not None:
        if fox_address is not None:
            raise UserError("--web and --foxglove: run them as two monitors (each browser tab runs its own dashboard)")
        from tiltx_mission.dashboard.web import serve_web

        return serve_web(
            url,
            web_address,
            token_file=args.token_file,
            observer_token_file=args.observer_token_file,
            ca_file=args.ca_file,
            profile_file=args.profile,
            stale_after_s=args.stale_after_s,
        )
    client = LinkClient(url, token_file=args.token_file, ssl_context=tls)
    source: DashboardSource = client
    if args.read_only:
        from tiltx_mission.dashboard.sources import ReadOnlySource

        source = ReadOnlySource(source)
    operator = args.operator or f"{getpass.getuser()}@{socket.gethostname()}"
    server = None
    if fox_address is not None:
        from tiltx_mission.dashboard.sources import TeeSource
        from tiltx_mission.foxglove_live import FoxgloveLiveServer, LiveFeed

        server = FoxgloveLiveServer(
            *fox_address, token_file=args.token_file, observer_token_file=args.observer_token_file
        )
        source = TeeSource(source, LiveFeed(server, profile).link_item)
    app = DashboardApp(
        source,
        profile=profile,
        url=url,
        operator=operator,
        stale_after_s=args.stale_after_s,
        render_interval_s=RENDER_INTERVAL_S,
        tick_s=TICK_S,
    )
    life = Lifeline(app)
    asyncio.run(_with_foxglove(app, server, life) if server is not None else life.run())
    return 0 if life.gone is None else 1


class Lifeline:
    """Ends the dashboard when nobody can see it any more: its terminal hung up (SIGHUP, or the
    terminal's device answers EIO), or the process that started it is gone (``run --tui``'s
    supervisor killed: this process is re-parented). Without it a ``monitor`` whose terminal or
    parent went on running, reconnecting to a link for nobody. SIGTERM ends it too. ``gone``
    says why it ended (None: the operator quit)."""

    POLL_S = 0.5
    EXIT_GRACE_S = 3.0
    """after asking the app to exit: how long it may take (its terminal may be gone: it cannot
    restore it) before the process ends at once"""

    def __init__(self, app: Any, *, fd: int | None = None) -> None:
        import os
        import sys

        self.app = app
        self.parent = os.getppid()
        self.fd = sys.__stdout__.fileno() if fd is None and sys.__stdout__ is not None else fd
        self.gone: str | None = None
        self.tty = self.fd is not None and os.isatty(self.fd)  # (a gone terminal is no tty any more)

    def check(self) -> str | None:
        """Why the dashboard should end now, or None."""
        import os
        import termios

        if os.getppid() != self.parent:
            return f"its parent process {self.parent} is gone"
        if self.tty and self.fd is not None:
            try:
                termios.tcgetattr(self.fd)
            except (termios.error, OSError):
                return "its terminal is gone (EIO)"
        return None

    def end(self, why: str) -> None:
        import os

        if self.gone is not None:
            return
        self.gone = why
        loop = asyncio.get_running_loop()
        loop.call_later(self.EXIT_GRACE_S, os._exit, 1)  # the app could not exit on a dead terminal
        self.app.exit()

    async def watch(self) -> None:
        import signal

        loop = asyncio.get_running_loop()
        for sig, why in ((signal.SIGHUP, "its terminal hung up (SIGHUP)"), (signal.SIGTERM, "SIGTERM")):
            loop.add_signal_handler(sig, self.end, why)
        while self.gone is None:
            reason = self.check()
            if reason is not None:
                self.end(reason)
                return
            await asyncio.sleep(self.POLL_S)

    async def run(self) -> None:
        """The app, watched."""
        watcher = asyncio.create_task(self.watch())
        try:
            await self.app.run_async()
        except OSError:  # the terminal went while the app wrote to it
            if self.gone is None:
                raise
        finally:
            watcher.cancel()


async def _with_foxglove(app: Any, server: Any, life: Lifeline) -> None:
    """The dashboard with the live Foxglove server in its event loop (``monitor --foxglove``)."""
    from tiltx_mission.errors import UserError

    try:
        await server.start()
    except OSError as exc:
        raise UserError(
            f"--foxglove {server.host}:{server.requested_port}: cannot listen there ({exc.strerror or exc})"
        ) from None
    try:
        await life.run()
    finally:
        await server.stop()


def _address(text: str, option: str) -> tuple[str, int]:
    from tiltx_mission.errors import UserError
    from tiltx_mission.foxglove_live.server import parse_address

    try:
        return parse_address(text)
    except ValueError as exc:
        raise UserError(f"{option} {exc}") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor",
        help="ground-station dashboard for a running mission (connects to the supervisor's link)",
        description=(
            "Show a running mission live: vehicle, arm (with side and top view), servos, mission steps, "
            "events and safety decisions; pause, resume, confirm and abort with the keys in the footer. "
            "Closing the dashboard never stops the mission. The link reconnects by itself."
        ),
        epilog=(
            f"URL defaults to ws://127.0.0.1:{DEFAULT_PORT}; HOST or HOST:PORT are accepted too. A supervisor "
            "listening on anything but loopback needs a token: pass the same secret file with --token-file "
            "(the operator token commands, the observer token only watches)."
        ),
    )
    p.add_argument("url", nargs="?", metavar="URL", help=f"link address (default ws://127.0.0.1:{DEFAULT_PORT})")
    p.add_argument("--token-file", metavar="FILE", help="file holding the link token (first line)")
    p.add_argument(
        "--ca-file", metavar="FILE", help="for wss://: the certificate (PEM) to trust, e.g. the supervisor's own"
    )
    p.add_argument("--profile", metavar="FILE", help="hardware profile for the arm drawing (default: the shipped one)")
    p.add_argument("--operator", metavar="NAME", help="name sent with commands (default: user@host)")
    p.add_argument(
        "--read-only",
        action="store_true",
        help="watch only: the command keys are disabled and any command is refused here, whatever the token",
    )
    p.add_argument(
        "--web",
        metavar="[HOST:]PORT",
        help="serve the dashboard to web browsers on PORT instead (default host 127.0.0.1; others need "
        "--token-file): a read-only observer view for anyone, the operator's with ?token=OPERATOR_TOKEN",
    )
    p.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="also serve the run live to the Foxglove app on PORT (the flight log's Foxglove channels, "
        "made here from the link: nothing more runs on the Pi); docs/foxglove_live.md",
    )
    p.add_argument(
        "--observer-token-file",
        metavar="FILE",
        help="with --web/--foxglove: the link's observer secret (the web observer view connects with it; "
        "Foxglove viewers may present it)",
    )
    p.add_argument(
        "--stale-after-s",
        type=float,
        default=2.0,
        metavar="S",
        help="grey a panel whose data is older than this (default 2 s)",
    )
    p.set_defaults(func=run)
