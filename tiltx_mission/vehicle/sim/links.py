"""MAVLink over UDP for the simulated vehicle, without pymavlink's global dialect state.

URLs (MAVSDK style, pymavlink's ``udpout:host:port`` also accepted):

* ``udpout://HOST:PORT`` — send to HOST:PORT from an ephemeral local port and answer whoever
  talks back to it (what PX4 SITL does towards MAVSDK on 14540 and QGC on 14550);
* ``udpin://HOST:PORT`` — listen on HOST:PORT and send to the last peer heard from.
"""

from __future__ import annotations

import contextlib
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from tiltx_mission.errors import UserError


@dataclass(frozen=True)
class LinkUrl:
    kind: str  # "udpout" | "udpin"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}://{self.host}:{self.port}"


def parse_link_url(url: str) -> LinkUrl:
    text = url.strip()
    for prefix in ("udpout://", "udpin://", "udpout:", "udpin:"):
        if text.startswith(prefix):
            kind = prefix.rstrip(":/")
            rest = text[len(prefix) :]
            break
    else:
        raise UserError(f"MAVLink URL {url!r}: expected udpout://HOST:PORT or udpin://HOST:PORT")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise UserError(f"MAVLink URL {url!r}: expected HOST:PORT after {kind}://")
    try:
        port = int(port_s)
    except ValueError:
        raise UserError(f"MAVLink URL {url!r}: port {port_s!r} is not a number") from None
    if not 0 < port < 65536:
        raise UserError(f"MAVLink URL {url!r}: port {port} is outside 1..65535")
    return LinkUrl(kind, host, port)


class _SockFile:
    """What pymavlink's encoder writes to: one datagram per message."""

    def __init__(self, link: UdpLink) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link.write_raw(buf)


@dataclass
class UdpLink:
    url: LinkUrl
    system_id: int
    component_id: int = 1
    sock: socket.socket = field(init=False)
    peer: tuple[str, int] | None = field(init=False, default=None)
    mav: mavlink2.MAVLink = field(init=False)
    rx: mavlink2.MAVLink = field(init=False)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.url.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((self.url.host, self.url.port))
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peer = (socket.gethostbyname(self.url.host), self.url.port)
        except OSError as exc:
            self.sock.close()
            raise UserError(f"MAVLink URL {self.url}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(_SockFile(self), srcSystem=self.system_id, srcComponent=self.component_id)
        self.rx = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self.rx.robust_parsing = True

    def fileno(self) -> int:
        return self.sock.fileno()

    def write_raw(self, buf: bytes) -> None:
        if self.peer is None:
            return
        # Nobody listening (ICMP port unreachable) or a full buffer: lost, like on a radio.
        with contextlib.suppress(OSError):
            self.sock.sendto(buf, self.peer)

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.mav.send(msg)

    def receive(self) -> list[mavlink2.MAVLink_message]:
        out: list[mavlink2.MAVLink_message] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out  # e.g. ECONNREFUSED reported for an earlier send
            if self.url.kind == "udpin" or self.peer is None:
                self.peer = addr
            msgs = self.rx.parse_buffer(data)
            if msgs:
                out.extend(m for m in msgs if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()
