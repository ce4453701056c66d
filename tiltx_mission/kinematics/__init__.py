"""Tilt-X kinematics (the paper's section "Modeling"), vectorised with numpy, SI units.

Frames (the paper's):
    {U} vehicle body: **x forward, y left, z up** (the paper's {U} has z up: the hinge is at
    −H_z below the hub and the arm hangs along −z). PX4's body frame FRD (x forward, y right,
    z down) is ``FRD_FROM_U = diag(1, −1, −1)`` applied to {U} vectors.
    {H} hinge: {U} translated by (H_x, H_y, −H_z) (eq UAVtoHinge, profile ``geometry.hinge_offset``).
    {B} telescope base: {H} rotated by the tilt α about {H}'s y axis.
    {T} telescope tip = base of the continuum section: {B} translated by −(s + β) along z.
    {E} section tip (eq TelToEE_homogeneous): z = backbone tangent (along −z of {T} when
    straight), y normal to the bending plane; its x, y axes turn with φ even at κ = 0 (the
    paper's convention, not the physical twist of the tip disc: ``ArmModel.disc_pose_u`` gives
    the twist-free disc frame T_UE · R_z(φ) for comparison with measured orientations).

    T_UE = T_UH · T_HB(α) · T_BT(β) · T_TE(κ, φ, ℓ = L).

Tilt sign: T_HB = R_y(−α) with the standard active R_y = [[c, 0, s], [0, 1, 0], [−s, 0, c]],
exactly as eq HingeToBase writes it. Tilt 0 is straight down (tip at −z of {H}, FRD z > 0),
tilt 90° is straight ahead (tip at +x of {H}, FRD x > 0). The paper's closed form (eq R_HE,
eq t_HE) corresponds to R_y(+α), which would put the arm *behind* the vehicle at 90°: it is
the product with sin α negated. It also has a typo: two entries read c_θ where cos(κℓ) is
meant. (The tests use the closed form, corrected, as an oracle.)

Bending: κ [1/m] and bend-plane angle φ [rad] (φ = 0 bends towards {T}'s +x, where cable 1
is). κ → 0 is exact and continuous (see :mod:`.forward`). κ < 0 is accepted and is the same
shape as (−κ, φ + π); the inverse maps return κ ≥ 0, and φ = 0 when straight.

Units of the motor angles: radians at the servo output shaft (q4 = N_w α, q5 = 2π β/(P N_t));
tendon sign: Δl > 0 = cable paid out; zero of every Δl and q: straight, tilt 0, extension 0.
Details and the paper's sign/unit slips: :mod:`.actuators`.
Inverse kinematics and its policy: :mod:`.inverse`. Limits: :mod:`.limits`. The paper's sample
grid: :mod:`.grid`. Workspace and reach: :mod:`.workspace`.
"""

from tiltx_mission.kinematics.actuators import ActuatorMap, paper_kappa_phi
from tiltx_mission.kinematics.frames import FRD_FROM_U, frd_to_u, quaternion_from_matrix, u_to_frd
from tiltx_mission.kinematics.grid import GridSample, sample_grid
from tiltx_mission.kinematics.inverse import IK_TOLERANCE_M, IKSolution, Unreachable
from tiltx_mission.kinematics.model import ArmModel, StowedConfig, config_from_msg, config_to_msg

__all__ = [
    "FRD_FROM_U",
    "IK_TOLERANCE_M",
    "ActuatorMap",
    "ArmModel",
    "GridSample",
    "IKSolution",
    "StowedConfig",
    "Unreachable",
    "config_from_msg",
    "config_to_msg",
    "frd_to_u",
    "paper_kappa_phi",
    "quaternion_from_matrix",
    "sample_grid",
    "u_to_frd",
]
