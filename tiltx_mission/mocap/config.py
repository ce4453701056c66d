"""Which Motive rigid body is which paper frame, and how to reach Motive (YAML, pydantic).

Example (``mocap.yaml``)::

    up_axis: y            # Motive's up axis (streaming pane / CSV export): y (default) or z
    forward_axis: +x      # the vehicle's nose direction in Motive's world when the bodies were made
    u_axes: flu           # vehicle frame axes: flu (x fwd, y left, z up) or frd (PX4 body)
    server_address: 192.168.1.10
    local_address: 192.168.1.20
    use_multicast: true
    bodies:
      - {frame: U, name: TiltX_UAV, id: 1}
      - {frame: E, name: TiltX_EE, id: 5}
      - {frame: T, id: 4, offset_m: [0.0, 0.0, -0.012]}

A body is matched by ``id`` (NatNet streams ids; the CSV has both) or by ``name`` (needs the
NatNet data descriptions, which the client requests; always in the CSV).

The ``vision:`` block sets the vision bridge (:mod:`tiltx_mission.mocap.bridge`), which sends the
vehicle's body (frame ``vision.frame``, default U) to PX4 as external vision; every key has a
default (see :class:`VisionSettings`)::

    vision:
      max_range_m: 20       # a pose farther than this from Motive's origin is absurd: not sent
      lost_after_s: 0.1     # no good pose this long: tracking lost (PX4 is sent nothing)
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FrameName = Literal["U", "H", "B", "T", "E"]
AxisName = Literal["+x", "-x", "+y", "-y", "+z", "-z"]


class BodyMap(BaseModel):
    model_config = ConfigDict(extra="forbid")

    frame: FrameName
    id: int | None = Field(None, description="Motive rigid body (streaming) id")
    name: str | None = Field(None, description="Motive rigid body name")
    offset_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="origin of the paper frame in the rigid body's axes (pivot offset)"
    )
    q_body_frame: tuple[float, float, float, float] | None = Field(
        None,
        description="orientation (w,x,y,z) of the paper frame in the rigid body's axes; "
        "default: the axes change given by up_axis/forward_axis/u_axes",
    )

    @model_validator(mode="after")
    def _id_or_name(self) -> BodyMap:
        if self.id is None and self.name is None:
            raise ValueError("give the rigid body's id or name (or both)")
        return self


class VisionSettings(BaseModel):
    """The vision bridge: which body is the vehicle, what is a pose PX4 may have, the covariance."""

    model_config = ConfigDict(extra="forbid")

    frame: FrameName = Field("U", description="the paper frame whose rigid body is the vehicle (U: the UAV)")
    lost_after_s: float = Field(
        0.1, gt=0, le=2, description="no good pose of the vehicle this long (wall seconds): tracking lost"
    )
    max_range_m: float = Field(30.0, gt=0, le=1000, description="a position farther from Motive's origin is absurd")
    max_speed_m_s: float = Field(
        10.0, gt=0, le=100, description="a jump from the last sent pose faster than this is absurd (not sent)"
    )
    max_mean_error_m: float = Field(
        0.02, gt=0, le=1, description="a pose whose mean marker error is above this is not sent (tracking too poor)"
    )
    frozen_after_s: float = Field(
        1.0, gt=0, le=60, description="a pose bit-for-bit unchanged this long is a frozen stream: not sent"
    )
    position_std_min_m: float = Field(0.002, gt=0, le=1, description="position standard deviation floor (1 sigma)")
    attitude_std_min_rad: float = Field(0.005, gt=0, le=1, description="attitude standard deviation floor")
    marker_radius_m: float = Field(
        0.1, gt=0, le=2, description="the markers' distance from the body's centre: attitude sigma = error / this"
    )
    error_for_zero_quality_m: float = Field(
        0.01, gt=0, le=1, description="the mean marker error that gives quality 0 (100 at no error)"
    )
    message: Literal["vision_position_estimate", "odometry"] = Field(
        "vision_position_estimate",
        description="what goes to PX4: VISION_POSITION_ESTIMATE (a NED frame: EKF2 aligns its heading to it, "
        "the indoor case) or ODOMETRY in LOCAL_FRD (EKF2 leaves its heading unaligned and publishes no global "
        "position without another heading source, e.g. GNSS; see tiltx_mission.mocap.bridge)",
    )
    px4_global_origin_deg: tuple[float, float, float] | None = Field(
        (47.397742, 8.545594, 0.0),
        description="EKF2's global origin (latitude_deg, longitude_deg, altitude_m AMSL) sent to a PX4 with no "
        "global position at preflight (SET_GPS_GLOBAL_ORIGIN): a GPS-less EKF2 needs one for home and repositions; "
        "any point will do indoors (the mission's positions are local to it); default PX4 SITL's home at altitude 0: "
        "PX4's EKF2 (main and v1.16) resets its height to EV as if the EV height were AMSL "
        "(ev_height_control.cpp resetAltitudeTo(-measurement)), so with an origin altitude A every EV height reset "
        "(the bridge's reset counter after a tracking loss) puts PX4's local height A metres off and the vehicle "
        "climbs away (seen on SITL main with A = 488: a climb at 3 m/s); null: none sent",
    )

    @model_validator(mode="after")
    def _origin(self) -> VisionSettings:
        o = self.px4_global_origin_deg
        if o is not None and not (-90 <= o[0] <= 90 and -180 <= o[1] <= 180 and -500 <= o[2] <= 10_000):
            raise ValueError("px4_global_origin_deg: latitude -90..90, longitude -180..180, altitude -500..10000 m")
        return self


class MocapConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    up_axis: Literal["y", "z"] = "y"
    forward_axis: AxisName = "+x"
    u_axes: Literal["flu", "frd"] = "flu"
    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast_address: str = "239.255.42.99"
    command_port: int = Field(1510, ge=1, le=65535)
    data_port: int = Field(1511, ge=1, le=65535)
    use_multicast: bool = True
    bodies: list[BodyMap] = Field(
        default_factory=lambda: [
            BodyMap(frame="U", name="U"),
            BodyMap(frame="H", name="H"),
            BodyMap(frame="B", name="B"),
            BodyMap(frame="T", name="T"),
            BodyMap(frame="E", name="E"),
        ]
    )
    vision: VisionSettings = Field(default_factory=VisionSettings)

    @model_validator(mode="after")
    def _check(self) -> MocapConfig:
        up = self.up_axis
        if self.forward_axis[1] == up:
            raise ValueError(f"forward_axis {self.forward_axis} cannot be the up axis ({up})")
        frames = [b.frame for b in self.bodies]
        dup = sorted({f for f in frames if frames.count(f) > 1})
        if dup:
            raise ValueError(f"frame(s) {', '.join(dup)} mapped to more than one rigid body")
        return self

    def body_for(self, *, body_id: int | None = None, name: str | None = None) -> BodyMap | None:
        """The mapping of a rigid body, by id first, then by name."""
        if body_id is not None:
            for b in self.bodies:
                if b.id is not None and b.id == body_id:
                    return b
        if name is not None:
            for b in self.bodies:
                if b.name is not None and b.name == name:
                    return b
        return None

    def body_of(self, frame: str) -> BodyMap | None:
        """The rigid body mapped to a paper frame."""
        for b in self.bodies:
            if b.frame == frame:
                return b
        return None


def load_mocap_config(path: str | Path | None) -> MocapConfig:
    """The config from a YAML file (errors name file:line:col), or the defaults for ``None``."""
    if path is None:
        return MocapConfig()
    from tiltx_mission.yamlio import load_model

    return load_model(MocapConfig, path)
