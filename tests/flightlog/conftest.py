"""Sample messages for the flight-log tests: one non-default instance of every TOPICS model."""

from __future__ import annotations

import pytest

from tiltx_mission import messages as m


def sample_messages() -> dict[str, m.Msg]:
    cfg = m.ArmConfig(tilt_rad=1.5708, extension_m=0.12, kappa_per_m=3.5, phi_rad=-0.4)
    servos = [
        m.ServoState(
            role=role,
            id=i + 1,
            position_rad=0.25 * i,
            velocity_rad_s=-0.1,
            current_a=0.12,
            temperature_c=36.5,
            voltage_v=5.0,
            hardware_error=0x04 if role == "tilt" else 0,
            alert=role == "tilt",
            moving=True,
            torque_enabled=True,
            goal_position_rad=0.3,
        )
        for i, role in enumerate(("tendon1", "tendon2", "tendon3", "tilt", "telescope"))
    ]
    return {
        "/vehicle/state": m.VehicleState(
            t_s=12.5,
            connected=True,
            heartbeat_age_s=0.2,
            armed=True,
            in_air=True,
            landed_state="IN_AIR",
            flight_mode=m.FlightMode.hold,
            position_ned_m=(1.0, -2.0, -1.5),
            velocity_ned_m_s=(0.01, 0.02, -0.03),
            attitude_q=(1.0, 0.0, 0.0, 0.0),
            yaw_rad=0.5,
            latitude_deg=47.397742,
            longitude_deg=8.545594,
            absolute_altitude_m=489.5,
            relative_altitude_m=1.5,
            home_set=True,
            battery_remaining=0.81,
            battery_voltage_v=16.2,
            gps_fix_type="FIX_3D",
            gps_satellites=12,
            health_global_position_ok=True,
            health_local_position_ok=True,
            health_home_position_ok=True,
            health_armable=True,
            last_status_text="Takeoff detected",
        ),
        "/manipulator/state": m.ManipulatorState(
            t_s=12.6,
            status=m.MoveStatus.moving,
            move="insert",
            move_progress=0.4,
            commanded=cfg,
            measured=cfg.model_copy(update={"tilt_rad": 1.55}),
            tip_position_u_m=(0.3, 0.0, 0.1),
            tip_q_u=(0.7071, 0.0, 0.7071, 0.0),
            tip_position_ned_m=(1.3, -2.0, -1.6),
            tracking_error_rad=0.02,
            fault="tilt overload",
            servos=servos,
            stowed=False,
        ),
        "/servo/states": m.ServoStates(t_s=12.61, servos=servos),
        "/mission/progress": m.MissionProgress(
            t_s=12.7,
            mission="wall_inspection",
            state=m.RunState.running,
            steps=[
                m.StepInfo(
                    index=0, kind="takeoff", label="take off", status=m.StepStatus.done, started_s=1.0, ended_s=6.0
                )
            ],
            current=3,
            elapsed_s=12.0,
            estimate_total_s=90.0,
            prompt="confirm insertion",
            hold_target_ned_m=(1.0, -2.0, -1.5),
            hold_distance_m=0.03,
            wall={"x_m": 2.0},
        ),
        "/mission/events": m.Event(
            t_s=12.8,
            level=m.EventLevel.warning,
            source="vehicle",
            kind="battery_low",
            message="battery 30 %",
            data={"a": 1},
        ),
        "/safety/decisions": m.SafetyDecision(
            t_s=12.9,
            rule="battery_low",
            reason="battery 0.18 < 0.25",
            actions=[m.SafetyAction.retract_arm, m.SafetyAction.return_to_launch],
        ),
        "/operator/commands": m.OperatorCommand(t_s=13.0, command=m.CommandKind.confirm, operator="ops", step=4),
        "/bench/samples": m.BenchSample(
            t_start_s=10.0,
            t_end_s=13.1,
            experiment="flight1",
            condition="free",
            slice=1,
            point_id="P3",
            repeat=2,
            tilt_deg=90.0,
            extension_mm=0.0,
            throttle=0.5,
            commanded=cfg,
            model_tip_position_u_m=(0.3, 0.0, 0.1),
            model_tip_q_u=(1.0, 0.0, 0.0, 0.0),
            tendon_deltas_m=(0.001, -0.0005, -0.0005),
        ),
        "/mocap/poses": m.MocapPose(t_s=13.2, frame="E", position_m=(0.1, 1.2, 0.3), q=(1.0, 0.0, 0.0, 0.0)),
        "/pilot/guidance": m.PilotGuidance(
            t_s=13.3,
            cue=m.GuidanceCue.fly_to,
            text="FORWARD 0.42 m  LEFT 0.10 m",
            target="conduit",
            hover_ned_m=(3.59, 0.0, -2.04),
            yaw_target_rad=0.0,
            forward_m=0.42,
            right_m=-0.1,
            down_m=0.02,
            yaw_error_rad=0.05,
            distance_m=0.43,
            tolerance_m=0.15,
            yaw_tolerance_rad=0.17,
            held_s=0.0,
            stable_s=3.0,
            flight_mode=m.FlightMode.posctl,
        ),
    }


@pytest.fixture
def samples() -> dict[str, m.Msg]:
    return sample_messages()
