"""`tiltx-mission sim-vehicle`: run the built-in PX4-like simulated vehicle on its own.

MAVSDK (the supervisor, or any MAVSDK app) connects with ``udpin://0.0.0.0:14540``; QGC listens
on 14550 by default, so ``--mavlink udpout://127.0.0.1:14550`` makes the vehicle appear there.
"""

from __future__ import annotations

import argparse
import time


def run(args: argparse.Namespace) -> int:
    import logging
    import signal

    from tiltx_mission.errors import UserError
    from tiltx_mission.vehicle.sim import SimVehicle, VehicleFault
    from tiltx_mission.vehicle.sim.links import parse_link_url
    from tiltx_mission.vehicle.sim.vehicle import DEFAULT_HOME_ALT_CORRECTIONS

    urls = args.mavlink or ["udpout://127.0.0.1:14540"]
    for u in urls:
        parse_link_url(u)
    if not 1 <= args.system_id <= 254:
        raise UserError(f"--system-id {args.system_id}: must be 1..254")
    if not 0.05 <= args.heartbeat_hz <= 50:
        raise UserError(f"--heartbeat-hz {args.heartbeat_hz:g}: must be 0.05..50")
    if not args.time_scale > 0:
        raise UserError(f"--time-scale {args.time_scale:g}: must be positive")
    if not -90 <= args.home_lat_deg <= 90 or not -180 <= args.home_lon_deg <= 180:
        raise UserError("--home-lat-deg/--home-lon-deg: outside -90..90 / -180..180")
    faults = [VehicleFault.parse(f) for f in args.fault or []]
    if not args.debug:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    sim = SimVehicle(
        urls,
        system_id=args.system_id,
        time_scale=args.time_scale,
        home=(args.home_lat_deg, args.home_lon_deg, args.home_alt_m),
        gust_accel_m_s2=args.gusts_m_s2,
        seed=args.seed,
        faults=faults,
        heartbeat_hz=args.heartbeat_hz,
        home_alt_corrections=() if args.no_home_correction else DEFAULT_HOME_ALT_CORRECTIONS,
    )
    sim.start()
    stop = False

    def on_signal(_sig: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    print(
        f"sim-vehicle: system {args.system_id}, time scale {args.time_scale:g}, sending to {', '.join(urls)}"
        + (f", faults: {', '.join(map(str, faults))}" if faults else "")
        + " (Ctrl-C to stop)",
        flush=True,
    )
    t_end = time.monotonic() + args.duration_s if args.duration_s else None
    last = ""
    try:
        while not stop and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.2)
            n, e, d = sim.position_ned_m
            line = f"{sim.mode.value} {'armed' if sim.armed else 'disarmed'} ned=({n:.1f},{e:.1f},{d:.1f}) battery={sim.battery_remaining:.0%}"
            if line.split(" ned")[0] != last.split(" ned")[0]:
                print(f"t={sim.sim_time_s:7.1f} s  {line}", flush=True)
            last = line
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from tiltx_mission.vehicle.sim.faults import fault_help

    p = sub.add_parser(
        "sim-vehicle",
        help="run the built-in PX4-like simulated vehicle (MAVLink over UDP)",
        description="Run the PX4-like simulated quadrotor that MAVSDK connects to exactly as to PX4 SITL "
        "(heartbeat, telemetry, command acks, parameters, PX4 modes, point-mass dynamics). "
        "Connect MAVSDK with udpin://0.0.0.0:14540; add --mavlink udpout://127.0.0.1:14550 for QGC.",
        epilog=fault_help()
        + "\nexamples: --fault deny-arm   --fault gps-loss:5@30   --fault battery:0.1@60   --fault pilot-mode:POSCTL@40",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--mavlink",
        action="append",
        metavar="URL",
        help="MAVLink output, udpout://HOST:PORT or udpin://HOST:PORT; repeat for several (default udpout://127.0.0.1:14540)",
    )
    p.add_argument("--system-id", type=int, default=1, help="MAVLink system id of the vehicle (default 1)")
    p.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per wall-clock second (default 1)")
    p.add_argument("--home-lat-deg", type=float, default=47.397742, help="home latitude (default PX4 SITL's)")
    p.add_argument("--home-lon-deg", type=float, default=8.545594, help="home longitude")
    p.add_argument("--home-alt-m", type=float, default=488.0, help="home altitude AMSL")
    p.add_argument(
        "--gusts-m-s2", type=float, default=0.05, help="turbulence, std of a random acceleration (default 0.05)"
    )
    p.add_argument(
        "--heartbeat-hz",
        type=float,
        default=1.0,
        help="HEARTBEAT rate in the vehicle's time (default 1, as PX4; 0.05..50): --time-scale K beats K times as fast, at most 50 Hz",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the turbulence")
    p.add_argument(
        "--no-home-correction",
        action="store_true",
        help="keep home still after takeoff (PX4 corrects its home altitude for 120 s after takeoff, "
        "and so does this vehicle by default)",
    )
    p.add_argument(
        "--fault", action="append", metavar="SPEC", help="inject a fault, KIND[:VALUE][@AT_S] (see below); repeatable"
    )
    p.add_argument(
        "--duration-s",
        type=float,
        default=0.0,
        help="stop after this many wall-clock seconds (default: run until Ctrl-C)",
    )
    p.set_defaults(func=run)
