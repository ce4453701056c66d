"""tiltx-mission: flight-test orchestration for the Tilt-X continuum aerial manipulator.

Units: SI inside the code (metres, radians, seconds, amperes, volts, degrees Celsius for
temperature); human units (mm, deg) only at the edges, always with the unit in the name.
Frames: see :mod:`tiltx_mission.kinematics` (the paper's {U},{H},{B},{T},{E}; PX4 body FRD and
local NED).
"""

__version__ = "0.1.0"
