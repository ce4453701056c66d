"""The mission file format (YAML), as pydantic models.

A mission names its hardware profile, its vehicle settings, its failsafe policy and a list of
steps. Each step is a mapping with ``do: <kind>`` and the kind's fields; keys carry their unit
(``tilt_deg``, ``extension_mm``, ``duration_s``). Positions are PX4 local NED relative to home, in
metres (``*_ned_m``: north, east, down — down is negative above the ground); arm-frame points are
in the vehicle frame {U} (x forward, y left, z up; see :mod:`tiltx_mission.kinematics`) in mm.

Export the JSON schema with ``tiltx-mission schema mission`` for editor validation.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from tiltx_mission.messages import FlightMode
from tiltx_mission.supervisor.safety import FailsafePolicy
from tiltx_mission.vehicle.hold import HOLD_ACCURACY_M, PositioningSource

Vec3 = tuple[float, float, float]


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleSettings(_M):
    positioning: PositioningSource = Field(
        "gps",
        description="what PX4's position estimate rests on, which sets how close it can hold: 'gps' (typically "
        f"within {HOLD_ACCURACY_M['gps']} m; PX4 SITL's SIH is a GPS vehicle), 'rtk' (about {HOLD_ACCURACY_M['rtk']} m), "
        f"'mocap-vision' (motion capture or vision, about {HOLD_ACCURACY_M['mocap-vision']} m). `validate` warns when "
        "a hold or drift tolerance is tighter than the source allows",
    )
    takeoff_altitude_m: float = Field(2.5, gt=0.5, le=50, description="above home")
    hold_tolerance_m: float = Field(0.3, gt=0, le=5, description="stable hold: within this distance of the target")
    hold_max_speed_m_s: float = Field(0.25, gt=0, le=5, description="stable hold: slower than this")
    hold_stable_s: float = Field(2.0, ge=0, le=120, description="stable hold: for this long")
    min_battery_percent: float = Field(30, ge=0, le=100, description="preflight minimum and failsafe threshold")
    goto_timeout_s: float = Field(60, gt=0)
    min_altitude_m: float = Field(1.0, gt=0, description="lowest hover altitude above home the mission may use")
    control: Literal["autonomous", "pilot"] = Field(
        "autonomous",
        description="'autonomous': the mission flies the vehicle (arm, takeoff, goto, land); 'pilot': a pilot "
        "flies it with the RC in a mode of pilot_modes, the mission sends no vehicle command at all, guides the "
        "pilot to the hover point and moves only the arm (docs/piloted.md)",
    )
    pilot_modes: list[FlightMode] = Field(
        default_factory=lambda: [FlightMode.posctl],
        min_length=1,
        description="piloted flight: the flight modes the pilot may fly in while the mission runs (leaving them "
        "is a failsafe: the arm retracts)",
    )
    pilot_yaw_tolerance_deg: float = Field(
        10.0, gt=0, le=90, description="piloted flight: the guidance says HOLD HERE within this yaw error too"
    )


class Target(_M):
    """A point the tip must reach, e.g. the mouth of a conduit in a wall."""

    point_ned_m: Vec3
    direction_ned: Vec3 = Field(description="direction the tip travels into the target (into the wall)")
    standoff_mm: float = Field(20, ge=0, le=200, description="tip to target when the hover point is reached")
    depth_mm: float = Field(40, ge=0, description="how far the tip goes in past the target point")
    wall: bool = Field(True, description="the target lies on a wall (plane through the point, normal = -direction)")

    @model_validator(mode="after")
    def _dir(self) -> Target:
        n = sum(c * c for c in self.direction_ned) ** 0.5
        if n < 1e-6:
            raise ValueError("direction_ned must not be the zero vector")
        if abs(self.direction_ned[2]) / n > 0.2:
            raise ValueError("direction_ned must be nearly horizontal (the arm reaches it at tilt 90 deg)")
        return self


class Bench(_M):
    """A mission on a locked bench: the vehicle is never flown."""

    on_bench: Literal[True] = True
    throttle_method: Literal["operator_rc", "px4_motor_test"] = Field(
        "operator_rc",
        description="how propellers are spun for the downwash cases: 'operator_rc' asks the operator to set "
        "the throttle on their RC and confirm at each throttle step; 'px4_motor_test' sends PX4's "
        "MAV_CMD_ACTUATOR_TEST to each motor (PX4 needs COM_MOT_TEST_EN = 1 and runs it disarmed; "
        "it ends each test after 3 s, so it is renewed every second until the step's duration_s)",
    )


# ---------------------------------------------------------------- steps


class _Step(_M):
    label: str | None = Field(None, description="shown on the dashboard and in the log")
    timeout_s: float | None = Field(None, gt=0, description="step timeout (a default per kind applies)")


class Preflight(_Step):
    do: Literal["preflight"]


class Arm(_Step):
    do: Literal["arm"]


class Takeoff(_Step):
    do: Literal["takeoff"]
    altitude_m: float | None = Field(None, gt=0.5, le=50, description="default: vehicle.takeoff_altitude_m")


class Goto(_Step):
    do: Literal["goto"]
    north_m: float
    east_m: float
    down_m: float = Field(lt=0, description="negative: above home")
    yaw_deg: float = 0.0


class Approach(_Step):
    """Fly to the hover point computed so that the arm at tilt 90 deg reaches ``target``."""

    do: Literal["approach"]
    target: str


class Hold(_Step):
    do: Literal["hold"]
    tolerance_m: float | None = Field(None, gt=0)
    max_speed_m_s: float | None = Field(None, gt=0)
    stable_s: float | None = Field(None, ge=0)


class Tilt(_Step):
    do: Literal["tilt"]
    tilt_deg: float


class Extend(_Step):
    do: Literal["extend"]
    extension_mm: float


class Bend(_Step):
    do: Literal["bend"]
    kappa_per_m: float = Field(ge=0)
    phi_deg: float = 0.0


class TipTarget(_Step):
    """Move the tip to a point: ``point_u_mm`` in the vehicle frame {U}, or a named target."""

    do: Literal["tip_target"]
    point_u_mm: Vec3 | None = None
    target: str | None = None
    tilt_deg: float | None = Field(None, description="fix the tilt (default: IK policy)")
    closed_loop: bool = Field(
        False,
        description="correct the tip with live motion capture after the move: at most 5 iterations, "
        "until within 2 mm (tiltx_mission.mocap.tip_correction)",
    )

    @model_validator(mode="after")
    def _one(self) -> TipTarget:
        if (self.point_u_mm is None) == (self.target is None):
            raise ValueError("give exactly one of point_u_mm or target")
        return self


class Insert(_Step):
    """Move the tip along a straight line (the tip's axis, or a target's direction): extend while
    keeping the tip on the line, e.g. into a conduit."""

    do: Literal["insert"]
    distance_mm: float | None = Field(None, gt=0, description="default: the approach target's standoff + depth")
    target: str | None = None


class Retract(_Step):
    do: Literal["retract"]


class Stow(_Step):
    do: Literal["stow"]


class Dwell(_Step):
    do: Literal["dwell"]
    duration_s: float = Field(ge=0, le=3600)


class Confirm(_Step):
    do: Literal["confirm"]
    prompt: str


class Land(_Step):
    do: Literal["land"]


class ReturnToLaunch(_Step):
    do: Literal["return_to_launch"]


class SampleGrid(_Step):
    """Visit the paper's sample grid (slices x bend-plane angles every 30 deg) at one tilt and
    extension, holding each point; each held point is logged as a BenchSample with its labels."""

    do: Literal["sample_grid"]
    experiment: str
    condition: Literal["propellers_off", "free", "wall", "ground"] = "propellers_off"
    tilt_deg: float
    extension_mm: float
    slices: list[Annotated[int, Field(ge=1, le=4)]] = Field(default_factory=lambda: [1, 2, 3, 4])
    hold_point_s: float = Field(10, ge=0)
    repeat: int = Field(1, ge=1, description="repeat index label (use a repeat block for several)")
    throttle: float = Field(0.0, ge=0, le=1)


class Throttle(_Step):
    """Bench only: spin the propellers at a throttle (PX4 motor test, or ask the operator's RC)."""

    do: Literal["throttle"]
    throttle: float = Field(ge=0, le=1, description="0..1; 0 stops the motors")
    duration_s: float = Field(60, gt=0, le=600, description="motor test duration (PX4 stops after it)")


class AwaitPilot(_Step):
    """Piloted flight: wait for the pilot's vehicle to be ready — armed, in the air above
    ``vehicle.min_altitude_m``, in one of ``vehicle.pilot_modes``, with a position estimate."""

    do: Literal["await_pilot"]


class PilotHold(_Step):
    """Piloted flight: guide the pilot to the hover point of ``target`` (an approach target; the
    offset in the vehicle's own frame and the yaw error, HOLD HERE within tolerance), or without a
    target hold where the pilot is; done when the hover is stable by the hold rule."""

    do: Literal["pilot_hold"]
    target: str | None = None
    tolerance_m: float | None = Field(None, gt=0)
    max_speed_m_s: float | None = Field(None, gt=0)
    stable_s: float | None = Field(None, ge=0)


class AwaitLanding(_Step):
    """Piloted flight: the arm is stowed; wait for the pilot to land (on the ground, disarmed)."""

    do: Literal["await_landing"]


class Repeat(_Step):
    do: Literal["repeat"]
    times: int = Field(ge=1, le=1000)
    steps: list[Step]


Step = Annotated[
    Preflight
    | Arm
    | Takeoff
    | Goto
    | Approach
    | Hold
    | Tilt
    | Extend
    | Bend
    | TipTarget
    | Insert
    | Retract
    | Stow
    | Dwell
    | Confirm
    | Land
    | ReturnToLaunch
    | SampleGrid
    | Throttle
    | AwaitPilot
    | PilotHold
    | AwaitLanding
    | Repeat,
    Field(discriminator="do"),
]

MANIPULATOR_STEPS = frozenset({"tilt", "extend", "bend", "tip_target", "insert", "retract", "stow", "sample_grid"})
VEHICLE_FLIGHT_STEPS = frozenset({"arm", "takeoff", "goto", "approach", "hold", "land", "return_to_launch"})
VEHICLE_COMMAND_STEPS = frozenset(
    {"arm", "takeoff", "goto", "approach", "hold", "land", "return_to_launch", "throttle"}
)
"""Steps that command the vehicle (or, for hold, expect it to hold a point it was sent to): refused
in a piloted mission (``vehicle.control: pilot``)."""
PILOT_STEPS = frozenset({"await_pilot", "pilot_hold", "await_landing"})
"""Steps of piloted flight only."""


class Mission(_M):
    mission: str = Field(description="name")
    description: str = ""
    profile: str = Field("default", description="hardware profile: 'default' or a path relative to this file")
    flies: bool = Field(True, description="false: the vehicle stays on the ground or a bench")
    manipulate_on_ground: bool = Field(False, description="allow arm moves while landed (bench or ground tests)")
    bench: Bench | None = None
    vehicle: VehicleSettings = Field(default_factory=VehicleSettings)
    failsafe: FailsafePolicy = Field(default_factory=FailsafePolicy)
    targets: dict[str, Target] = Field(default_factory=dict)
    steps: list[Step] = Field(min_length=1)


Repeat.model_rebuild()
Mission.model_rebuild()
