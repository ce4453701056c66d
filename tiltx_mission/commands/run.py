"""`tiltx-mission run MISSION.yaml`: fly a mission (on the built-in simulators by default)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tiltx_mission.supervisor.supervisor import ExitCode, Supervisor

EPILOG = """\
Without --vehicle and --servos everything runs on the built-in simulators: a PX4-like vehicle
that the real MAVSDK core talks to over MAVLink/UDP, and an XL330 servo emulator that the real
dynamixel-sdk talks to over a pseudo-terminal. Real hardware needs explicit options:
  --vehicle URL   e.g. serial:///dev/ttyAMA0:921600 (Pixhawk TELEM2), udpin://0.0.0.0:14540 (PX4 SITL)
  --servos PORT   e.g. /dev/ttyUSB0 (U2D2)
and arming a real vehicle also needs --confirm-real-hardware.

Exit codes: 0 completed, 2 setup error, 3 aborted by the operator, 4 failsafe, 5 a step failed,
6 internal error. Ctrl-C (SIGINT) or SIGTERM = operator abort (retract the arm, then the policy's
vehicle action).
"""


def run(args: argparse.Namespace) -> int:
    import asyncio

    from tiltx_mission.errors import UserError
    from tiltx_mission.manipulator.streaming import MAX_TIME_SCALE, TIME_SCALE_LIMIT_REASON
    from tiltx_mission.mission.plan_cache import load_plan, print_warning
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    if not args.time_scale > 0:
        raise UserError(f"--time-scale {args.time_scale:g}: must be positive")
    if args.time_scale > MAX_TIME_SCALE:
        raise UserError(f"--time-scale {args.time_scale:g}: at most {MAX_TIME_SCALE:g}: {TIME_SCALE_LIMIT_REASON}")
    if args.sitl_speed_factor is not None:
        if not args.vehicle or args.servos:
            raise UserError(
                "--sitl-speed-factor needs --vehicle (PX4 SITL) and the built-in servo emulator (no --servos)"
            )
        if not 0 < args.sitl_speed_factor <= 20:
            raise UserError(f"--sitl-speed-factor {args.sitl_speed_factor}: must be within (0, 20]")
    # --fault with --vehicle or --servos: each fault is checked against the part it needs when the
    # run parses them, before anything starts (FaultInjector.refusal)
    from tiltx_mission.vehicle import check_system_id

    check_system_id(args.system_id, what="--system-id")
    if args.system_id != 1 and not args.vehicle:
        raise UserError("--system-id is for --vehicle (the built-in simulated vehicle is system 1)")
    if args.vehicle:
        from tiltx_mission.vehicle import check_url

        check_url(args.vehicle)
    if args.tui or not args.no_link:
        # the link's address and token files, before anything is created (the flight log)
        from tiltx_mission.link.auth import check_bind, check_distinct_tokens, read_token_file, token_file_warning

        check_bind(args.link_host, Path(args.token_file) if args.token_file else None)
        tokens: dict[str, str] = {}
        for flag, path, what in (
            ("--token-file", args.token_file, "operator token file"),
            ("--observer-token-file", args.observer_token_file, "observer token file"),
        ):
            if path:
                tokens[flag] = read_token_file(path, what=what)
                warning = token_file_warning(path, what=what)
                if warning is not None:
                    print(f"tiltx-mission run: warning: {warning}", file=sys.stderr, flush=True)
        check_distinct_tokens(
            tokens.get("--token-file"),
            tokens.get("--observer-token-file"),
            where=f"--token-file {args.token_file} and --observer-token-file {args.observer_token_file}",
        )
    foxglove = None
    if args.foxglove is not None:
        from tiltx_mission.foxglove_live.server import parse_address
        from tiltx_mission.link.auth import check_bind, read_token_file

        try:
            foxglove = parse_address(args.foxglove)
        except ValueError as exc:
            raise UserError(f"--foxglove {exc}") from None
        check_bind(foxglove[0], Path(args.token_file) if args.token_file else None)
        if args.token_file:
            read_token_file(args.token_file, what="operator token file")
    loaded = load_plan(args.mission, profile=args.profile, cache=not args.no_plan_cache)
    print_warning(loaded, "run")
    plan = loaded.plan
    if not args.quiet and (loaded.from_cache or (loaded.compile_s or 0.0) >= 1.0):
        print(loaded.describe(), flush=True)
    opts = RunOptions(
        vehicle_url=args.vehicle,
        system_id=args.system_id,
        servo_port=args.servos,
        confirm_real_hardware=args.confirm_real_hardware,
        time_scale=args.sitl_speed_factor if args.sitl_speed_factor is not None else args.time_scale,
        sitl=args.sitl_speed_factor is not None,
        faults=list(args.fault or []),
        log_path=Path(args.log) if args.log else None,
        mocap_config=Path(args.mocap_config) if args.mocap_config else None,
        logs_dir=Path(args.logs_dir),
        link=not args.no_link,
        link_host=args.link_host,
        link_port=args.link_port,
        token_file=Path(args.token_file) if args.token_file else None,
        observer_token_file=Path(args.observer_token_file) if args.observer_token_file else None,
        foxglove=foxglove,
        auto_confirm=args.auto_confirm,
        progress=not args.quiet,
        rate_hz=args.rate_hz,
        plan_origin=loaded.origin(),
        sim_mocap=args.sim_mocap,  # the emulated bench's motion capture (None: automatic)
        sim_pilot=args.sim_pilot,
        sim_pilot_seed=args.sim_pilot_seed,
        sim_extra_outputs=list(args.sim_output or []),
    )
    sup = Supervisor(plan, opts)
    if args.tui:
        from tiltx_mission.dashboard.inprocess import run_with_tui

        code = run_with_tui(sup)
    else:
        code = asyncio.run(run_announcing_log(sup))
    print(
        f"run ended: {code.name.lower().replace('_', ' ')} (exit {int(code)})"
        + (f": {sup.outcome_reason}" if sup.outcome_reason and code != 0 else ""),
        file=sys.stderr if code else sys.stdout,
    )
    return int(code)


async def run_announcing_log(sup: Supervisor) -> ExitCode:
    """``sup.run()``, with the flight log's path handed to the link once it is up (the link's
    last message, ``run_ended``, names it for the dashboards)."""
    import asyncio

    task = asyncio.ensure_future(sup.run())
    while sup.link is None and not task.done():
        await asyncio.sleep(0.05)
    if sup.link is not None and sup.log_path is not None:
        sup.link.log_path = str(sup.log_path.resolve())
    return await task


def register(sub: argparse._SubParsersAction) -> None:
    from tiltx_mission.supervisor.faults import fault_help

    p = sub.add_parser(
        "run",
        help="run a mission (built-in simulators unless --vehicle/--servos)",
        description="Run a mission file: preflight, flight steps through PX4 (MAVSDK), arm moves through the "
        "servo bus, failsafes, an MCAP flight log and a dashboard link.",
        epilog=EPILOG + "\n" + fault_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("mission", metavar="MISSION.yaml", help="mission file (see missions/)")
    p.add_argument("--profile", metavar="FILE", help="hardware profile (default: the one the mission names)")
    hw = p.add_argument_group("real hardware (default: the built-in simulators)")
    hw.add_argument("--vehicle", metavar="URL", help="MAVLink URL of PX4 (serial://..., udpin://...)")
    hw.add_argument(
        "--system-id",
        type=int,
        default=1,
        metavar="N",
        help="our MAVLink system id with --vehicle: the vehicle's MAV_SYS_ID (default 1, PX4's; PX4 SITL "
        "instance N is N+1). PX4 counts a companion computer's heartbeats only from its own system",
    )
    hw.add_argument("--servos", metavar="PORT", help="serial port of the U2D2 (e.g. /dev/ttyUSB0)")
    hw.add_argument(
        "--confirm-real-hardware",
        action="store_true",
        help="required to arm a real vehicle (run your checklist first)",
    )
    sim = p.add_argument_group("simulation")
    sim.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="run the simulators and the mission's waits X times faster (simulators only; default 1)",
    )
    sim.add_argument(
        "--fault",
        action="append",
        metavar="SPEC",
        help="inject a fault into a simulator or the supervisor (repeatable; see below): vehicle faults need the simulated vehicle, servo faults the built-in emulator (so they work with --vehicle on PX4 SITL)",
    )
    sim.add_argument(
        "--sitl-speed-factor",
        type=float,
        metavar="K",
        help="PX4 SITL runs K times faster (PX4_SIM_SPEED_FACTOR=K): run the mission clock and the servo "
        "emulator at K too (with --vehicle, without --servos)",
    )
    sim.add_argument(
        "--sim-mocap",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="emulated motion capture of the simulated physical arm (profile sim_arm; a calibrated profile "
        "is measured against the shipped arm) into /mocap/poses; default: on for bench missions on the simulators",
    )
    sim.add_argument(
        "--sim-pilot",
        action="store_true",
        help="a piloted mission (vehicle.control: pilot) on the simulated vehicle: a simulated pilot arms, "
        "takes off and flies it in POSCTL by the guidance, with a human's latency and noise (docs/piloted.md)",
    )
    sim.add_argument("--sim-pilot-seed", type=int, default=0, metavar="N", help="the simulated pilot's noise seed")
    sim.add_argument(
        "--sim-output",
        action="append",
        metavar="URL",
        help="the simulated vehicle also speaks MAVLink on URL (repeatable), as PX4's ground-station link: "
        "udpout://HOST:PORT (e.g. QGroundControl on 14550) or udpin://HOST:PORT (a client talks to it first, "
        "e.g. a scripted pilot streaming MANUAL_CONTROL)",
    )
    log = p.add_argument_group("flight log")
    log.add_argument("--log", metavar="PATH", help="MCAP file to write (default: LOGS_DIR/MISSION-TIMESTAMP.mcap)")
    log.add_argument(
        "--logs-dir", default="logs", metavar="DIR", help="folder for the default log file (default: logs)"
    )
    log.add_argument(
        "--mocap-config",
        metavar="YAML",
        help="record OptiTrack Motive poses (NatNet) of the frames U, H, B, T, E into the flight log "
        "(the file: docs/analysis.md); on a mocap-vision mission the vehicle's body also goes to PX4 as "
        "external vision (docs/mocap.md; on the simulators a stand-in does it without this)",
    )
    link = p.add_argument_group("operator")
    link.add_argument("--tui", action="store_true", help="show the dashboard in this terminal")
    link.add_argument("--no-link", action="store_true", help="do not serve the dashboard link")
    link.add_argument(
        "--link-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address of the dashboard link (default 127.0.0.1; others need --token-file)",
    )
    link.add_argument(
        "--link-port", type=int, metavar="PORT", help="port of the dashboard link (default 8765, or a free one)"
    )
    link.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="serve the flight log's Foxglove channels live (the 3-D arm, plots, events) on PORT for the "
        "Foxglove app (default host 127.0.0.1; others need --token-file, as the link); docs/foxglove_live.md",
    )
    link.add_argument("--token-file", metavar="FILE", help="secret file: operator token for the link")
    link.add_argument("--observer-token-file", metavar="FILE", help="secret file: observer (read-only) token")
    link.add_argument(
        "--auto-confirm",
        action="store_true",
        help="answer every operator confirmation at once (simulator drills, tests)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no step progress on stdout")
    p.add_argument(
        "--no-plan-cache", action="store_true",
        help="compile the plan even when `validate` or an earlier run kept it (README: The plan cache)",
    )  # fmt: skip
    p.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ", help="servo streaming rate (default 100)")
    p.set_defaults(func=run)
