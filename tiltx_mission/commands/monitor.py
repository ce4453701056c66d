"""`tiltx-mission monitor [URL]`: the ground-station dashboard, connected to a supervisor's link."""

from __future__ import annotations

import argparse
import getpass
import socket

DEFAULT_PORT = 8765  # the same as tiltx_mission.link.DEFAULT_PORT (checked by a test); no import for a fast --help


def run(args: argparse.Namespace) -> int:
    from tiltx_mission.dashboard import DashboardApp
    from tiltx_mission.dashboard.app import RENDER_INTERVAL_S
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
    client = LinkClient(url, token_file=args.token_file, ssl_context=tls)
    profile = load_profile(args.profile)
    operator = args.operator or f"{getpass.getuser()}@{socket.gethostname()}"
    app = DashboardApp(
        client,
        profile=profile,
        url=url,
        operator=operator,
        stale_after_s=args.stale_after_s,
        render_interval_s=RENDER_INTERVAL_S,
    )
    app.run()
    return 0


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
        "--stale-after-s",
        type=float,
        default=2.0,
        metavar="S",
        help="grey a panel whose data is older than this (default 2 s)",
    )
    p.set_defaults(func=run)
