"""Live Foxglove: the flight log's Foxglove channels served over the Foxglove WebSocket protocol
while the run goes on (``run --foxglove``, ``monitor --foxglove``; docs/foxglove_live.md).

* :class:`FoxgloveLiveServer` — a small server of the protocol on ``websockets``, with the link's
  access rules (loopback by default, a token elsewhere) and a bounded outbox per client.
* :class:`LiveFeed` — the channels (the 3-D scene, the Log panel's records, the plots' states,
  events and decisions), from the supervisor's records or from the link's messages.
"""

from tiltx_mission.foxglove_live.feed import LiveFeed
from tiltx_mission.foxglove_live.server import DEFAULT_PORT, FoxgloveLiveServer, parse_address

__all__ = ["DEFAULT_PORT", "FoxgloveLiveServer", "LiveFeed", "parse_address"]
