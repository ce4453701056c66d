"""Command-line entry point: `tiltx-mission <command> ...`.

Only parsing lives here. Each command is a module in :mod:`tiltx_mission.commands` that defines
``register(subparsers)``; it adds its parser and sets ``func`` (a callable taking the parsed
namespace and returning an exit code). Heavy imports (MAVSDK, Textual, matplotlib) happen inside
the handlers so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import traceback
from collections.abc import Sequence

from tiltx_mission import __version__
from tiltx_mission.errors import UserError

# The order commands are listed in `--help`; modules not named here follow alphabetically.
_ORDER = ["run", "validate", "monitor", "kinematics", "servo", "sim-vehicle", "log", "analyze", "schema"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tiltx-mission",
        description=(
            "Flight-test orchestration for Tilt-X. Without hardware options every command runs on "
            "the built-in simulators (PX4-like vehicle over MAVLink/UDP, Dynamixel emulator on a pty)."
        ),
        epilog="Run `tiltx-mission COMMAND --help` for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"tiltx-mission {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    import tiltx_mission.commands as commands_pkg

    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"tiltx_mission.commands.{info.name}")
        module.register(sub)
    # argparse lists choices in insertion order; reorder for a readable --help.
    actions = sub._choices_actions

    def rank(a: argparse.Action) -> tuple[int, str]:
        name = a.dest
        return (_ORDER.index(name) if name in _ORDER else len(_ORDER), name)

    actions.sort(key=rank)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    debug = bool(getattr(args, "debug", False))
    import logging

    # Library log lines stay quiet unless --debug: commands print their own progress, and events
    # that matter to the operator are in the output and the flight log.
    logging.basicConfig(
        level=logging.DEBUG if debug else logging.ERROR,
        format="%(asctime)s %(name)s %(levelname)s %(message)s" if debug else "%(name)s: %(message)s",
    )
    try:
        code = args.func(args)
    except UserError as exc:
        if debug:
            traceback.print_exc()
        print(f"tiltx-mission {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"tiltx-mission {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `tiltx-mission kinematics grid | head`
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    return int(code or 0)


if __name__ == "__main__":
    raise SystemExit(main())
