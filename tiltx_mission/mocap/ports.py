"""Binding the motion capture's UDP ports, with a clear error when one is taken.

Two NatNet stand-ins (or a stand-in and another program) on one machine want the same ports:
NatNet's command port 1510 and data port 1511 are the defaults of Motive, of the mocap config
(:class:`~tiltx_mission.mocap.config.MocapConfig`) and of ``tiltx-mission mocap standin``. A
socket bound without ``SO_REUSEADDR`` (the stand-in's, and every socket here but one) owns its
port on Linux: a second bind fails with ``EADDRINUSE``, and :func:`bind_udp` turns that into a
:class:`~tiltx_mission.errors.UserError` naming the port, what wanted it, who holds it (from
``/proc``: the process, or the user when it is another user's) and what to do, before anything
starts. The one shared socket is a multicast NatNet client's data port: several clients on one
machine legitimately join Motive's group on the same port with ``SO_REUSEADDR`` (Motive's SDK
samples do the same) and each gets every frame; a program holding that port *without* sharing it
still refuses the bind, and the error says so.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

from tiltx_mission.errors import UserError


def udp_port_holders(port: int, proc: Path = Path("/proc")) -> list[str]:
    """Who has UDP ``port`` bound on this machine, as far as ``/proc`` tells (Linux), one line
    each: ``pid 4242 (tiltx-mission mocap standin ...)``, or ``a process of user 1001`` when its
    file descriptors cannot be read. Empty when nothing is found or ``/proc`` is not there."""
    inodes: dict[str, int] = {}
    for table in ("udp", "udp6"):
        try:
            lines = (proc / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 10 or ":" not in f[1]:
                continue
            try:
                local_port = int(f[1].rsplit(":", 1)[1], 16)
                uid = int(f[7])
            except ValueError:
                continue
            if local_port == port and f[9] != "0":
                inodes[f[9]] = uid
    if not inodes:
        return []
    found: dict[str, str] = {}
    wanted = {f"socket:[{i}]": i for i in inodes}
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit():
            continue
        try:
            fds = list((pid_dir / "fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                inode = wanted.get(os.readlink(fd))
            except OSError:
                continue
            if inode is not None and inode not in found:
                found[inode] = f"pid {pid_dir.name} ({_command_line(pid_dir)})"
    return [found.get(i, f"a process of user {uid}") for i, uid in inodes.items()]


def _command_line(pid_dir: Path) -> str:
    try:
        raw = (pid_dir / "cmdline").read_bytes()
    except OSError:
        return "?"
    words = [w.decode(errors="replace") for w in raw.split(b"\0") if w]
    text = " ".join(Path(words[0]).name if i == 0 else w for i, w in enumerate(words)) if words else "?"
    text = " ".join(text.split())  # one line (a `python -c` script has newlines)
    return text if len(text) <= 120 else text[:117] + "..."


def bind_udp(sock: socket.socket, host: str, port: int, *, what: str, advice: str, shared: bool = False) -> None:
    """``sock.bind((host, port))``; on failure close ``sock`` and raise :class:`UserError`:
    ``what`` names the port's role (``"the stand-in's NatNet command port"``), ``advice`` says
    what to change (an option, a config key). ``shared``: bind with ``SO_REUSEADDR`` (a multicast
    receiver sharing its port with the group's other receivers); the bind then fails only when
    the holder does not share the port, which the error says. Port 0 (any free port) is never
    taken."""
    if shared:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        where = f"UDP {host or '0.0.0.0'}:{port}"
        if exc.errno == errno.EADDRINUSE:
            holders = udp_port_holders(port)
            held = f"held by {', '.join(holders)}" if holders else "held by another program"
            if shared:
                held += (
                    ", which does not share it: a multicast NatNet receiver shares its data port only with programs "
                    "that allow it (SO_REUSEADDR), as NatNet clients do"
                )
            raise UserError(f"{what}: {where} is already in use ({held}); {advice}") from None
        if exc.errno == errno.EADDRNOTAVAIL:
            raise UserError(f"{what}: {host} is not an address of this machine ({where}); {advice}") from None
        if exc.errno == errno.EACCES:
            raise UserError(f"{what}: {where}: permission denied (ports below 1024 need root); {advice}") from None
        raise UserError(f"{what}: cannot bind {where}: {exc.strerror or exc}; {advice}") from None
