"""The Tilt-X hardware profile: one pydantic model, one YAML file per build.

The file is an edge of the program, so its fields carry human units in their names
(``extension_max_mm``, ``tilt_max_deg``); the ``*_m`` / ``*_rad`` properties give the SI values
that everything inside the code uses. Values that the paper does not give are placeholders: the
shipped default profile (``profiles/tiltx_paper.yaml``) marks each of them ``# PLACEHOLDER``; measure
them on your build and make a profile of your own (``--profile FILE``).

Servo roles (the paper's actuators): ``tendon1..3`` = q1..q3 (tendon spools), ``tilt`` = q4 (worm
gear to the hinge), ``telescope`` = q5 (spur pair to the leadscrew). Bus order everywhere is
``SERVO_ROLES``.
"""

from __future__ import annotations

import math
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from tiltx_mission.yamlio import load_model

SERVO_ROLES: tuple[str, ...] = ("tendon1", "tendon2", "tendon3", "tilt", "telescope")
ReadMode = Literal["auto", "sync", "fast"]
"""How the servo bus reads the state each cycle (``Servos.read_mode``)."""
"""Bus order of the five servos: q1, q2, q3 (tendons), q4 (tilt), q5 (telescope)."""

DEFAULT_PROFILE_NAME = "tiltx_paper.yaml"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TiltPulley(_Model):
    """Cable-1 path through pulley 2 (eq TiltPulley_CableLength), in the hinge's x–z plane.

    Pulley 1 centre c1 = (x1, y1) is fixed on the hub; pulley 2 centre c2(α) = (r sin α, -r cos α)
    turns with the tilt. C_tilt(α) = ‖c2(α) − c1‖."""

    pulley1_x_mm: float
    pulley1_y_mm: float
    pulley2_radius_mm: float = Field(gt=0)

    @property
    def c1_m(self) -> tuple[float, float]:
        return (self.pulley1_x_mm / 1000.0, self.pulley1_y_mm / 1000.0)

    @property
    def r_m(self) -> float:
        return self.pulley2_radius_mm / 1000.0


class HingeOffset(_Model):
    """{U}→{H}: T_UH = T_x(H_x) · T_y(H_y) · T_z(−H_z) (eq UAVtoHinge), no rotation."""

    x_mm: float
    y_mm: float
    z_mm: float

    @property
    def m(self) -> tuple[float, float, float]:
        return (self.x_mm / 1000.0, self.y_mm / 1000.0, self.z_mm / 1000.0)


class Geometry(_Model):
    telescope_fixed_length_mm: float = Field(gt=0, description="s: fixed {B}→{T} offset")
    extension_min_mm: float = Field(ge=0)
    extension_max_mm: float = Field(gt=0)
    tilt_min_deg: float = Field(ge=-10, le=100)
    tilt_max_deg: float = Field(ge=-10, le=100)
    section_length_mm: float = Field(gt=0, description="L: arc length of the continuum section")
    section_diameter_mm: float = Field(gt=0)
    cable_offset_mm: float = Field(gt=0, description="d: cable distance from the backbone")
    cable_angles_deg: tuple[float, float, float] = Field(
        description="angle of each cable about the section's z axis, from the section-base x axis"
    )
    tilt_pulley: TiltPulley
    hinge_offset: HingeOffset
    stow_tilt_deg: float | None = Field(
        None,
        description=(
            "the stowed arm's tilt (retracted, straight); unset: tilt_min_deg when the tip then "
            "clears the ground on the landing gear (airframe.gear_height_mm, "
            "min_ground_clearance_mm), else the smallest tilt that does (kinematics.ArmModel.stowed)"
        ),
    )

    @model_validator(mode="after")
    def _check(self) -> Geometry:
        if self.extension_min_mm > self.extension_max_mm:
            raise ValueError(
                f"extension_min_mm ({self.extension_min_mm}) is above extension_max_mm ({self.extension_max_mm})"
            )
        if self.tilt_min_deg > self.tilt_max_deg:
            raise ValueError(f"tilt_min_deg ({self.tilt_min_deg}) is above tilt_max_deg ({self.tilt_max_deg})")
        if self.stow_tilt_deg is not None and not self.tilt_min_deg <= self.stow_tilt_deg <= self.tilt_max_deg:
            raise ValueError(
                f"stow_tilt_deg ({self.stow_tilt_deg:g}) is outside the tilt range "
                f"[{self.tilt_min_deg:g}, {self.tilt_max_deg:g}] deg"
            )
        if 2 * self.cable_offset_mm > self.section_diameter_mm:
            raise ValueError(
                f"cable_offset_mm ({self.cable_offset_mm}) puts the cables outside the section "
                f"(diameter {self.section_diameter_mm} mm)"
            )
        return self

    @property
    def s_m(self) -> float:
        return self.telescope_fixed_length_mm / 1000.0

    @property
    def extension_range_m(self) -> tuple[float, float]:
        return (self.extension_min_mm / 1000.0, self.extension_max_mm / 1000.0)

    @property
    def tilt_range_rad(self) -> tuple[float, float]:
        return (math.radians(self.tilt_min_deg), math.radians(self.tilt_max_deg))

    @property
    def section_length_m(self) -> float:
        return self.section_length_mm / 1000.0

    @property
    def cable_offset_m(self) -> float:
        return self.cable_offset_mm / 1000.0

    @property
    def cable_angles_rad(self) -> tuple[float, float, float]:
        a = self.cable_angles_deg
        return (math.radians(a[0]), math.radians(a[1]), math.radians(a[2]))


class Drives(_Model):
    worm_ratio: float = Field(gt=0, description="N_w: motor turns per hinge turn (single-start worm)")
    spur_ratio: float = Field(gt=0, description="N_t: leadscrew turns per motor turn")
    leadscrew_pitch_mm: float = Field(gt=0, description="P: travel per leadscrew turn")
    spool_radius_mm: tuple[float, float, float] = Field(description="r_c-motor_i of tendon spools 1..3")
    tilt_sign: Literal[1, -1] = Field(1, description="+1 if a positive q4 raises the tilt angle")
    telescope_sign: Literal[1, -1] = Field(1, description="+1 if a positive q5 extends the telescope")

    @model_validator(mode="after")
    def _check(self) -> Drives:
        for i, r in enumerate(self.spool_radius_mm):
            if r <= 0:
                raise ValueError(f"spool_radius_mm[{i}] must be positive (got {r})")
        return self

    @property
    def leadscrew_pitch_m(self) -> float:
        return self.leadscrew_pitch_mm / 1000.0

    @property
    def spool_radius_m(self) -> tuple[float, float, float]:
        r = self.spool_radius_mm
        return (r[0] / 1000.0, r[1] / 1000.0, r[2] / 1000.0)


class OperatingMode(StrEnum):
    """Dynamixel Operating Mode (address 11) by name."""

    position = "position"  # 3
    extended_position = "extended_position"  # 4
    current_based_position = "current_based_position"  # 5

    @property
    def register_value(self) -> int:
        return {"position": 3, "extended_position": 4, "current_based_position": 5}[self.value]


class ServoAxis(_Model):
    id: int = Field(ge=0, le=252)
    mode: OperatingMode
    zero_offset_ticks: int = Field(0, description="Present Position (ticks) at the axis zero")
    direction: Literal[1, -1] = 1
    current_limit_ma: float = Field(gt=0, le=1750)
    profile_velocity_rev_min: float = Field(gt=0, le=1000)
    profile_acceleration_rev_min2: float = Field(ge=0)


class Servos(_Model):
    model_number: int = 1200
    baud: int = Field(1_000_000)
    return_delay_us: int = Field(0, ge=0, le=508)
    bus_watchdog_ms: int = Field(100, ge=0, le=2540, description="0 disables; units of 20 ms on the wire")
    read_mode: ReadMode = Field(
        "auto",
        description="state read each cycle: a sync read (one status packet per servo), a fast sync read "
        "(one packet for all; needs firmware that has it), or auto: fast if the servos answer a probe "
        "at configure, else sync",
    )
    tendon1: ServoAxis
    tendon2: ServoAxis
    tendon3: ServoAxis
    tilt: ServoAxis
    telescope: ServoAxis

    @model_validator(mode="after")
    def _check(self) -> Servos:
        ids = [self.axis(r).id for r in SERVO_ROLES]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"servo ids must be distinct (repeated: {dup})")
        if self.baud not in (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000):
            raise ValueError(f"baud {self.baud} is not a Dynamixel XL330 baud rate")
        if self.return_delay_us % 2:
            raise ValueError("return_delay_us must be a multiple of 2 µs")
        if self.bus_watchdog_ms % 20:
            raise ValueError("bus_watchdog_ms must be a multiple of 20 ms")
        return self

    def axis(self, role: str) -> ServoAxis:
        if role not in SERVO_ROLES:
            raise KeyError(role)
        axis: ServoAxis = getattr(self, role)
        return axis

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self.axis(r).id for r in SERVO_ROLES)


class Limits(_Model):
    max_curvature_per_m: float = Field(gt=0)
    max_tendon_travel_mm: float = Field(gt=0, description="largest |Δl_i| a spool may take from zero")
    tilt_speed_deg_s: float = Field(gt=0)
    tilt_accel_deg_s2: float = Field(gt=0)
    extension_speed_mm_s: float = Field(gt=0)
    extension_accel_mm_s2: float = Field(gt=0)
    curvature_rate_per_m_s: float = Field(gt=0)
    curvature_accel_per_m_s2: float = Field(gt=0)
    phi_rate_deg_s: float = Field(gt=0)
    phi_accel_deg_s2: float = Field(gt=0)
    tracking_error_deg: float = Field(gt=0, description="motor-angle tracking error that stops a move")
    retract_speed_factor: float = Field(2.0, ge=1.0, le=5.0, description="speed-up of the failsafe retract")

    @property
    def max_curvature(self) -> float:
        return self.max_curvature_per_m

    @property
    def max_tendon_travel_m(self) -> float:
        return self.max_tendon_travel_mm / 1000.0


class Airframe(_Model):
    """The quadrotor around the arm, for clearance checks (X500 V2 with 1045 propellers)."""

    name: str = "Holybro X500 V2"
    wheelbase_radius_mm: float = Field(gt=0)
    propeller_radius_mm: float = Field(gt=0)
    motor_arm_angle_deg: float = Field(45.0, ge=0, lt=90, description="motor arms from body x (X frame: 45)")
    min_wall_clearance_mm: float = Field(gt=0, description="propeller tips to a wall, at the least")
    gear_height_mm: float = Field(
        450.0,
        gt=0,
        description="height of the hub ({U} origin) above the ground when the vehicle stands on its landing gear",
    )
    min_ground_clearance_mm: float = Field(
        50.0, ge=0, description="the arm's tip above the ground, at the least (takeoff, landing, low flight)"
    )

    @property
    def propeller_tip_radius_m(self) -> float:
        """Hub centre to the farthest propeller tip (the paper's 250 + 127 = 377 mm)."""
        return (self.wheelbase_radius_mm + self.propeller_radius_mm) / 1000.0

    @property
    def propeller_forward_extent_m(self) -> float:
        """How far ahead of the hub (body +x) the propeller discs reach: r_wb·cos(arm) + r_prop."""
        return (
            self.wheelbase_radius_mm * math.cos(math.radians(self.motor_arm_angle_deg)) + self.propeller_radius_mm
        ) / 1000.0

    @property
    def min_wall_clearance_m(self) -> float:
        return self.min_wall_clearance_mm / 1000.0

    @property
    def gear_height_m(self) -> float:
        return self.gear_height_mm / 1000.0

    @property
    def min_ground_clearance_m(self) -> float:
        return self.min_ground_clearance_mm / 1000.0


class SimArm(_Model):
    """Simulator only: the physical arm that the emulated bench measures.

    A statics model of the continuum section (:mod:`tiltx_mission.kinematics.physical`): backbone
    bending stiffness and self-weight, tendon stiffness and routing friction, an optional tip
    payload, and how the real build departs from the nominal geometry above (``*_error_*``,
    ``*_offset_*``: true value minus the profile's). Nothing on the hardware path reads it. A
    profile written by ``tiltx-mission calibrate`` carries the identified mechanics here and zero
    tolerances (they are folded into the geometry and servo zero offsets)."""

    links: int = Field(10, ge=2, le=64, description="segments of the reduced model")
    backbone_ei_n_mm2: float = Field(2000.0, gt=0, description="backbone bending stiffness E*I")
    section_mass_g: float = Field(40.0, ge=0, description="discs and backbone, spread along the section")
    tip_mass_g: float = Field(15.0, ge=0, description="tip disc and end effector (markers)")
    payload_g: float = Field(0.0, ge=0, description="held at the tip")
    friction_coefficient: float = Field(0.15, ge=0, le=2, description="tendon-eyelet friction (capstan)")
    tendon_ea_n: float = Field(300.0, gt=0, description="tendon axial stiffness E*A (with its routing and spool)")
    tendon_route_length_mm: float = Field(250.0, ge=0, description="spool to section base at zero extension")
    gravity_u_m_s2: tuple[float, float, float] = Field((0.0, 0.0, -9.81), description="gravity in {U}")
    poisson_ratio: float | None = Field(
        None,
        ge=0,
        le=0.5,
        description="the backbone's Poisson ratio: set, the model twists (GJ = EI/(1 + nu), docs/kinematics.md); "
        "unset (default): no torsion",
    )
    section_length_error_mm: float = 5.0
    cable_offset_error_mm: float = -2.0
    spool_radius_error_mm: tuple[float, float, float] = (0.5, -0.3, 0.2)
    cable_length_error_mm: tuple[float, float, float] = Field(
        (1.5, 1.0, 1.2), description="cable longer than nominal at the zero (+ = slack)"
    )
    tilt_offset_deg: float = Field(1.0, description="true tilt minus the commanded one")
    telescope_offset_mm: float = Field(2.0, description="true fixed telescope length minus s")
    hinge_offset_error_mm: tuple[float, float, float] = (2.0, -1.0, 3.0)
    mocap_noise_mm: float = Field(0.2, ge=0, description="emulated motion capture: position noise (1 sigma)")


class BuildTolerances(_Model):
    """How far the built arm may be from the nominal geometry and mechanics above: ± true minus
    nominal (stiffnesses: a ratio either way). ``tiltx-mission calibrate`` keeps every identified
    value within these bounds (a value that ends on one is reported "at bound"); state your
    build's tolerances here (measured parts, print tolerances, the spool's winding)."""

    section_length_mm: float = Field(10.0, gt=0, description="± section length L")
    cable_offset_mm: float = Field(3.0, gt=0, description="± cable offset d from the backbone")
    spool_radius_mm: float = Field(1.0, gt=0, description="± each spool's radius (with the cable's winding)")
    cable_length_mm: float = Field(5.0, gt=0, description="± each cable's length at the zero (slack or preload)")
    tilt_offset_deg: float = Field(3.0, gt=0, description="± the tilt at the servo's zero")
    telescope_offset_mm: float = Field(5.0, gt=0, description="± the telescope's fixed length s")
    hinge_offset_mm: float = Field(5.0, gt=0, description="± each component of the hinge offset")
    backbone_ei_ratio: float = Field(
        5.0, gt=1, description="the backbone's E*I within [sim_arm value / ratio, sim_arm value * ratio]"
    )
    tendon_ea_ratio: float = Field(5.0, gt=1, description="the tendons' E*A within [value / ratio, value * ratio]")
    friction_coefficient_max: float = Field(
        1.0, gt=0, le=2, description="the tendon-eyelet friction coefficient within [0, this]"
    )


class HardwareProfile(_Model):
    name: str
    description: str = ""
    geometry: Geometry
    drives: Drives
    servos: Servos
    limits: Limits
    airframe: Airframe
    sim_arm: SimArm = Field(default_factory=SimArm)
    tolerances: BuildTolerances = Field(
        default_factory=BuildTolerances, description="the build's tolerances: the bounds of `tiltx-mission calibrate`"
    )
    calibrated: bool = Field(
        False,
        description="written by `tiltx-mission calibrate`: sim_arm is the model identified from this arm's bench logs",
    )

    @model_validator(mode="after")
    def _check_tolerances(self) -> HardwareProfile:
        t, g = self.tolerances, self.geometry
        if t.section_length_mm >= g.section_length_mm:
            raise ValueError(
                f"tolerances.section_length_mm ({t.section_length_mm:g}) must be below geometry.section_length_mm "
                f"({g.section_length_mm:g})"
            )
        if t.cable_offset_mm >= g.cable_offset_mm:
            raise ValueError(
                f"tolerances.cable_offset_mm ({t.cable_offset_mm:g}) must be below geometry.cable_offset_mm "
                f"({g.cable_offset_mm:g})"
            )
        if t.spool_radius_mm >= min(self.drives.spool_radius_mm):
            raise ValueError(
                f"tolerances.spool_radius_mm ({t.spool_radius_mm:g}) must be below the smallest "
                f"drives.spool_radius_mm ({min(self.drives.spool_radius_mm):g})"
            )
        return self


def default_profile_path() -> Path:
    return Path(str(resources.files("tiltx_mission") / "profiles" / DEFAULT_PROFILE_NAME))


def load_profile(path: str | Path | None = None) -> HardwareProfile:
    """Load a hardware profile (the shipped default when ``path`` is None).

    Raises :class:`tiltx_mission.errors.ConfigError` naming file, line, column and key."""
    return load_model(HardwareProfile, path if path is not None else default_profile_path())


_DEFAULT: HardwareProfile | None = None


def default_profile() -> HardwareProfile:
    """The shipped default profile, loaded once."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_profile(None)
    return _DEFAULT
