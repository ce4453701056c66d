"""Protocol 2.0 emulator of XL330-M288-T servos on a pseudo-terminal.

``Emulator(ids, baud=..., wire_model=..., latency_ms=..., time_scale=...).start()`` opens a pty and
serves it from one thread; ``.port`` is the path any Dynamixel tool can open; ``.inject(id, kind)``
injects faults while it runs; ``.stop()`` ends it. :class:`EmulatorProcess` runs one in a separate
process (the benchmark uses it so that the emulator does not share the driver's GIL). From the
shell: ``tiltx-mission servo emulate`` or ``python -m tiltx_mission.servo.emulator``.
"""

from tiltx_mission.servo.emulator.faults import Fault, parse_fault
from tiltx_mission.servo.emulator.model import VirtualServo
from tiltx_mission.servo.emulator.process import EmulatorProcess, add_arguments, run_from_args
from tiltx_mission.servo.emulator.server import Emulator

__all__ = ["Emulator", "EmulatorProcess", "Fault", "VirtualServo", "add_arguments", "parse_fault", "run_from_args"]
