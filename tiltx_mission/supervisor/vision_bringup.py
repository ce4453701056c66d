"""External vision at bring-up: what feeds PX4 the vehicle's pose on a ``mocap-vision`` mission.

* ``run --mocap-config FILE``: the run's NatNet client (the one that records ``/mocap/poses``)
  is also the vehicle's external-vision source: the config's ``vision.frame`` body (default
  {U}) goes to PX4 through the vehicle's :class:`~tiltx_mission.vehicle.vision.ExternalVision`.
* On the built-in simulated vehicle without a config: a motion-capture stand-in
  (:class:`~tiltx_mission.mocap.standin.GroundTruthMotive`) serves the simulated vehicle's ground
  truth (its HIL_STATE_QUATERNION, as PX4 SIH streams it) as NatNet on localhost, with mocap
  noise and latency, and the simulated vehicle is an indoor EV vehicle (:data:`SIM_EV_PARAMS`:
  EKF2 fuses external vision, no GPS). The default dry run of a mocap mission then flies through
  the bridge with no flag.
* A real vehicle without a config: no bridge (PX4 may get its vision elsewhere, e.g. MAVROS);
  preflight still checks what PX4 fuses.

Nothing here for a GPS mission or a bench mission.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tiltx_mission.mocap.natnet_client import NatNetClient
    from tiltx_mission.supervisor.supervisor import Supervisor

SIM_EV_PARAMS: dict[str, float] = {"EKF2_EV_CTRL": 11, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3}
"""The simulated vehicle as an indoor vehicle set up for motion capture (`mocap px4-params`)."""
STANDIN_RATE_HZ = 100.0
STANDIN_NOISE_M = 0.0005
STANDIN_LATENCY_S = 0.004


async def start_vision(
    sup: Supervisor, stack: contextlib.AsyncExitStack, natnet: NatNetClient | None
) -> tuple[Any, list[str], dict[str, float] | None]:
    """(the vehicle's vision source or None, extra outputs of the simulated vehicle, its EKF2
    parameters or None), everything started undone by ``stack``."""
    from tiltx_mission.mocap.config import MocapConfig
    from tiltx_mission.mocap.natnet_client import NatNetClient

    o, m = sup.opts, sup.plan.mission
    if not (m.flies and m.vehicle.positioning == "mocap-vision"):
        return None, [], None
    sim_params = dict(SIM_EV_PARAMS) if o.simulated_vehicle else None
    if natnet is not None:
        cfg = sup.mocap_cfg
        sup.px4_global_origin = cfg.vision.px4_global_origin_deg
        sup._print(f"external vision: {_body(cfg)} to PX4 (MAVSDK Mocap: {cfg.vision.message.upper()})")
        return (natnet, cfg), [], sim_params
    if not o.simulated_vehicle:
        sup._print(
            "external vision: no --mocap-config, so no bridge here: PX4 must get the vehicle's pose elsewhere "
            "(preflight checks that it fuses one)"
        )
        return None, [], None
    from tiltx_mission.mocap.standin import GroundTruthMotive

    base = MocapConfig(server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False)
    # the simulation runs time_scale times faster than the wall clock, and so do its poses
    settings = base.vision.model_copy(update={"max_speed_m_s": base.vision.max_speed_m_s * max(1.0, sup.clock.scale)})
    cfg = base.model_copy(update={"vision": settings})
    from tiltx_mission.vehicle.sim.vehicle import DEFAULT_HOME

    # the stand-in's world and the origin sent are the simulated vehicle's home (it anchors its
    # frame to the origin it is sent); PX4's EV height reset, which made the config's default
    # altitude 0 (mocap/config.py), is not the simulator's
    origin = DEFAULT_HOME
    # both its ports are any free ones, bound at once (not looked up and bound later: two runs on one
    # machine never share a port, and nothing else can take one meanwhile); the simulated vehicle is
    # told the truth port, the client the NatNet port
    motive = GroundTruthMotive(
        cfg, origin, truth_port=0, rate_hz=STANDIN_RATE_HZ, noise_m=STANDIN_NOISE_M,
        latency_s=STANDIN_LATENCY_S, command_port=0,
    )  # fmt: skip
    truth_port = motive.truth_port
    motive.start()
    stack.callback(motive.stop)
    cfg = cfg.model_copy(update={"command_port": motive.command_port})
    client = NatNetClient(cfg)
    await asyncio.to_thread(client.start, 5.0)
    stack.callback(client.stop)
    sup.mocap_standin = motive
    sup.px4_global_origin = origin
    sup._print(
        f"external vision: mocap stand-in (the simulated vehicle's ground truth as NatNet, {STANDIN_RATE_HZ:g} Hz, "
        f"{STANDIN_NOISE_M * 1e3:g} mm noise) → {_body(cfg)} to PX4"
    )
    return (client, cfg), [f"udpout://127.0.0.1:{truth_port}"], sim_params


def _body(cfg: Any) -> str:
    b = cfg.body_of(cfg.vision.frame)
    return f"rigid body {b.name if b.name is not None else f'id {b.id}'}"
