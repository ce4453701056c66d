"""Motion capture (OptiTrack Motive): ground-truth poses of the paper's frames {U},{H},{B},{T},{E}.

Two ways in, one result — :class:`~tiltx_mission.messages.MocapPose` records (flight-log topic
``/mocap/poses``):

* live, over NatNet from Motive's data stream (:mod:`tiltx_mission.mocap.natnet`, on the
  project's own client :mod:`tiltx_mission.mocap.natnet_client`);
* offline, from Motive's CSV export (:mod:`tiltx_mission.mocap.motive_csv`), aligned to the flight
  log's clock by a constant offset (:mod:`tiltx_mission.mocap.align`).

Frames and axes (the one place this is written down; tested in tests/mocap/test_frames.py)
--------------------------------------------------------------------------------------------
* Mocap world {M}: Motive's world. By default Motive is **y up** (x and z horizontal,
  right-handed); its streaming pane can send **z up** instead. The config says which
  (``up_axis``). A ``MocapPose`` keeps positions and orientations in {M} as Motive gave them.
* Rigid body axes: Motive gives each rigid body local axes equal to the world axes at the moment
  the body was created (its pivot). We assume the bodies were created with the arm straight down
  (tilt 0, no bend) and the vehicle's nose pointing along {M}'s ``forward_axis`` (default ``+x``):
  then each paper frame has the same orientation as its rigid body up to a fixed axes change.
* Vehicle frames: {U} (and {H},{B},{T},{E} at the zero configuration) are **x forward, y left,
  z up** (FLU), as the kinematics uses. ``u_axes: frd`` gives PX4's body FRD instead.
  For Motive y-up and nose along +x the axes change is ``x_U = x_M, y_U = −z_M, z_U = y_M``,
  i.e. the frame is the body rotated by −90° about its x axis (``R_bf = R_x(−90°)``).
* A ``MocapPose`` is the pose of the *paper's frame*, not of the raw rigid body: ingestion applies
  ``T_Mf = T_Mb · T_bf`` with ``T_bf`` the axes change above plus an optional per-body pivot
  offset and rotation (config). The analysis then uses ``T_UE = T_MU⁻¹ · T_ME``, which does not
  depend on how {M} itself is oriented — so the y-up world needs no conversion for the metrics;
  :func:`~tiltx_mission.mocap.frames.world_to_z_up` is there for plots in the world.

The vehicle's own body also goes to PX4 as external vision: :mod:`tiltx_mission.mocap.bridge`
(PX4's frames: local FRD earth frame with x along ``forward_axis``, body FRD; docs/mocap.md).

Time: ``MocapPose.t_s`` is on the flight log's clock (the supervisor's ``t_s``). Live poses are
stamped with the supervisor clock when the frame arrives (a few ms of network latency). CSV poses
carry Motive's take time plus an offset, given or estimated (see :mod:`tiltx_mission.mocap.align`).
"""

from tiltx_mission.mocap.config import BodyMap, MocapConfig, load_mocap_config
from tiltx_mission.mocap.frames import body_to_frame, frame_axes_in_mocap, world_to_z_up

__all__ = [
    "BodyMap",
    "MocapConfig",
    "body_to_frame",
    "frame_axes_in_mocap",
    "load_mocap_config",
    "world_to_z_up",
]
