"""Text that a link client chose, made safe to print.

Everything a client can write — a field name or a type tag in a message it sends (they come back
in the problem text of a refusal), the ``operator`` name of a command, an ``Origin`` header, the
reason its HTTP request was malformed — goes through :func:`printable` once, where it enters the
link (:mod:`tiltx_mission.link.server`), before it is put into an event, a log line, a reply or the
command handed to the supervisor. From there on it is plain text: the supervisor's console, the
flight log (``log info``, ``log report``) and the dashboards show it as it is. websockets' own log
lines (which quote a request's headers and frames at debug level, ``--debug``) go through it too
(:func:`escaping_logger`).
"""

from __future__ import annotations

import logging
from typing import Any

OPERATOR_NAME_CHARS = 64
"""Longest operator name kept from a client's command (the rest is cut, with ``…``)."""
HEADER_VALUE_CHARS = 80
"""Longest header value or handshake error quoted in an event."""
PROBLEM_CHARS = 200
"""Longest description of what is wrong with a client's message."""
LOG_LINE_CHARS = 2000
"""Longest line of websockets' own log (at debug level it quotes headers and frames)."""


_SHORT_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def printable(text: str, max_chars: int) -> str:
    """``text`` with every character that is not printable written as an escape, cut to
    ``max_chars`` characters (then ending in ``…``).

    Not printable (:meth:`str.isprintable`): the C0 controls (ESC, CR, LF, TAB, ...), DEL, the C1
    controls (U+0080–U+009F, e.g. U+009B, a terminal's one-character CSI), the format characters
    (the bidirectional overrides and isolates U+202A–U+202E and U+2066–U+2069, zero-width
    characters, U+FEFF), the line and paragraph separators U+2028/U+2029, spaces other than
    U+0020, lone surrogates, private-use and unassigned code points. They become ``\\n``,
    ``\\r``, ``\\t``, ``\\xNN``, ``\\uNNNN`` or ``\\UNNNNNNNN``; a backslash becomes
    ``\\\\``, so an escape in the output always stands for a character of the input. The result
    is one line that cannot move the cursor, clear a screen, change colours or reorder what
    follows it, and it encodes to UTF-8 (no lone surrogate is left).
    """
    out: list[str] = []
    length = 0
    for ch in text:
        if ch == "\\":
            piece = "\\\\"
        elif ch in _SHORT_ESCAPES:
            piece = _SHORT_ESCAPES[ch]
        elif ch.isprintable():
            piece = ch
        else:
            code = ord(ch)
            piece = f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"
        if length + len(piece) > max_chars:
            out.append("…")
            break
        out.append(piece)
        length += len(piece)
    return "".join(out)


class _EscapingLogger(logging.LoggerAdapter):
    """Each line :func:`printable` (as websockets' own log lines may quote a client's request,
    e.g. its headers at debug level), and the value of an ``Authorization`` header not shown."""

    def log(self, level: int, msg: object, *args: Any, **kwargs: Any) -> None:
        if self.isEnabledFor(level):
            text = str(msg) % args if args else str(msg)
            if text[:16].lower() == "< authorization:":  # the request's headers, at debug level
                text = text[:16] + " [not shown]"
            self.logger.log(level, "%s", printable(text, LOG_LINE_CHARS), **kwargs)


def escaping_logger(logger: logging.Logger) -> logging.LoggerAdapter:
    """``logger``, with every line it is given made :func:`printable` (for a library's logger
    that may quote what a client sent: the link hands it to websockets)."""
    return _EscapingLogger(logger, {})
