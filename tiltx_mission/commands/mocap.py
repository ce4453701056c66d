"""`tiltx-mission mocap record|import|px4-params|bridge`: motion-capture poses of {U},{H},{B},{T},{E}
into MCAP; the PX4 parameters a mocap setup needs; the vision bridge on its own (a pilot flying
by hand on mocap)."""

from __future__ import annotations

import argparse


def _record(args: argparse.Namespace) -> int:
    import queue
    import time

    from tiltx_mission.clock import ScaledClock
    from tiltx_mission.errors import UserError
    from tiltx_mission.flightlog import FlightLogWriter, run_info
    from tiltx_mission.messages import MocapPose
    from tiltx_mission.mocap.config import load_mocap_config
    from tiltx_mission.mocap.natnet import NatNetSource

    if args.duration_s is not None and args.duration_s <= 0:
        raise UserError("--duration-s must be positive")
    config = load_mocap_config(args.config)
    clock = ScaledClock(1.0)
    poses: queue.Queue[MocapPose] = queue.Queue()
    source = NatNetSource(config, poses.put, clock.now)
    source.start(timeout_s=args.connect_timeout_s)
    print(f"recording NatNet {source.protocol_version} from {config.server_address} to {args.out} (Ctrl-C stops)")
    n = 0
    deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
    try:
        with FlightLogWriter(args.out, info=run_info(kind="mocap record")) as w:
            while deadline is None or time.monotonic() < deadline:
                try:
                    pose = poses.get(timeout=0.2)
                except queue.Empty:
                    continue
                w.write("/mocap/poses", pose, pose.t_s)
                n += 1
    except KeyboardInterrupt:
        pass
    finally:
        source.stop()
    print(f"wrote {n} poses ({source.frames_received} frames) to {args.out}; t_s = seconds since the recording started")
    return 0


def _import(args: argparse.Namespace) -> int:
    from tiltx_mission.flightlog import FlightLogWriter, run_info
    from tiltx_mission.mocap.config import load_mocap_config
    from tiltx_mission.mocap.motive_csv import read_motive_csv

    config = load_mocap_config(args.config)
    take = read_motive_csv(args.csv, config, offset_s=args.offset_s)
    with FlightLogWriter(args.out, info=run_info(kind="mocap import", source=str(args.csv))) as w:
        for pose in take.poses:
            w.write("/mocap/poses", pose, pose.t_s)
    bodies = ", ".join(f"{f} ← {b}" for f, b in sorted(take.bodies_found.items()))
    print(f"wrote {len(take.poses)} poses ({bodies}) to {args.out}")
    return 0


async def _connect(url: str, system_id: int, timeout_s: float) -> tuple[object, object]:
    """(Mavsdk, System) as a companion computer (component 195) with our system id."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from tiltx_mission.errors import UserError
    from tiltx_mission.vehicle import check_system_id, check_url

    url = check_url(url)
    check_system_id(system_id)
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    config.system_id = system_id
    md = Mavsdk(config)
    try:
        await md.add_any_connection(url)
        system = await md.first_autopilot(timeout_s)
    except BaseException:
        md.destroy()
        raise
    if system is None:
        md.destroy()
        raise UserError(f"no autopilot heard on {url} within {timeout_s:g} s")
    return md, system


def _px4_params(args: argparse.Namespace) -> int:
    import asyncio

    from tiltx_mission.errors import UserError
    from tiltx_mission.mocap import px4_setup

    wanted = px4_setup.wanted_params(args.ev_delay_ms)
    if args.vehicle is None:
        if args.set or args.reboot:
            raise UserError("--set and --reboot need --vehicle URL")
        print("PX4 parameters for flying on motion capture (external vision through the vision bridge):")
        print(px4_setup.format_table(px4_setup.check({}, wanted), with_current=False))
        print("read and set them on a vehicle with --vehicle URL [--set [--reboot]]; see docs/mocap.md")
        return 0
    if (args.set or args.reboot) and not args.confirm_real_hardware:
        raise UserError("--set and --reboot change the vehicle's parameters: add --confirm-real-hardware")

    async def go() -> int:
        md, system = await _connect(args.vehicle, args.system_id, args.connect_timeout_s)
        try:
            values = await px4_setup.read_params(system, [w.name for w in wanted])
            rows = px4_setup.check(values, wanted)
            print(px4_setup.format_table(rows, with_current=True))
            missing = [r.wanted.name for r in rows if r.current is None]
            if missing:
                print(f"PX4 has no parameter {', '.join(missing)} (another PX4 version or build?)")
            wrong = [r for r in rows if not r.ok and r.current is not None]
            if not args.set:
                if wrong:
                    print(f"{len(wrong)} to change: run again with --set --confirm-real-hardware")
                    return 1
                print("all set for motion capture")
                return 0
            done = await px4_setup.set_params(system, wrong)
            print(f"set {', '.join(done) or 'nothing'}")
            needs_reboot = [r.wanted.name for r in wrong if r.wanted.reboot]
            if needs_reboot and args.reboot:
                await px4_setup.reboot(system)
                print(f"PX4 is rebooting for {', '.join(needs_reboot)}")
            elif needs_reboot:
                print(f"reboot PX4 for {', '.join(needs_reboot)} to take effect (--reboot, disarmed)")
            return 0
        finally:
            md.destroy()  # type: ignore[attr-defined]

    try:
        return asyncio.run(go())
    except UserError:
        raise
    except Exception as exc:  # MAVSDK's errors (a refused reboot: armed) are the user's to read
        raise UserError(f"{args.vehicle}: {exc}") from None


def _origin(text: str) -> tuple[float, float, float]:
    from tiltx_mission.errors import UserError

    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--origin {text!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 <= alt <= 10_000):
        raise UserError(f"--origin {text!r}: latitude -90..90, longitude -180..180, altitude -500..10000 m")
    return lat, lon, alt


def _bridge(args: argparse.Namespace) -> int:
    import asyncio
    import time

    from tiltx_mission.errors import UserError
    from tiltx_mission.mocap.bridge import MavsdkVisionSink, VisionBridge, send_global_origin
    from tiltx_mission.mocap.config import load_mocap_config
    from tiltx_mission.mocap.natnet_client import NatNetClient

    if args.duration_s is not None and args.duration_s <= 0:
        raise UserError("--duration-s must be positive")
    origin = _origin(args.origin) if args.origin else None
    if not args.confirm_real_hardware:
        raise UserError("the bridge feeds the vehicle's position estimate: add --confirm-real-hardware")
    config = load_mocap_config(args.config)

    async def go() -> int:
        md, system = await _connect(args.vehicle, args.system_id, args.connect_timeout_s)
        client = NatNetClient(config)
        try:
            bridge = VisionBridge(
                config,
                MavsdkVisionSink(system, config.vision.message),
                on_state=lambda s, r: print(f"tracking {s}: {r}"),
            )
            bridge.attach(client)
            await asyncio.to_thread(client.start, args.connect_timeout_s)
            if origin is not None:
                send_global_origin(system, await system.get_system_id(), origin)  # type: ignore[attr-defined]
                print(f"sent PX4 its global origin {origin[0]:.7f}, {origin[1]:.7f}, {origin[2]:g} m")
            print(
                f"vision bridge: NatNet {client.protocol_version} from {config.server_address} → PX4 on "
                f"{args.vehicle} ({config.vision.message.upper()}); Ctrl-C stops"
            )
            end = None if args.duration_s is None else time.monotonic() + args.duration_s
            while end is None or time.monotonic() < end:
                await asyncio.sleep(1.0)
                st = bridge.status()
                lat = "-" if st.latency_ms_p50 is None else f"{st.latency_ms_p50:.1f}/{st.latency_ms_max:.1f} ms"
                refused = ", ".join(f"{k} {v}" for k, v in sorted(st.refused.items())) or "none"
                print(
                    f"{st.state:<8} {st.rate_hz:5.0f} Hz  latency p50/max {lat}  sent {st.sent}  "
                    f"refused: {refused}  sink errors {st.sink_errors}"
                )
            return 0
        finally:
            client.stop()
            md.destroy()  # type: ignore[attr-defined]

    try:
        return asyncio.run(go())
    except KeyboardInterrupt:
        return 0


def _standin(args: argparse.Namespace) -> int:
    import time

    from tiltx_mission.errors import UserError
    from tiltx_mission.mocap.config import load_mocap_config
    from tiltx_mission.mocap.standin import GroundTruthMotive

    for name in ("rate_hz", "noise_mm", "latency_ms"):
        v = getattr(args, name)
        if not (v >= 0 and (name != "rate_hz" or v > 0)):
            raise UserError(f"--{name.replace('_', '-')} must be {'positive' if name == 'rate_hz' else '0 or more'}")
    config = load_mocap_config(args.config)
    for name in ("truth_port", "natnet_port"):
        if not 0 <= getattr(args, name) <= 65535:
            raise UserError(f"--{name.replace('_', '-')} {getattr(args, name)}: a UDP port is 0..65535")
    # a port another program holds (a second stand-in on 1510) is a UserError naming it and its holder
    motive = GroundTruthMotive(
        config, _origin(args.origin), truth_port=args.truth_port, rate_hz=args.rate_hz,
        noise_m=args.noise_mm * 1e-3, latency_s=args.latency_ms * 1e-3, command_port=args.natnet_port,
    )  # fmt: skip
    with motive:
        print(
            f"mocap stand-in: ground truth (HIL_STATE_QUATERNION) on UDP {motive.truth_port} → NatNet on "
            f"127.0.0.1:{motive.command_port}; Ctrl-C stops"
        )
        end = None if args.duration_s is None else time.monotonic() + args.duration_s
        try:
            while end is None or time.monotonic() < end:
                time.sleep(1.0)
                print(f"truth samples {motive.truth_received}, frames sent {motive.frames_sent}")
        except KeyboardInterrupt:
            pass
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mocap",
        help="motion capture: record or import Motive poses; the PX4 parameters for mocap; the vision bridge",
        description="Motion capture of the frames {U},{H},{B},{T},{E}. The config (YAML) maps Motive rigid bodies "
        "to frames and states Motive's up axis; see docs/analysis.md.",
    )
    msub = p.add_subparsers(dest="mocap_command", metavar="SUBCOMMAND", required=True)
    r = msub.add_parser("record", help="record the live NatNet stream to an MCAP file (/mocap/poses)")
    r.add_argument("--config", metavar="YAML", help="mocap config (addresses, bodies, axes)")
    r.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write")
    r.add_argument("--duration-s", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    r.add_argument("--connect-timeout-s", type=float, default=5.0, metavar="S", help="wait for Motive (default 5)")
    r.set_defaults(func=_record)
    i = msub.add_parser("import", help="convert a Motive CSV export to an MCAP file (/mocap/poses)")
    i.add_argument("csv", metavar="CSV", help="Motive CSV export (rigid bodies, quaternions)")
    i.add_argument("--config", metavar="YAML", help="mocap config (bodies, axes)")
    i.add_argument("--offset-s", type=float, default=0.0, metavar="S", help="add S to Motive's time (default 0)")
    i.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write")
    i.set_defaults(func=_import)
    pp = msub.add_parser(
        "px4-params",
        help="the PX4 parameters a mocap setup needs (EKF2_EV_CTRL, EKF2_HGT_REF, ...); read, check and set them",
        description="Print the EKF2 parameters PX4 needs to fly on the vision bridge's external vision. With "
        "--vehicle: read PX4's values and show what differs (exit 1 if anything does); --set changes them, "
        "--reboot then reboots PX4 (disarmed) for the parameters that need it.",
    )
    pp.add_argument("--vehicle", metavar="URL", help="MAVLink URL of PX4 (udpin://0.0.0.0:14540, serial://...)")
    pp.add_argument("--system-id", type=int, default=1, metavar="N", help="the vehicle's MAV_SYS_ID (default 1)")
    pp.add_argument(
        "--ev-delay-ms", type=float, default=0.0, metavar="MS",
        help="EKF2_EV_DELAY: the bridge's measured latency (its p50, see `mocap bridge`; default 0)",
    )  # fmt: skip
    pp.add_argument("--set", action="store_true", help="set the parameters that differ")
    pp.add_argument("--reboot", action="store_true", help="with --set: reboot PX4 when a changed parameter needs it")
    pp.add_argument("--confirm-real-hardware", action="store_true", help="required for --set and --reboot")
    pp.add_argument("--connect-timeout-s", type=float, default=10.0, metavar="S", help="wait for PX4 (default 10)")
    pp.set_defaults(func=_px4_params)
    b = msub.add_parser(
        "bridge",
        help="run the vision bridge on its own: Motive's vehicle pose to PX4 (a pilot flying by hand)",
        description="Send the vehicle's rigid body (the config's vision.frame, default U) from Motive to PX4 as "
        "external vision (MAVSDK Mocap: VISION_POSITION_ESTIMATE by default, ODOMETRY with the config's "
        "vision.message), printing rate, latency and tracking every second. "
        "See docs/mocap.md.",
    )
    b.add_argument("--config", metavar="YAML", help="mocap config (addresses, bodies, axes, vision)")
    b.add_argument("--vehicle", required=True, metavar="URL", help="MAVLink URL of PX4")
    b.add_argument("--system-id", type=int, default=1, metavar="N", help="the vehicle's MAV_SYS_ID (default 1)")
    b.add_argument(
        "--origin", metavar="LAT,LON,ALT",
        help="send PX4 this global origin (SET_GPS_GLOBAL_ORIGIN) at start: without GPS PX4 has no global position "
        "(home, repositions) until it has one",
    )  # fmt: skip
    b.add_argument("--duration-s", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    b.add_argument("--connect-timeout-s", type=float, default=10.0, metavar="S", help="wait for PX4 and Motive")
    b.add_argument("--confirm-real-hardware", action="store_true", help="required: it feeds PX4's position estimate")
    b.set_defaults(func=_bridge)
    si = msub.add_parser(
        "standin",
        help="a motion-capture stand-in for PX4 SITL (SIH) or the simulated vehicle: its ground truth as NatNet",
        description="Listen for the simulator's ground truth (HIL_STATE_QUATERNION; PX4 SIH sends it to UDP "
        "19410+N) and serve it as Motive would over NatNet (unicast), with mocap noise and latency. "
        "See docs/sitl.md.",
    )
    si.add_argument("--config", metavar="YAML", help="mocap config (axes, the vehicle's rigid body)")
    si.add_argument("--origin", required=True, metavar="LAT,LON,ALT", help="Motive's origin: the simulator's home")
    si.add_argument(
        "--truth-port", type=int, default=19410, metavar="PORT", help="UDP port of the ground truth (19410+N)"
    )
    si.add_argument(
        "--natnet-port",
        type=int,
        default=1510,
        metavar="PORT",
        help="NatNet command port (default 1510, Motive's; 0: any free port)",
    )
    si.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ", help="ground-truth rate asked for (100)")
    si.add_argument("--noise-mm", type=float, default=0.5, metavar="MM", help="position noise, 1 sigma (0.5)")
    si.add_argument("--latency-ms", type=float, default=4.0, metavar="MS", help="Motive's latency (4)")
    si.add_argument("--duration-s", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    si.set_defaults(func=_standin)
