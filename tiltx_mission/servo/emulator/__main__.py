"""``python -m tiltx_mission.servo.emulator [options]``: the same as ``tiltx-mission servo emulate``."""

import argparse
import sys

from tiltx_mission.errors import UserError
from tiltx_mission.servo.emulator.process import add_arguments, run_from_args


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tiltx_mission.servo.emulator")
    add_arguments(parser)
    args = parser.parse_args()
    try:
        return run_from_args(args)
    except UserError as exc:
        print(f"emulator: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
