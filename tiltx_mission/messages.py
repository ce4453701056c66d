"""Messages between the parts: supervisor → dashboard, and the flight log's channels.

These pydantic models are the one source of truth for what is published live (WebSocket link)
and what is written to the MCAP flight log (one JSON-schema channel per model). All values are
SI with the unit in the field name; positions in PX4 local NED (``*_ned_m``) relative to home,
or in the vehicle frame {U} (``*_u_m``): x forward, y left, z up, the paper's frame; PX4's body
FRD is diag(1, -1, -1) of it (see :mod:`tiltx_mission.kinematics`).

Times: ``t_s`` is the supervisor's clock in seconds (monotonic, from the start of the run; with
``--time-scale`` it is simulated time). ``wall_time_s`` is Unix time where it matters.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
"""Quaternion (w, x, y, z), Hamilton convention, rotating the child frame into the parent."""


class Msg(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FlightMode(StrEnum):
    """PX4 flight modes as MAVSDK names them (``telemetry.FlightMode``)."""

    unknown = "UNKNOWN"
    ready = "READY"
    takeoff = "TAKEOFF"
    hold = "HOLD"
    mission = "MISSION"
    return_to_launch = "RETURN_TO_LAUNCH"
    land = "LAND"
    offboard = "OFFBOARD"
    follow_me = "FOLLOW_ME"
    manual = "MANUAL"
    altctl = "ALTCTL"
    posctl = "POSCTL"
    acro = "ACRO"
    stabilized = "STABILIZED"
    rattitude = "RATTITUDE"


class VisionStatus(Msg):
    """The mocap bridge (the vehicle's external vision to PX4, issue #24) at a state record."""

    state: str = Field(description="waiting (no pose yet), tracking (sending PX4 the pose), lost (sending nothing)")
    reason: str = ""
    rate_hz: float = Field(0.0, description="poses sent to PX4 in the last second")
    latency_ms_p50: float | None = Field(None, description="capture to sent (Motive's latency + ours), last second")
    latency_ms_max: float | None = None
    sent: int = 0
    refused: int = Field(0, description="frames refused by the gate so far (NaN, jumps, frozen, wrong body ...)")


class VehicleState(Msg):
    t_s: float
    connected: bool = False
    heartbeat_age_s: float | None = None
    armed: bool = False
    in_air: bool = False
    landed_state: str = "UNKNOWN"
    flight_mode: FlightMode = FlightMode.unknown
    position_ned_m: Vec3 | None = None
    velocity_ned_m_s: Vec3 | None = None
    attitude_q: Quat | None = None
    yaw_rad: float | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    absolute_altitude_m: float | None = None
    relative_altitude_m: float | None = None
    home_set: bool = False
    battery_remaining: float | None = Field(None, description="0..1")
    battery_voltage_v: float | None = None
    gps_fix_type: str | None = None
    gps_satellites: int | None = None
    health_global_position_ok: bool = False
    health_local_position_ok: bool = False
    health_home_position_ok: bool = False
    health_armable: bool = False
    last_status_text: str | None = None
    vision: VisionStatus | None = Field(None, description="the mocap bridge, when the vehicle has one")


class ServoState(Msg):
    role: str
    id: int
    online: bool = True
    position_rad: float | None = None
    velocity_rad_s: float | None = None
    current_a: float | None = None
    temperature_c: float | None = None
    voltage_v: float | None = None
    hardware_error: int = Field(0, description="Hardware Error Status (70) bits")
    alert: bool = False
    moving: bool = False
    torque_enabled: bool | None = None
    goal_position_rad: float | None = None


class ArmConfig(Msg):
    """A configuration of the arm (the paper's configuration space, ℓ = L fixed)."""

    tilt_rad: float
    extension_m: float
    kappa_per_m: float
    phi_rad: float


class MoveStatus(StrEnum):
    idle = "idle"
    moving = "moving"
    paused = "paused"
    holding = "holding"
    fault = "fault"
    disabled = "disabled"


class ManipulatorState(Msg):
    t_s: float
    status: MoveStatus = MoveStatus.disabled
    move: str | None = Field(None, description="name of the current move, e.g. 'tilt', 'insert'")
    move_progress: float | None = Field(None, description="0..1")
    commanded: ArmConfig | None = None
    measured: ArmConfig | None = None
    measured_t_s: float | None = Field(
        None,
        description="clock time at which the servos were read for measured, the tip and servos: the last servo "
        "tick whose reply came in (the ticks go to the bus in batches of up to 0.1 s, so up to that before t_s)",
    )
    tip_position_u_m: Vec3 | None = Field(None, description="tip {E} in {U} from FK of measured angles")
    tip_q_u: Quat | None = None
    tip_position_ned_m: Vec3 | None = None
    tracking_error_rad: float | None = Field(None, description="largest motor-angle error, commanded - measured")
    fault: str | None = None
    fault_kind: str | None = Field(None, description="missing, hardware, bus, tracking, limit or internal")
    servos: list[ServoState] = Field(default_factory=list)
    stowed: bool = False


class StepStatus(StrEnum):
    pending = "pending"
    running = "running"
    waiting = "waiting"  # for operator confirmation
    done = "done"
    failed = "failed"
    skipped = "skipped"
    aborted = "aborted"


class StepInfo(Msg):
    index: int
    kind: str
    label: str
    status: StepStatus = StepStatus.pending
    started_s: float | None = None
    ended_s: float | None = None
    estimate_s: float | None = None


class RunState(StrEnum):
    starting = "starting"
    running = "running"
    paused = "paused"
    waiting_confirm = "waiting_confirm"
    failsafe = "failsafe"
    completed = "completed"
    aborted = "aborted"
    failed = "failed"


class MissionProgress(Msg):
    t_s: float
    mission: str
    state: RunState
    steps: list[StepInfo] = Field(default_factory=list)
    current: int | None = None
    elapsed_s: float = 0.0
    estimate_total_s: float | None = None
    prompt: str | None = Field(None, description="operator prompt while a step waits for confirmation")
    hold_target_ned_m: Vec3 | None = None
    hold_distance_m: float | None = None
    wall: dict[str, Any] | None = Field(
        None,
        description="wall/target geometry for the dashboard drawing, written by the approach step: "
        "target_ned_m, direction_ned, hover_ned_m, yaw_rad, clearance_m",
    )


class EventLevel(StrEnum):
    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"
    critical = "critical"


class Event(Msg):
    t_s: float
    level: EventLevel = EventLevel.info
    source: str = Field(description="vehicle, manipulator, servo, mission, safety, operator, link, supervisor")
    kind: str = Field(description="short machine-readable name, e.g. 'mode_changed_externally'")
    message: str
    data: dict[str, Any] = Field(default_factory=dict)


class SafetyAction(StrEnum):
    none = "none"
    pause_mission = "pause_mission"
    retract_arm = "retract_arm"
    hold = "hold"
    return_to_launch = "return_to_launch"
    land = "land"
    stop_arm = "stop_arm"  # hold the last safe goal, no further motion
    arm_power_off = "arm_power_off"  # servo torque off (on the ground, or in the air only if the policy allows)


class SafetyDecision(Msg):
    t_s: float
    rule: str
    reason: str
    actions: list[SafetyAction]
    severity: EventLevel = EventLevel.critical


class CommandKind(StrEnum):
    pause = "pause"
    resume = "resume"
    abort = "abort"
    confirm = "confirm"


class OperatorCommand(Msg):
    t_s: float | None = None
    command: CommandKind
    operator: str = "local"
    step: int | None = Field(None, ge=0, lt=2**31, description="for confirm: the step being confirmed (its index)")


class CommandReply(Msg):
    command: CommandKind
    accepted: bool
    reason: str = ""


class GuidanceCue(StrEnum):
    """What the guidance tells the pilot now (piloted flight, docs/piloted.md)."""

    take_off = "take_off"  # waiting for the pilot's vehicle: arm, take off in an allowed mode, hover
    fly_to = "fly_to"  # fly to the hover point by the offsets
    hold_here = "hold_here"  # within tolerance (position and yaw): hold here
    hold = "hold"  # hold where you are (no target point)
    land = "land"  # the arm is stowed (mission end) or a failsafe retracted it: land


class PilotGuidance(Msg):
    """The guidance to the pilot (flight-log channel ``/pilot/guidance``, and the state on the
    link): the offset from the vehicle to the hover point in the vehicle's own frame (body FRD,
    yaw only: forward, right, down, m) and the yaw error (rad, positive: turn right, clockwise
    seen from above), with what to do (``cue``) and the text a display shows large."""

    t_s: float
    cue: GuidanceCue
    text: str = Field(description="the line a display shows in large type, e.g. 'HOLD HERE', 'FORWARD 0.42 m'")
    message: str | None = Field(None, description="a loud message to the pilot (a failsafe: why the arm retracted)")
    target: str | None = None
    hover_ned_m: Vec3 | None = None
    yaw_target_rad: float | None = None
    forward_m: float | None = None
    right_m: float | None = None
    down_m: float | None = None
    yaw_error_rad: float | None = None
    distance_m: float | None = None
    within_tolerance: bool = False
    tolerance_m: float = 0.0
    yaw_tolerance_rad: float = 0.0
    held_s: float = Field(0.0, description="how long the hover has been stable by the hold rule")
    stable_s: float = Field(0.0, description="how long the hold rule asks for")
    flight_mode: FlightMode = FlightMode.unknown


# --- The envelope used on the live link (and nothing else): one JSON object per message. ---


class StateMsg(Msg):
    type: Literal["state"] = "state"
    vehicle: VehicleState | None = None
    manipulator: ManipulatorState | None = None
    mission: MissionProgress | None = None
    guidance: PilotGuidance | None = None  # piloted flight only


class EventMsg(Msg):
    type: Literal["event"] = "event"
    event: Event


class SafetyMsg(Msg):
    type: Literal["safety"] = "safety"
    decision: SafetyDecision


class CommandMsg(Msg):
    type: Literal["command"] = "command"
    command: OperatorCommand


class ReplyMsg(Msg):
    type: Literal["reply"] = "reply"
    reply: CommandReply


class HelloMsg(Msg):
    """First message of the server to a client: who it is and what the client may do."""

    type: Literal["hello"] = "hello"
    server: str = "tiltx-mission"
    version: str
    role: Literal["operator", "observer"]
    mission: str | None = None


class RunEnded(Msg):
    """The last message of the server to a client when the supervisor closes its link on purpose:
    the run is over. After it the server closes the connection with code 4000 (``RUN_ENDED_CLOSE_CODE``
    in :mod:`tiltx_mission.link.server`), so that a dashboard says "mission ended", not "link lost"."""

    type: Literal["run_ended"] = "run_ended"
    mission: str | None = None
    outcome: str = Field(
        description="how the run ended: completed, aborted, failsafe, step_failed, setup_error, internal_error "
        "(the run's exit code name), or unknown"
    )
    exit_code: int | None = None
    reason: str = ""
    log_path: str | None = Field(None, description="the run's flight log, as the supervisor's host names it")
    t_s: float | None = None


LinkMessage = Annotated[
    StateMsg | EventMsg | SafetyMsg | CommandMsg | ReplyMsg | HelloMsg | RunEnded, Field(discriminator="type")
]


class ServoStates(Msg):
    """All five servos from one read transaction (flight-log channel ``/servo/states``)."""

    t_s: float
    servos: list[ServoState]


class BenchSample(Msg):
    """One held sample point of a bench or flight experiment, with the labels the analysis groups
    by (flight-log channel ``/bench/samples``). Written when the hold of the point ends."""

    t_start_s: float
    t_end_s: float
    experiment: str = Field(description="e.g. 'exp1', 'exp2', 'flight1'")
    condition: str = Field("propellers_off", description="propellers_off, free, wall, ground")
    slice: int
    point_id: str = Field(description="P1, P2, ... as in the paper's figures")
    repeat: int
    tilt_deg: float
    extension_mm: float
    throttle: float = Field(0.0, description="0..1")
    commanded: ArmConfig
    model_tip_position_u_m: Vec3
    model_tip_q_u: Quat
    tendon_deltas_m: tuple[float, float, float] | None = None


class MocapPose(Msg):
    """A ground-truth pose of one of the paper's frames from motion capture (``/mocap/poses``).

    ``frame`` is U, H, B, T or E; the pose is in the mocap world frame (Motive: y up unless the
    source says otherwise, see :mod:`tiltx_mission.mocap`)."""

    t_s: float
    frame: Literal["U", "H", "B", "T", "E"]
    position_m: Vec3
    q: Quat
    tracking_valid: bool = True
    source: str = "natnet"


TOPICS: dict[str, type[Msg]] = {
    "/vehicle/state": VehicleState,
    "/manipulator/state": ManipulatorState,
    "/servo/states": ServoStates,
    "/mission/progress": MissionProgress,
    "/mission/events": Event,
    "/safety/decisions": SafetyDecision,
    "/operator/commands": OperatorCommand,
    "/bench/samples": BenchSample,
    "/mocap/poses": MocapPose,
    "/pilot/guidance": PilotGuidance,
}
"""Flight-log channels (MCAP, message encoding ``json``, schema encoding ``jsonschema``)."""
