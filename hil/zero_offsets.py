#!/usr/bin/env python3
"""Record the axis zeros of the real arm into a copy of the hardware profile (hil/README.md, step 4).

With the arm held in its zero pose — tendons taut with the section straight, tilt at its lower end
stop (arm pointing down), telescope fully retracted at its end stop — this reads each servo's
Present Position and writes it as ``servos.<role>.zero_offset_ticks`` ("Present Position at the
axis zero", see tiltx_mission/profile.py) into a copy of the profile; comments and layout of the
profile are kept. Nothing is written to the servos; torque is left as it is.

    hil/zero_offsets.py --port /dev/ttyUSB0 --out my_arm.yaml              # all five axes
    hil/zero_offsets.py --port /dev/ttyUSB0 --profile my_arm.yaml --out my_arm.yaml --axes tendon1,tendon2,tendon3

Re-zero after every power cycle of the servos: in extended-position mode an XL330 folds Present
Position back to within one turn when it powers up (or reboots), so the multi-turn zero of a
tendon spool or of the leadscrew is lost with the power.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import sys
from pathlib import Path

from ruamel.yaml import YAML

from tiltx_mission.errors import UserError
from tiltx_mission.profile import SERVO_ROLES, default_profile_path, load_profile

DEFAULT_PROFILE = default_profile_path()


def _axes(text: str) -> list[str]:
    axes = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in axes if a not in SERVO_ROLES]
    if bad or not axes:
        raise argparse.ArgumentTypeError(f"--axes {text!r}: choose from {', '.join(SERVO_ROLES)}")
    return axes


async def read_positions(port: str, profile_path: Path, axes: list[str], baud: int | None) -> dict[str, int]:
    """Present Position (signed ticks) of each axis, read over the bus."""
    from tiltx_mission.servo.bus import BusError
    from tiltx_mission.servo.dynamixel import DynamixelBus

    profile = load_profile(str(profile_path))
    bus = DynamixelBus(port, profile.servos, baud or profile.servos.baud)
    try:
        await bus.open()
    except BusError as exc:
        raise UserError(f"--port {port}: {exc}") from None
    try:
        out = {}
        for role in axes:
            ax = profile.servos.axis(role)
            try:
                out[role] = int(await bus.read_item(ax.id, "present_position"))
            except BusError as exc:
                raise UserError(
                    f"servo {ax.id} ({role}) does not answer: {exc} (run `tiltx-mission servo scan`)"
                ) from None
        return out
    finally:
        await bus.close()


def write_offsets(profile_path: Path, out_path: Path, offsets: dict[str, int]) -> str:
    """Copy ``profile_path`` to ``out_path`` with the new zero offsets; returns the text written.
    The result is loaded back as a profile before it is written."""
    yaml = YAML()
    yaml.width = 120
    yaml.preserve_quotes = True
    doc = yaml.load(profile_path.read_text())
    for role, ticks in offsets.items():
        doc["servos"][role]["zero_offset_ticks"] = int(ticks)
    buf = io.StringIO()
    yaml.dump(doc, buf)
    text = buf.getvalue()
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_text(text)
    try:
        load_profile(str(tmp))  # refuse to leave a profile that does not load
        tmp.replace(out_path)
    finally:
        tmp.unlink(missing_ok=True)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--port", required=True, help="serial port of the U2D2 (e.g. /dev/ttyUSB0), or an emulator's link")
    p.add_argument("--profile", type=Path, default=DEFAULT_PROFILE, help="profile to start from (default: shipped)")
    p.add_argument("--out", type=Path, required=True, help="profile copy to write (may be the same as --profile)")
    p.add_argument("--axes", type=_axes, default=list(SERVO_ROLES), help="comma-separated roles (default: all five)")
    p.add_argument("--baud", type=int, default=None, help="baud to talk at (default: the profile's)")
    args = p.parse_args(argv)
    try:
        if args.out.resolve() == DEFAULT_PROFILE.resolve():
            raise UserError("--out: do not overwrite the shipped profile; write a copy (e.g. --out my_arm.yaml)")
        positions = asyncio.run(read_positions(args.port, args.profile, args.axes, args.baud))
        write_offsets(args.profile, args.out, positions)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for role, ticks in positions.items():
        print(f"{role:<9} zero_offset_ticks: {ticks}")
    print(f"wrote {args.out} (use it with --profile {args.out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
