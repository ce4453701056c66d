"""The vehicle: PX4 through MAVSDK (:class:`Vehicle`), a pure hold check (:class:`HoldMonitor`)
and, in :mod:`tiltx_mission.vehicle.sim`, a PX4-like simulated vehicle.

See :mod:`tiltx_mission.vehicle.link` for the conventions (frames, hold strategy, whose mode
change, timeouts, events). Importing this package does not load MAVSDK; ``Vehicle.connect`` does.
"""

from tiltx_mission.vehicle.errors import NotReady, VehicleCommandDenied, VehicleError, VehicleLinkError, VehicleTimeout
from tiltx_mission.vehicle.hold import HoldMonitor
from tiltx_mission.vehicle.link import Vehicle, check_system_id, check_url

__all__ = [
    "HoldMonitor",
    "NotReady",
    "Vehicle",
    "VehicleCommandDenied",
    "VehicleError",
    "VehicleLinkError",
    "VehicleTimeout",
    "check_system_id",
    "check_url",
]
