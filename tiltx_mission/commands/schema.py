"""`tiltx-mission schema`: JSON schemas of the project's files and messages, for editors and tools."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def _models() -> dict[str, Any]:
    from tiltx_mission import messages
    from tiltx_mission.profile import HardwareProfile

    models: dict[str, Any] = {"profile": HardwareProfile}
    try:
        from tiltx_mission.mission.schema import Mission
    except ImportError:  # pragma: no cover - the mission package is optional during bring-up
        pass
    else:
        models["mission"] = Mission
    for name in (
        "VehicleState",
        "ManipulatorState",
        "MissionProgress",
        "Event",
        "SafetyDecision",
        "OperatorCommand",
        "PilotGuidance",
    ):
        models[name] = getattr(messages, name)
    return models


def run(args: argparse.Namespace) -> int:
    from tiltx_mission.errors import UserError

    models = _models()
    if args.which not in models:
        raise UserError(f"unknown schema {args.which!r}; choose one of: {', '.join(models)}")
    text = json.dumps(models[args.which].model_json_schema(), indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "schema",
        help="print the JSON schema of mission files, hardware profiles or messages",
        description="Print the JSON schema of a file format or message (mission, profile, VehicleState, ...), "
        "for editor validation (e.g. yaml-language-server) and other tools.",
    )
    p.add_argument("which", nargs="?", default="mission", help="mission (default), profile, or a message name")
    p.add_argument("--out", metavar="FILE", help="write to FILE instead of standard output")
    p.set_defaults(func=run)
