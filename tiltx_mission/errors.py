"""Error types shared by every layer.

`UserError` is what bad input produces (a mission file, a profile, a command-line option, a
packet from outside): the CLI prints its message on one line and exits non-zero, without a
traceback (unless ``--debug``). Everything else is a bug or a hardware fault and is reported as
such.
"""

from __future__ import annotations


class TiltxError(Exception):
    """Base class of the project's own errors."""


class UserError(TiltxError):
    """Bad input from the user. The message names the place (file:line:col, option, key) and
    the problem; ``exit_code`` is what the CLI returns."""

    exit_code: int = 2

    def __init__(self, message: str, *, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class ConfigError(UserError):
    """A configuration or profile file is invalid. ``problems`` holds one line per problem."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems = problems or [message]
        super().__init__(message if problems is None else "\n".join(self.problems))


class LimitError(UserError):
    """A configuration or target is outside the hardware profile's limits. The message says
    which limit and by how much."""


class HardwareError(TiltxError):
    """A fault reported by, or observed on, real or emulated hardware."""
