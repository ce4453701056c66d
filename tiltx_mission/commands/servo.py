"""`tiltx-mission servo ...`: bring-up of the five XL330-M288-T on the U2D2 (or on the emulator).

    servo emulate [--link PATH] [--ids 1,2,3,4,5] [--baud B] [--no-wire-model] [--latency-ms N]
                  [--time-scale X] [--fault SPEC]         run the Protocol 2.0 emulator on a pty
    servo scan  --port PORT [--baud B] [--ids ...]        ids, models, firmware on the bus
    servo check --port PORT                               every state item, errors, the loop rate
                                                          the settings allow, the latency timer
    servo setup --port PORT [--dry-run] [--assign-id ROLE]  ids, baud, return delay, modes
    servo jog   --port PORT --axis ROLE --delta-deg X [--yes]   move one servo a little

``--port`` has no default: give the U2D2's port (``/dev/ttyUSB0``), or ``--emulate`` to run
against an emulator started in-process, or start one with ``servo emulate --link /tmp/ttyDXL``
and pass ``--port /tmp/ttyDXL``. The commands do the same on hardware and on the emulator.
Angles of ``jog`` are motor-shaft degrees.
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Callable, Coroutine
from contextlib import AsyncExitStack
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tiltx_mission.profile import HardwareProfile
    from tiltx_mission.servo.dynamixel import DynamixelBus
    from tiltx_mission.servo.emulator.server import Emulator

JOG_LIMIT_DEG = 90.0
"""Largest ``--delta-deg`` (motor shaft): 9.4 mm of tendon on a 6 mm spool, 2.6° of tilt, 2 mm of
telescope with the paper-build profile."""

FACTORY_BAUD = 57_600

UDEV_RULE = 'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVERS=="ftdi_sio", ATTR{latency_timer}="1"'

NO_PORT = (
    "no --port given. Use --port /dev/ttyUSB0 (the U2D2), or --emulate to run against the built-in "
    "XL330 emulator, or start one in another shell with `tiltx-mission servo emulate --link /tmp/ttyDXL` "
    "and pass --port /tmp/ttyDXL"
)


def _ids_arg(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ids, got {text!r}") from None
    if not ids or any(not 0 <= i <= 252 for i in ids):
        raise argparse.ArgumentTypeError(f"ids must be within 0..252, got {text!r}")
    return ids


def _run(coro_fn: Callable[[argparse.Namespace], Coroutine[Any, Any, int]]) -> Callable[[argparse.Namespace], int]:
    def handler(args: argparse.Namespace) -> int:
        return asyncio.run(coro_fn(args))

    return handler


def _profile(args: argparse.Namespace) -> HardwareProfile:
    from tiltx_mission.profile import load_profile

    return load_profile(args.profile)


def _start_emulator(args: argparse.Namespace, profile: HardwareProfile, stack: AsyncExitStack) -> Emulator:
    from tiltx_mission.servo.emulator.server import Emulator

    baud = args.baud or profile.servos.baud
    emu = Emulator(profile.servos.ids, baud=baud, wire_model=True, latency_ms=1.0)
    emu.start()
    stack.callback(emu.stop)
    print(f"(emulator: {len(profile.servos.ids)} XL330-M288-T on {emu.port} at {baud} baud)")
    return emu


async def _open_bus(
    args: argparse.Namespace,
    profile: HardwareProfile,
    stack: AsyncExitStack,
    baud: int | None = None,
    scan_timeout_ms: float | None = None,
) -> DynamixelBus:
    """The bus on ``--port`` (or an in-process emulator with ``--emulate``), opened."""
    from tiltx_mission.errors import UserError
    from tiltx_mission.servo.bus import BusError
    from tiltx_mission.servo.dynamixel import DynamixelBus

    latency: float | None = None
    if getattr(args, "emulate", False):
        emu = _start_emulator(args, profile, stack)
        port = emu.port
        latency = 1.0
    elif args.port:
        port = args.port
    else:
        raise UserError(NO_PORT)
    bus = DynamixelBus(
        port,
        profile.servos,
        baud or args.baud or profile.servos.baud,
        latency_timer_ms=latency,
        scan_timeout_ms=scan_timeout_ms,
    )
    try:
        await bus.open()
    except BusError as exc:
        raise UserError(f"--port {port}: {exc}") from None
    stack.push_async_callback(bus.close)
    return bus


def _role_of(profile: HardwareProfile, dxl_id: int) -> str:
    from tiltx_mission.profile import SERVO_ROLES

    for r in SERVO_ROLES:
        if profile.servos.axis(r).id == dxl_id:
            return r
    return "-"


# ---- scan -----------------------------------------------------------------------------------
async def scan(args: argparse.Namespace) -> int:
    profile = _profile(args)
    async with AsyncExitStack() as stack:
        bus = await _open_bus(args, profile, stack, scan_timeout_ms=args.timeout_ms)
        ids = args.ids if args.ids else list(range(0, 253))
        if len(ids) > 20:
            print(f"pinging {len(ids)} ids at {bus.baud} baud, {bus.scan_timeout_ms():.0f} ms each (--ids to narrow)")
        found = await bus.scan(ids)
        if not found:
            hint = f" (factory baud is {FACTORY_BAUD}: try --baud {FACTORY_BAUD})" if bus.baud != FACTORY_BAUD else ""
            print(f"no servo answered on {bus.port_name} at {bus.baud} baud{hint}")
            return 1
        print(f"{'id':>3}  {'model':>5}  {'firmware':>8}  role")
        for f in found:
            name = "XL330-M288-T" if f.model_number == 1200 else "?"
            print(f"{f.id:>3}  {f.model_number:>5}  {f.firmware:>8}  {_role_of(profile, f.id)}  {name}")
        print(f"{len(found)} servo(s) on {bus.port_name} at {bus.baud} baud")
        expected = [i for i in profile.servos.ids if i in ids]
        missing = sorted(set(expected) - {f.id for f in found})
        if missing:
            print(f"missing from the profile: {', '.join(f'{i} ({_role_of(profile, i)})' for i in missing)}")
            return 1
    return 0


# ---- check ----------------------------------------------------------------------------------
async def check(args: argparse.Namespace) -> int:
    from tiltx_mission.profile import SERVO_ROLES
    from tiltx_mission.servo import control_table as ct
    from tiltx_mission.servo import timing
    from tiltx_mission.servo.bus import BusError
    from tiltx_mission.servo.port import latency_timer_path, read_latency_timer_ms

    profile = _profile(args)
    problems: list[str] = []
    warnings: list[str] = []
    async with AsyncExitStack() as stack:
        bus = await _open_bus(args, profile, stack)
        names = [
            "model_number",
            "firmware_version",
            "operating_mode",
            "return_delay_time",
            "baud_rate",
            "status_return_level",
            "torque_enable",
            "hardware_error_status",
            "bus_watchdog",
            "current_limit",
            "profile_velocity",
            "profile_acceleration",
            "present_position",
            "present_velocity",
            "present_current",
            "present_input_voltage",
            "present_temperature",
            "temperature_limit",
        ]
        rdts: list[int] = []
        print(f"servos on {bus.port_name} at {bus.baud} baud:")
        for role in SERVO_ROLES:
            ax = profile.servos.axis(role)
            try:
                v = {n: await bus.read_item(ax.id, n) for n in names}
            except BusError as exc:
                problems.append(f"servo {ax.id} ({role}): {exc}")
                print(f"  {ax.id} {role:<9} NOT ANSWERING")
                continue
            rdts.append(v["return_delay_time"] * 2)
            print(
                f"  {ax.id} {role:<9} model {v['model_number']} fw {v['firmware_version']} mode {v['operating_mode']} "
                f"rdt {v['return_delay_time'] * 2} us torque {v['torque_enable']} "
                f"pos {v['present_position']} ticks vel {v['present_velocity'] * ct.VELOCITY_UNIT_REV_MIN:.1f} rev/min "
                f"current {v['present_current']} mA {v['present_input_voltage'] / 10:.1f} V "
                f"{v['present_temperature']} C hw_error 0x{v['hardware_error_status']:02x}"
            )
            if v["model_number"] != profile.servos.model_number:
                problems.append(
                    f"servo {ax.id} ({role}) is model {v['model_number']}, expected {profile.servos.model_number}"
                )
            if v["hardware_error_status"]:
                problems.append(
                    f"servo {ax.id} ({role}) hardware error: {ct.hw_error_text(v['hardware_error_status'])} "
                    "(only a reboot clears it)"
                )
            if v["operating_mode"] != ax.mode.register_value:
                warnings.append(
                    f"servo {ax.id} ({role}) is in mode {v['operating_mode']}, the profile wants "
                    f"{ax.mode.register_value} ({ax.mode.value}): run `servo setup`"
                )
            if v["return_delay_time"] * 2 != profile.servos.return_delay_us:
                warnings.append(
                    f"servo {ax.id} ({role}) return delay {v['return_delay_time'] * 2} us, the profile wants "
                    f"{profile.servos.return_delay_us} us: run `servo setup`"
                )
            if v["present_temperature"] >= v["temperature_limit"] - 10:
                warnings.append(f"servo {ax.id} ({role}) at {v['present_temperature']} C, near its limit")
        if len(rdts) == len(SERVO_ROLES):
            try:
                await bus.read_states()
            except BusError as exc:
                problems.append(f"state sync read failed: {exc}")
            # the fast sync read: what read_mode auto will pick at the next run
            why_not = await bus.probe_fast_read()
            mode = profile.servos.read_mode
            if why_not is None:
                use = "sync read: read_mode is sync" if mode == "sync" else "fast sync read"
                print(f"fast sync read: every servo answers it; the run will use the {use}")
            else:
                use = "the sync read" if mode != "fast" else "nothing: read_mode is fast, so the run fails"
                print(f"fast sync read: not usable ({why_not}); the run will use {use}")
                if mode == "fast":
                    problems.append(f"read_mode fast in the profile, but the servos do not answer it ({why_not})")

        # the loop rate these settings allow
        lat_ms = read_latency_timer_ms(bus.port_name)
        rdt_s = (max(rdts) if rdts else profile.servos.return_delay_us) * 1e-6
        print()
        if lat_ms is None:
            lat_note = "not a USB serial device (no latency timer found): "
            if getattr(args, "emulate", False):
                lat_note += "the emulator models 1 ms"
                lat_used = 1.0
            else:
                lat_note += "assuming the U2D2 default of 16 ms"
                lat_used = 16.0
        else:
            lat_used = float(lat_ms)
            lat_note = f"{lat_ms} ms (read from {latency_timer_path(bus.port_name)})"
        print(f"latency timer: {lat_note}")
        n = len(SERVO_ROLES)
        for label, nbytes in (("goal + position only", 4), ("goal + full state block", ct.STATE_BLOCK_SIZE)):
            c = timing.CycleTiming(bus.baud, rdt_s, lat_used / 1000.0, n, 4, nbytes)
            bare = timing.CycleTiming(bus.baud, rdt_s, 0.0, n, 4, nbytes)
            print(
                f"bus limit, {label} ({c.wire_bytes} bytes, {n}x{rdt_s * 1e6:.0f} us return delay): "
                f"{c.rate_hz:.0f} Hz with the latency timer ({bare.rate_hz:.0f} Hz on the wire alone)"
            )
        if lat_used > 1.0:
            path = (
                latency_timer_path(bus.port_name)
                if lat_ms is not None
                else "/sys/bus/usb-serial/devices/ttyUSB0/latency_timer"
            )
            warnings.append(
                f"latency timer {lat_used:g} ms caps the loop at {1000 / lat_used:.1f} Hz; set it to 1 ms: "
                f"`echo 1 | sudo tee {path}`, and to keep it, a udev rule "
                f"in /etc/udev/rules.d/99-dynamixel-latency.rules: {UDEV_RULE}"
            )
        if args.measure_cycles > 0 and not problems:
            import time

            t0 = time.perf_counter()
            for _ in range(args.measure_cycles):
                await bus.read_states()
            dt = time.perf_counter() - t0
            print(f"measured: {args.measure_cycles / dt:.0f} state reads/s ({args.measure_cycles} reads)")
    for w in warnings:
        print(f"warning: {w}")
    for p in problems:
        print(f"error: {p}")
    print("check: " + ("FAILED" if problems else "ok"))
    return 1 if problems else 0


# ---- setup ----------------------------------------------------------------------------------
async def setup(args: argparse.Namespace) -> int:
    from tiltx_mission.errors import UserError
    from tiltx_mission.profile import SERVO_ROLES
    from tiltx_mission.servo import control_table as ct

    profile = _profile(args)
    target_baud = profile.servos.baud
    async with AsyncExitStack() as stack:
        bus = await _open_bus(args, profile, stack)
        if args.assign_id:
            return await _assign_id(args, profile, bus)
        present = {f.id for f in await bus.scan(profile.servos.ids)}
        if not present and not args.baud and bus.baud != FACTORY_BAUD:
            print(f"no servo at {bus.baud} baud; trying the factory {FACTORY_BAUD} baud")
            await bus.set_baud(FACTORY_BAUD)
            present = {f.id for f in await bus.scan(profile.servos.ids)}
        missing = [i for i in profile.servos.ids if i not in present]
        if missing:
            raise UserError(
                f"servo(s) {', '.join(f'{i} ({_role_of(profile, i)})' for i in missing)} not found at "
                f"{bus.baud} baud on {bus.port_name}. New servos all have id 1: connect them one at a time and "
                "run `servo setup --assign-id ROLE` for each"
            )
        plan: list[tuple[int, str, int, int]] = []
        for dxl_id, items in bus.desired_settings().items():
            for name, value in items:
                if not ct.BY_NAME[name].eeprom:
                    continue  # RAM items are written by configure() at every start
                current = await bus.read_item(dxl_id, name)
                if current != value:
                    plan.append((dxl_id, name, current, value))
        baud_code = ct.BAUD_TO_CODE[target_baud]
        if bus.baud != target_baud:
            for dxl_id in profile.servos.ids:
                plan.append((dxl_id, "baud_rate", ct.BAUD_TO_CODE.get(bus.baud, -1), baud_code))
        if not plan:
            print(f"all {len(present)} servos already match the profile ({target_baud} baud)")
            return 0
        verb = "would write" if args.dry_run else "writing"
        for dxl_id, name, old, new in plan:
            print(f"{verb}: servo {dxl_id} ({_role_of(profile, dxl_id)}) {name}: {old} -> {new}")
        if args.dry_run:
            print(f"dry run: {len(plan)} write(s) not made")
            return 0
        for dxl_id in profile.servos.ids:
            await bus.write_item(dxl_id, "torque_enable", 0)  # EEPROM is locked while torque is on
        for dxl_id, name, _, new in plan:
            if name != "baud_rate":
                await bus.write_item(dxl_id, name, new)
        if bus.baud != target_baud:
            for dxl_id in profile.servos.ids:
                await bus.write_item(dxl_id, "baud_rate", baud_code)  # answered at the old baud
            await bus.set_baud(target_baud)
        found = {f.id for f in await bus.scan(profile.servos.ids)}
        lost = [i for i in profile.servos.ids if i not in found]
        if lost:
            print(f"error: after setup servo(s) {lost} do not answer at {target_baud} baud")
            return 1
        for role in SERVO_ROLES:
            ax = profile.servos.axis(role)
            mode = await bus.read_item(ax.id, "operating_mode")
            if mode != ax.mode.register_value:
                print(f"error: servo {ax.id} ({role}) mode reads back {mode}")
                return 1
        print(f"setup done: {len(plan)} write(s); all servos answer at {target_baud} baud")
    return 0


async def _assign_id(args: argparse.Namespace, profile: HardwareProfile, bus: DynamixelBus) -> int:
    from tiltx_mission.errors import UserError

    role = args.assign_id
    new_id = profile.servos.axis(role).id
    found = await bus.scan(range(0, 253) if args.ids is None else args.ids)
    if len(found) != 1:
        raise UserError(
            f"--assign-id needs exactly one servo on the bus, found {len(found)} "
            f"({', '.join(str(f.id) for f in found) or 'none'}) at {bus.baud} baud"
        )
    old = found[0].id
    if old == new_id:
        print(f"the servo already has id {new_id} ({role})")
        return 0
    if args.dry_run:
        print(f"would write: servo {old} id: {old} -> {new_id} ({role})")
        return 0
    await bus.write_item(old, "torque_enable", 0)
    await bus.write_item(old, "id", new_id)
    if not await bus.scan([new_id]):
        print(f"error: no answer from id {new_id} after the write")
        return 1
    print(f"servo {old} is now id {new_id} ({role})")
    return 0


# ---- jog ------------------------------------------------------------------------------------
async def jog(args: argparse.Namespace) -> int:
    import math
    import time

    from tiltx_mission.errors import UserError
    from tiltx_mission.servo import control_table as ct

    if not math.isfinite(args.delta_deg) or abs(args.delta_deg) > JOG_LIMIT_DEG:
        raise UserError(f"--delta-deg {args.delta_deg}: a jog is at most {JOG_LIMIT_DEG:g} motor degrees either way")
    profile = _profile(args)
    ax = profile.servos.axis(args.axis)
    async with AsyncExitStack() as stack:
        bus = await _open_bus(args, profile, stack)
        await bus.configure()
        states = await bus.read_states()
        st = states[ax.id]
        if st.alert:
            raise UserError(
                f"servo {ax.id} ({args.axis}) has a hardware error ({ct.hw_error_text(st.hardware_error)}): "
                "it needs a reboot first (see `servo check`)"
            )
        start = st.position_rad
        goal = start + math.radians(args.delta_deg)
        question = (
            f"move servo {ax.id} ({args.axis}) by {args.delta_deg:+g} deg (motor shaft), "
            f"{math.degrees(start):.1f} -> {math.degrees(goal):.1f} deg? [y/N] "
        )
        if not args.yes:
            try:
                answer = input(question)
            except EOFError:
                answer = ""
            if answer.strip().lower() not in ("y", "yes"):
                print("not moved")
                return 1
        else:
            print(question.replace(" [y/N] ", ""))
        await bus.set_torque(True, [ax.id])
        await bus.write_goals({ax.id: goal})
        speed_rad_s = ax.profile_velocity_rev_min * 2 * math.pi / 60
        deadline = time.monotonic() + 3.0 + abs(goal - start) / speed_rad_s * 3
        while True:
            st = (await bus.read_states())[ax.id]
            if abs(st.position_rad - goal) <= 3 * ct.RAD_PER_TICK and not st.moving:
                break
            if st.alert or time.monotonic() > deadline:
                why = f"hardware error {ct.hw_error_text(st.hardware_error)}" if st.alert else "timed out"
                print(f"error: jog stopped at {math.degrees(st.position_rad):.1f} deg: {why}")
                return 1
            await asyncio.sleep(0.01)
        print(
            f"servo {ax.id} ({args.axis}) at {math.degrees(st.position_rad):.1f} deg "
            f"(moved {math.degrees(st.position_rad - start):+.1f}); torque stays on"
        )
    return 0


# ---- emulate --------------------------------------------------------------------------------
def emulate(args: argparse.Namespace) -> int:
    from tiltx_mission.servo.emulator.process import run_from_args

    return run_from_args(args)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "servo",
        help="servo bring-up: emulate, scan, check, setup, jog",
        description="Bring-up of the Dynamixel XL330-M288-T servos on the U2D2, or on the built-in "
        "Protocol 2.0 emulator (`servo emulate`, or --emulate on the other commands).",
    )
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    ssub = p.add_subparsers(dest="servo_command", metavar="SUBCOMMAND", title="subcommands")

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--port", default=None, help="serial port of the U2D2 (e.g. /dev/ttyUSB0); no default")
        q.add_argument("--emulate", action="store_true", help="start an emulator in-process and use it")
        q.add_argument("--baud", type=int, default=None, help="baud to talk at (default: the profile's)")
        q.add_argument("--profile", metavar="FILE", default=None, help="hardware profile (default: shipped)")

    from tiltx_mission.profile import SERVO_ROLES
    from tiltx_mission.servo.emulator.process import add_arguments

    e = ssub.add_parser("emulate", help="run the XL330 emulator on a pty (prints the port path)")
    add_arguments(e)
    e.set_defaults(func=emulate)

    s = ssub.add_parser("scan", help="ping ids; list ids, models, firmware")
    common(s)
    s.add_argument("--ids", type=_ids_arg, default=None, help="ids to ping (default 0..252)")
    s.add_argument("--timeout-ms", type=float, default=None, help="per-id reply timeout")
    s.set_defaults(func=_run(scan))

    c = ssub.add_parser("check", help="read every state item, report errors and the loop rate allowed")
    common(c)
    c.add_argument("--measure-cycles", type=int, default=50, help="state reads to time (0 = none)")
    c.set_defaults(func=_run(check))

    u = ssub.add_parser("setup", help="write ids, baud, return delay, modes from the profile")
    common(u)
    u.add_argument("--dry-run", action="store_true", help="print what would be written, write nothing")
    u.add_argument(
        "--assign-id", metavar="ROLE", choices=SERVO_ROLES, default=None, help="give the one servo on the bus ROLE's id"
    )
    u.add_argument("--ids", type=_ids_arg, default=None, help=argparse.SUPPRESS)
    u.set_defaults(func=_run(setup))

    j = ssub.add_parser("jog", help="move one axis by a small amount (motor-shaft degrees)")
    common(j)
    j.add_argument("--axis", required=True, choices=SERVO_ROLES, help="servo role")
    j.add_argument("--delta-deg", type=float, required=True, help=f"motor-shaft degrees, at most ±{JOG_LIMIT_DEG:g}")
    j.add_argument("--yes", action="store_true", help="do not ask for confirmation")
    j.set_defaults(func=_run(jog))
