"""Fixtures for the vehicle tests: a connected :class:`Vehicle` plus a fault injector.

The Vehicle-interface tests only talk to ``rig.vehicle`` and ``rig.faults`` (a
:class:`FaultInjector`), so the same tests can run against the built-in simulated vehicle
("sim", always) and against real PX4 SITL ("sitl", marked ``sitl``) through the harness in
``tests/sitl/`` (``px4_rig``), which implements the same :class:`FaultInjector` with PX4's failure
injection and a second MAVLink client on the ground-station port for the pilot's mode switch. The
"sitl" variant skips, saying how to enable it, unless ``PX4_SITL_DIR`` points at a PX4 build.

Every rig gets its own UDP port and its own vehicle system id (two MAVSDK instances must never
share a udpin port).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import socket
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import pytest

from tiltx_mission.clock import ScaledClock
from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle import Vehicle, VehicleLinkError
from tiltx_mission.vehicle.hold import HOLD_ACCURACY_M
from tiltx_mission.vehicle.sim import SimVehicle

TIME_SCALE = 8.0
"""Simulated seconds per wall second in these tests (PX4 SITL runs at its own speed factor)."""

HEARTBEAT_HZ = 1.0
"""The simulator's heartbeat rate in its own time, PX4's 1 Hz (at TIME_SCALE 8: 8 a wall second,
as PX4 at that speed factor)."""

_sysids = itertools.count(2 + os.getpid() % 100)


def next_system_id() -> int:
    return 2 + next(_sysids) % 250


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class FaultInjector(Protocol):
    """What a test may do to the vehicle behind the link."""

    def deny_arm(self, deny: bool = True) -> None: ...
    def gps_loss(self, for_s: float | None = None) -> None: ...
    def gps_restore(self) -> None: ...
    def set_battery(self, remaining: float) -> float:
        """Make the vehicle report ``remaining`` (0..1), or the nearest level it can simulate
        now; returns the level it will report."""
        ...

    def drop_link(self, wall_s: float) -> None: ...
    def set_param(self, name: str, value: float) -> None: ...
    def pilot_mode(self, mode: FlightMode) -> None: ...
    def ack_delay(self, wall_s: float) -> None: ...
    def drop_acks(self) -> None: ...
    def restore_acks(self) -> None: ...


class SimFaults:
    """:class:`FaultInjector` for the built-in simulated vehicle."""

    def __init__(self, sim: SimVehicle) -> None:
        self.sim = sim

    def deny_arm(self, deny: bool = True) -> None:
        self.sim.deny_arm(deny)

    def gps_loss(self, for_s: float | None = None) -> None:
        self.sim.set_gps(False, for_s)

    def gps_restore(self) -> None:
        self.sim.set_gps(True)

    def set_battery(self, remaining: float) -> float:
        self.sim.set_battery(remaining)
        return remaining

    def drop_link(self, wall_s: float) -> None:
        self.sim.drop_link(wall_s)

    def set_param(self, name: str, value: float) -> None:
        self.sim.set_param(name, value)

    def pilot_mode(self, mode: FlightMode) -> None:
        self.sim.pilot_set_mode(mode)

    def ack_delay(self, wall_s: float) -> None:
        self.sim.set_ack_delay(wall_s)

    def drop_acks(self) -> None:
        self.sim.drop_acks(None)

    def restore_acks(self) -> None:
        self.sim.restore_acks()


@dataclass
class Rig:
    kind: str  # "sim" | "sitl"
    vehicle: Vehicle
    faults: FaultInjector
    time_scale: float
    sim: SimVehicle | None = None
    hold_accuracy_m: float = 0.0
    """How close the vehicle can hold by its positioning source (HOLD_ACCURACY_M): 0 for the
    simulated vehicle (it knows its position), a GPS vehicle's for PX4 SITL's SIH."""


async def make_sim_rig(**sim_kwargs: Any) -> tuple[SimVehicle, Vehicle]:
    """Start a simulated vehicle on a fresh port and connect a Vehicle to it. A port found free
    can be taken before MAVSDK binds it (even by the simulator's own ephemeral socket): then
    retry on another."""
    params = {"COM_DISARM_PRFLT": 30.0}  # slack for a loaded machine between arm and takeoff
    params.update(sim_kwargs.pop("params", None) or {})
    time_scale = float(sim_kwargs.pop("time_scale", TIME_SCALE))
    for attempt in range(5):
        port = free_port()
        sim = SimVehicle(
            [f"udpout://127.0.0.1:{port}"],
            system_id=next_system_id(),
            time_scale=time_scale,
            params=params,
            heartbeat_hz=HEARTBEAT_HZ,
            **sim_kwargs,
        )
        sim.start()
        try:
            vehicle = await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=15.0, clock=ScaledClock(time_scale))
        except VehicleLinkError as exc:
            sim.stop()
            if "BIND_ERROR" in str(exc) and attempt < 4:
                continue
            raise
        except BaseException:
            sim.stop()
            raise
        return sim, vehicle
    raise AssertionError("unreachable")


@pytest.fixture(params=["sim", pytest.param("sitl", marks=pytest.mark.sitl)])
async def rig(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[Rig]:
    if request.param == "sitl":
        # real PX4 SITL through the harness of tests/sitl (skips with how-to when PX4_SITL_DIR is unset)
        sys.path.insert(0, str(Path(__file__).parents[1] / "sitl"))
        from px4sitl import px4_rig, require_build

        async with px4_rig(require_build(), tmp_path / "px4") as (vehicle, faults, px4):
            yield Rig("sitl", vehicle, faults, px4.speed, hold_accuracy_m=HOLD_ACCURACY_M["gps"])
        return
    async with _sim_rig() as r:
        yield r


@pytest.fixture
async def sim_rig() -> AsyncIterator[Rig]:
    """Sim-only rig, for tests that look behind the link (ground truth, disturbances)."""
    async with _sim_rig() as r:
        yield r


@contextlib.asynccontextmanager
async def _sim_rig() -> AsyncIterator[Rig]:
    sim, vehicle = await make_sim_rig()
    try:
        yield Rig("sim", vehicle, SimFaults(sim), sim.time_scale, sim)
    finally:
        await vehicle.close()
        sim.stop()
