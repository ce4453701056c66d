"""`tiltx-mission mocap record|import`: motion-capture poses of {U},{H},{B},{T},{E} into MCAP."""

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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mocap",
        help="record OptiTrack Motive poses over NatNet, or import a Motive CSV export, into MCAP",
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
