"""The built-in PX4-like simulated vehicle (pymavlink), flown by the real MAVSDK core over UDP.

``SimVehicle(outputs=["udpout://127.0.0.1:14540"], system_id=1, time_scale=1.0).start()`` runs
it in a thread; ``tiltx-mission sim-vehicle`` runs it on its own. See :mod:`.vehicle` for what
it simulates and :mod:`.faults` for the faults it can be given.
"""

from tiltx_mission.vehicle.sim.faults import FAULT_KINDS, VehicleFault, fault_help
from tiltx_mission.vehicle.sim.vehicle import DEFAULT_HOME, DEFAULT_PARAMS, SimVehicle

__all__ = ["DEFAULT_HOME", "DEFAULT_PARAMS", "FAULT_KINDS", "SimVehicle", "VehicleFault", "fault_help"]
