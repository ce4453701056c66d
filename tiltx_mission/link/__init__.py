"""The live link between the supervisor and dashboards (WebSocket, JSON link messages).

* :class:`LinkServer` — embedded in the supervisor: publishes state/events/safety decisions,
  hands operator commands to the supervisor. Loopback by default; other addresses need a token.
* :class:`LinkClient` — the ground station's connection (reconnects with backoff).
* :class:`LocalSource` — an in-process subscriber for ``run --tui`` (``LinkServer.local_source()``).

Messages are :data:`tiltx_mission.messages.LinkMessage`; rules of access: :mod:`.auth`; flow
control: :mod:`.source`; text a client chose, made safe to print: :mod:`.untrusted`. The threat
model (who can connect, each refusal, each bound): ``docs/link_threat_model.md``.
"""

from tiltx_mission.link.auth import (
    client_tls_context,
    is_loopback,
    read_token_file,
    server_tls_context,
    write_token_file,
)
from tiltx_mission.link.client import DEFAULT_URL, LinkClient
from tiltx_mission.link.server import DEFAULT_HOST, DEFAULT_PORT, ClientInfo, LinkServer, parse_link_message
from tiltx_mission.link.source import DashboardSource, LinkStatus, LinkUnavailable, LocalSource, Role, merge_state

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEFAULT_URL",
    "ClientInfo",
    "DashboardSource",
    "LinkClient",
    "LinkServer",
    "LinkStatus",
    "LinkUnavailable",
    "LocalSource",
    "Role",
    "client_tls_context",
    "is_loopback",
    "merge_state",
    "parse_link_message",
    "read_token_file",
    "server_tls_context",
    "write_token_file",
]
