"""How a run brings its parts up, in order, each undone by the run's exit stack: the flight log
(and its ``run`` metadata), motion capture (NatNet, or the emulated bench's), the vehicle link
(the built-in simulated PX4 vehicle unless ``--vehicle``), the servo bus and the manipulator
controller (the built-in emulator unless ``--servos``) with the run's worker process for the
calibrated model's statics (a :class:`~tiltx_mission.kinematics.solver_process.SolverProcess`,
started at the end of the bring-up only when a closed-loop tip target will need it), the safety
monitor and the loop watchdog, then the dashboard link. A bad ``--fault`` or a real vehicle without ``--confirm-real-hardware``
is refused before anything starts (UserError). What the run does with them is
:mod:`tiltx_mission.supervisor.supervisor`'s."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as _dt
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.errors import UserError
from tiltx_mission.supervisor.failsafe import FailsafeSequence, GatedVehicle

if TYPE_CHECKING:
    from tiltx_mission.supervisor.supervisor import Supervisor


async def bring_up(sup: Supervisor, stack: contextlib.AsyncExitStack) -> None:
    from tiltx_mission.flightlog import FlightLogWriter, run_info
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.kinematics.solver_process import SolverProcess
    from tiltx_mission.manipulator import ManipulatorController
    from tiltx_mission.mocap.tip_correction import corrects_on_worker
    from tiltx_mission.supervisor.faults import FaultInjector
    from tiltx_mission.supervisor.safety import SafetyMonitor
    from tiltx_mission.supervisor.watchdog import LoopWatchdog
    from tiltx_mission.vehicle import Vehicle

    o = sup.opts
    m = sup.plan.mission
    prof = sup.plan.profile
    # faults are parsed first: a bad --fault must stop the run before anything starts
    sup.faults = FaultInjector.parse(o.faults, sup) if o.faults else None
    if sup.faults is not None:
        why = sup.faults.refusal(simulated_vehicle=o.simulated_vehicle, simulated_servos=o.simulated_servos)
        if why:
            raise UserError(why)
    if sup.plan.mission.flies and not o.simulated_vehicle and not o.confirm_real_hardware:
        raise UserError("this mission arms a real vehicle: add --confirm-real-hardware (after your checklist)")

    # flight log
    sup.log_path = o.log_path or (o.logs_dir / f"{m.mission}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}.mcap")
    sup.log_path.parent.mkdir(parents=True, exist_ok=True)
    info = run_info(
        mission=m.mission,
        profile=prof.name,
        vehicle=o.vehicle_url or "simulated",
        servos=o.servo_port or "emulated",
        time_scale=str(o.time_scale),
        mission_file=sup.plan.source,
        plan=o.plan_origin,
        gear_height_m=str(prof.airframe.gear_height_m),  # the ground below home, for `log audit`
        # the longest gap between state records (wall s) this run allows without a loop-stall
        # decision: the watchdog's limit plus the publisher's fallback and one period
        state_gap_limit_s=str(sup.state_gap_limit_s),
        control=m.vehicle.control,  # "pilot": `log audit` checks that no vehicle command went out
    )
    sup.log = FlightLogWriter(sup.log_path, info=info)
    stack.callback(_close_log, sup)
    sup._print(f"flight log: {sup.log_path}")

    natnet = None
    if sup.mocap_cfg is not None:
        from tiltx_mission.mocap.natnet import NatNetSource, flight_log_sink
        from tiltx_mission.mocap.natnet_client import NatNetClient
        from tiltx_mission.mocap.sim_bench import TipTap, tee_sink

        sup.mocap_tip = TipTap()  # the live tip track, for a closed-loop tip_target
        sink = tee_sink(flight_log_sink(sup.log), sup.mocap_tip.add)
        natnet = NatNetClient(sup.mocap_cfg)  # one client: the poses into the log, the vehicle's to PX4
        sup.mocap = NatNetSource(sup.mocap_cfg, sink, sup.clock.now, client=natnet)
        await asyncio.to_thread(natnet.start)  # UserError if Motive does not answer
        stack.callback(natnet.stop)
        sup._print(f"motion capture: NatNet from {sup.mocap_cfg.server_address} into /mocap/poses")
    elif _sim_mocap_wanted(sup):
        _start_sim_mocap(sup, stack)
    # external vision for a mocap mission: the NatNet above, or on the simulators a stand-in
    # fed from the simulated vehicle's ground truth (tiltx_mission.mocap.standin)
    from tiltx_mission.supervisor.vision_bringup import start_vision

    vision, truth_outputs, sim_params = await start_vision(sup, stack, natnet)
    _route_mavsdk_logs()
    # vehicle
    if o.simulated_vehicle:
        from tiltx_mission.vehicle.sim import SimVehicle

        port = _free_udp_port()
        sup.sim_vehicle = SimVehicle(
            outputs=[f"udpout://127.0.0.1:{port}", *o.sim_extra_outputs, *truth_outputs],
            params=sim_params,
            system_id=o.sim_system_id,
            time_scale=o.time_scale,
            gust_accel_m_s2=o.sim_gust_accel_m_s2,
            # PX4's 1 Hz heartbeat is 1 Hz of *its* time: under --time-scale it beats faster
            # (the simulator scales it; MAVSDK updates health and mode on each heartbeat)
            heartbeat_hz=1.0,
            stream_rate_scale=min(10.0, o.time_scale),
        )
        sup.sim_vehicle.start()
        stack.callback(sup.sim_vehicle.stop)
        url = f"udpin://127.0.0.1:{port}"
    else:
        assert o.vehicle_url is not None
        url = o.vehicle_url
    sup._print(f"vehicle: {'built-in simulated PX4 vehicle' if o.simulated_vehicle else url}")
    # our MAVLink system id is the vehicle's (a companion computer is part of its system)
    system_id = o.sim_system_id if o.simulated_vehicle else o.system_id
    sup.vehicle = GatedVehicle(
        await Vehicle.connect(
            url,
            timeout_s=15.0,
            clock=sup.clock,
            system_id=system_id,
            vision=vision,
            pilot_modes=sup.pilot.allowed_modes if sup.pilot is not None else (),
        ),
        sup.latch,
        sup.event,
    )
    stack.push_async_callback(sup.vehicle.close)
    sup.failsafe = FailsafeSequence(sup, sup.vehicle.for_failsafe())
    if sup.pilot is not None:  # piloted flight: the pilot has the vehicle from the start
        sup.latch.note_pilot_takeover("piloted flight: the pilot flies the vehicle, we send it no command")
        if o.sim_pilot:
            _start_sim_pilot(sup)
        elif o.simulated_vehicle and not o.sim_extra_outputs:
            sup._print(
                "pilot: this mission is piloted and nobody flies the simulated vehicle: add --sim-pilot "
                "(or fly it from a second MAVLink client on --sim-output)",
                err=True,
            )
    elif o.sim_pilot:
        raise UserError("--sim-pilot flies a piloted mission (vehicle.control: pilot); this one is autonomous")

    # servos
    if o.simulated_servos:
        from tiltx_mission.servo.sim import start_emulated_bus

        sup.emulated_bus = await stack.enter_async_context(
            start_emulated_bus(prof, time_scale=o.time_scale, wire_model=True)
        )
        bus = sup.emulated_bus
        sup._print(f"servos: built-in XL330 emulator on {sup.emulated_bus.emulator.port}")
    else:
        from tiltx_mission.servo.dynamixel import DynamixelBus

        assert o.servo_port is not None
        bus = DynamixelBus(o.servo_port, prof.servos)
        sup._print(f"servos: {o.servo_port}")
    # the run's worker process for the calibrated model's statics, shared by the controller's lines
    # and the closed-loop tip correction; closed after the controller (no process runs before its
    # first call or start())
    sup.solver_process = SolverProcess(prof)
    stack.callback(sup.solver_process.close)
    # the plan's model: its stowed configuration is computed (statics on a calibrated profile)
    model = sup.plan.arm_model if sup.plan.arm_model is not None else ArmModel(prof)
    sup.controller = ManipulatorController(
        bus, model, prof, clock=sup.clock, rate_hz=o.rate_hz, solver_process=sup.solver_process
    )
    sup.controller.on_fault = lambda _kind, _reason: sup.poke_safety()
    await sup.controller.configure()
    read = getattr(bus, "read_mode", None)
    if read is not None:
        how = "fast sync read" if read == "fast" else "sync read"
        sup._print(f"servo state read: {how} (read_mode {prof.servos.read_mode} in the profile)")
    stack.push_async_callback(_shutdown_controller, sup)
    await sup.controller.activate()

    # safety
    sup.monitor = SafetyMonitor(
        m.failsafe,
        hold_tolerance_m=m.vehicle.hold_tolerance_m,
        min_battery_percent=m.vehicle.min_battery_percent,
        piloted=sup.pilot is not None,
    )
    sup.watchdog = LoopWatchdog(timeout_s=m.failsafe.loop_stall_timeout_s, on_stall=sup._on_loop_stall)
    sup.watchdog.start()
    stack.callback(sup.watchdog.stop)

    # link for the dashboard
    if o.link:
        await _start_link(sup, stack)
    if o.foxglove is not None:
        await _start_foxglove(sup, stack)
    if corrects_on_worker(sup.plan, sup.mocap_tip):
        # a closed-loop tip target on the calibrated model: its worker is made while the mission
        # starts (niceness 19 from its initializer on), not at the step (≈ 1 s here before the
        # first correction: docs/pi_budget.md, fourth pass)
        sup.solver_process.start()


def _start_sim_pilot(sup: Supervisor) -> None:
    """``run --sim-pilot``: a simulated pilot flies the built-in simulated vehicle by the guidance
    (:mod:`tiltx_mission.vehicle.sim.pilot`); the supervisor runs its task."""
    from tiltx_mission.vehicle.sim.pilot import SimPilot

    if sup.sim_vehicle is None:
        raise UserError("--sim-pilot flies the built-in simulated vehicle: not with --vehicle")
    sup.sim_pilot = SimPilot(
        sup.sim_vehicle,
        guidance=lambda: sup.latest_guidance,
        clock=sup.clock,
        finished=lambda: sup.finished,
        seed=sup.opts.sim_pilot_seed,
    )
    sup._print("pilot: simulated pilot in POSCTL, flying by the guidance (run --sim-pilot)")


def _sim_mocap_wanted(sup: Supervisor) -> bool:
    """The emulated bench's motion capture (the physical arm, :mod:`tiltx_mission.mocap.sim_bench`):
    ``run --sim-mocap/--no-sim-mocap``; by default on for a bench mission on the simulators."""
    o = sup.opts
    on = o.sim_mocap
    sims = o.simulated_vehicle and o.simulated_servos
    if on and not sims:
        raise UserError(
            "--sim-mocap emulates the bench's motion capture: only on the simulators (no --vehicle/--servos)"
        )
    return (sims and sup.plan.mission.bench is not None) if on is None else on


def _start_sim_mocap(sup: Supervisor, stack: contextlib.AsyncExitStack) -> None:
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.mocap.sim_bench import EmulatedMotive, TipTap, log_batch_sink

    model = ArmModel(sup.plan.profile)
    tap = TipTap()

    def read_motors() -> np.ndarray | None:  # on the emulator's thread: one attribute read
        meas = None if sup.controller is None else sup.controller.measured
        if meas is None:
            return None
        return np.asarray(model.config_to_motors(meas.tilt_rad, meas.extension_m, meas.kappa_per_m, meas.phi_rad))

    write = log_batch_sink(sup.log)

    def sink(poses: Any) -> None:
        write(poses)
        tap.add_all(poses)

    sup.mocap_tip = tap
    sup.mocap = EmulatedMotive(sup.plan.profile, read_motors, sup.clock.now, sink, time_scale=sup.clock.scale)
    sup.mocap.start()
    stack.callback(sup.mocap.stop)  # (after the controller's shutdown, before the log closes)
    truth = sup.mocap.bench.truth
    sup._print(f"motion capture: emulated bench (physical arm of profile {truth.name}) into /mocap/poses")


async def _start_link(sup: Supervisor, stack: contextlib.AsyncExitStack) -> None:
    from tiltx_mission.link import DEFAULT_PORT, LinkServer

    o = sup.opts
    port = o.link_port if o.link_port is not None else DEFAULT_PORT

    def make(p: int) -> Any:
        return LinkServer(
            host=o.link_host,
            port=p,
            token_file=o.token_file,
            observer_token_file=o.observer_token_file,
            on_command=sup.handle_command,
            on_event=sup._on_link_event,
            clock=sup.clock.now,
            mission_name=sup.plan.mission.mission,
        )

    server = make(port)
    try:
        bound = await server.start()
    except OSError:
        if o.link_port is not None:
            raise UserError(f"--link-port {port}: cannot listen on {o.link_host}:{port} (in use?)") from None
        server = make(0)
        bound = await server.start()
    sup.link = server
    stack.push_async_callback(server.stop)
    sup._print(f"dashboard link: ws://{o.link_host}:{bound}  (tiltx-mission monitor ws://{o.link_host}:{bound})")


async def _start_foxglove(sup: Supervisor, stack: contextlib.AsyncExitStack) -> None:
    """The live Foxglove server (``run --foxglove``, docs/foxglove_live.md): the link's token files,
    its events into the run's events (the flight log)."""
    from tiltx_mission.foxglove_live import FoxgloveLiveServer, LiveFeed
    from tiltx_mission.messages import Event, EventLevel

    o = sup.opts
    assert o.foxglove is not None
    host, port = o.foxglove

    def on_event(level: str, kind: str, message: str, data: dict[str, Any]) -> None:
        sup._on_link_event(
            Event(
                t_s=sup.clock.now(), level=EventLevel(level), source="foxglove", kind=kind, message=message, data=data
            )
        )

    server = FoxgloveLiveServer(
        host,
        port,
        token_file=o.token_file,
        observer_token_file=o.observer_token_file,
        name=f"tiltx-mission {sup.plan.mission.mission}",
        on_event=on_event,
    )
    try:
        bound = await server.start()
    except OSError as exc:
        raise UserError(f"--foxglove {host}:{port}: cannot listen there ({exc.strerror or exc})") from None
    stack.push_async_callback(server.stop)
    sup.foxglove = LiveFeed(server, sup.plan.profile)
    shown = f"[{host}]" if ":" in host else host
    sup._print(f"Foxglove live: ws://{shown}:{bound}  (Foxglove: Open connection → Foxglove WebSocket)")


async def _shutdown_controller(sup: Supervisor) -> None:
    with contextlib.suppress(Exception):
        await asyncio.wait_for(sup.controller.deactivate(), 5.0)
    with contextlib.suppress(Exception):
        await asyncio.wait_for(sup.controller.close(), 5.0)


def _close_log(sup: Supervisor) -> None:
    if sup.log is not None:
        sup.log.close(
            outcome=sup.outcome.name.lower() if sup.outcome is not None else "unknown",
            exit_code=int(sup.outcome) if sup.outcome is not None else None,
        )
        sup._print(f"flight log written: {sup.log_path}")


_MAVSDK_LOGS_ROUTED = False


def _route_mavsdk_logs() -> None:
    """Send the MAVSDK core's log lines to Python logging (logger ``mavsdk``) instead of the
    terminal: the operator sees our progress lines; ``--debug`` shows MAVSDK's too."""
    global _MAVSDK_LOGS_ROUTED
    if _MAVSDK_LOGS_ROUTED:
        return
    import logging

    import mavsdk

    logger = logging.getLogger("mavsdk")
    levels = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        logger.log(levels.get(int(level), logging.INFO), "%s", message)
        return True  # suppress MAVSDK's own printing

    mavsdk.log_subscribe(handler)
    _MAVSDK_LOGS_ROUTED = True


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
