"""The vehicle link's commands: arm, disarm, take off, hold, land, return to launch, go to a
local NED position, COMMAND_LONG, and the bench motor test.

:class:`Commands` owns what only the commands keep: the takeoff altitude last set and the bench
motor test's renewal task. It works over the other parts, through their methods: it sends
through the :class:`~tiltx_mission.vehicle.connection.Connection` (``call``: a MAVSDK action;
``send_command``: our own COMMAND_LONG / COMMAND_INT through MavlinkDirect), reads the
:class:`~tiltx_mission.vehicle.telemetry.Telemetry` (the armed state, the yaw, PX4's STATUSTEXT)
and its :class:`~tiltx_mission.vehicle.telemetry.Origin` (latched at our arming; goto targets
from it), and tells the :class:`~tiltx_mission.vehicle.mode_judge.ModeJudge` which chain of
modes a mode command leads to (and asks it whether PX4 shows the mode).

Each command waits at most ``timeout_s`` (wall clock) for PX4's answer and raises a typed error
(:mod:`tiltx_mission.vehicle.errors`) with PX4's answer and its STATUSTEXT if any. A mode
command (``_mode_call``) returns only once PX4 shows the mode (``_confirm_mode``: PX4 main acks
DO_SET_MODE twice, and the second may refuse). ``goto_ned`` sends DO_REPOSITION as a COMMAND_INT
in MAV_FRAME_GLOBAL_INT at the latitude, longitude and AMSL altitude of the NED offset from our
origin. The conventions are in :mod:`tiltx_mission.vehicle.link`'s docstring.

A new command: a method here (through ``_run_action``, ``_direct_command`` or, if it changes the
flight mode, ``_mode_call`` with its chain in :mod:`~tiltx_mission.vehicle.mode_judge`), its
delegate on :class:`~tiltx_mission.vehicle.link.Vehicle`, and its name in the supervisor's
``VEHICLE_COMMANDS`` (supervisor/failsafe.py) so that the gate logs and latches it."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from tiltx_mission.clock import Clock
from tiltx_mission.messages import EventLevel, FlightMode
from tiltx_mission.vehicle.connection import Connection, VehicleEvents
from tiltx_mission.vehicle.errors import (
    VehicleCommandDenied,
    VehicleError,
    VehicleLinkError,
    VehicleTimeout,
)
from tiltx_mission.vehicle.mode_judge import CHAIN_HOLD, CHAIN_LAND, CHAIN_RTL, CHAIN_TAKEOFF, ModeJudge
from tiltx_mission.vehicle.telemetry import Origin, Telemetry

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_ACTUATOR_TEST = 310
MAV_FRAME_GLOBAL_INT = 5
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAVLINK_MSG_ID_CURRENT_MODE = 436
ACTUATOR_TEST_MAX_S = 3.0
"""PX4 ends an actuator test after at most 3 s (Commander::handleCommandActuatorTest)."""
ACTUATOR_TEST_REPEAT_S = 1.0
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "UNSUPPORTED_MAV_FRAME",
}


class Commands:
    """The link's commands (see the module docstring)."""

    mode_confirm_s = 3.0
    """Wall seconds a mode command waits, after PX4's ack, for PX4 to show the mode (heartbeats
    come at 1 Hz; CURRENT_MODE, asked for at 5 Hz, usually first)."""

    def __init__(
        self,
        connection: Connection,
        telemetry: Telemetry,
        origin: Origin,
        judge: ModeJudge,
        events: VehicleEvents,
        clock: Clock,
    ) -> None:
        self._link = connection
        self._telemetry = telemetry
        self._origin = origin
        self._judge = judge
        self._events = events
        self._clock = clock
        self._takeoff_alt_m: float | None = None
        self._motor_task: asyncio.Task[None] | None = None

    def stop(self) -> None:
        """Stop the bench motor test's renewals (the link closes)."""
        if self._motor_task is not None:
            self._motor_task.cancel()

    # ------------------------------------------------------------------ sending

    async def _run_action(self, name: str, start: Callable[[Callable[..., None]], None], timeout_s: float) -> None:
        from mavsdk.plugins.action import ActionResult

        t_sent = time.monotonic()
        result = await self._link.call(name, start, timeout_s)
        if result == ActionResult.SUCCESS:
            return
        rname = result.name
        if rname == "TIMEOUT":
            raise VehicleTimeout(
                f"{name}: the vehicle did not acknowledge (MAVSDK: TIMEOUT after its retries)",
                command=name,
                result=rname,
            )
        if rname in ("NO_SYSTEM", "CONNECTION_ERROR"):
            raise VehicleLinkError(f"{name}: no vehicle on the link (MAVSDK: {rname})", command=name, result=rname)
        # PX4 explains a refusal in a STATUSTEXT sent with the ack; give it a moment to arrive.
        # (PX4 main sends STATUSTEXT only on a link where it hears a ground station's heartbeats,
        # streams/STATUSTEXT.hpp: our companion link hears none, so on PX4 the ack is all we get)
        text = await self._telemetry.status_text_since(t_sent - 0.05, wait_s=0.3)
        why = f": {text}" if text else ""
        raise VehicleCommandDenied(f"{name} refused by the vehicle ({rname}){why}", command=name, result=rname)

    async def _mode_call(
        self,
        name: str,
        chain: tuple[FlightMode, ...],
        start: Callable[[Callable[..., None]], None] | None,
        timeout_s: float,
        *,
        command: int | None = None,
        send: Callable[[], Awaitable[None]] | None = None,
    ) -> None:
        """Send a mode-changing command and return once PX4 shows the mode (see
        :meth:`_confirm_mode`). ``start`` is a MAVSDK action call, or ``send`` our own sender;
        ``command`` the MAV_CMD that PX4 acks twice (DO_SET_MODE: a later ack may still refuse it)."""
        previous = self._judge.expected
        t_sent = self._judge.expect(name, chain, time.monotonic()).t_s
        try:
            if send is not None:
                await send()
            else:
                assert start is not None
                await self._run_action(name, start, timeout_s)
            await self._confirm_mode(name, chain, command, t_sent, time.monotonic(), timeout_s)
        except VehicleError:
            self._judge.withdraw(name, previous)
            raise

    async def _confirm_mode(
        self,
        name: str,
        chain: tuple[FlightMode, ...],
        command: int | None,
        t_sent: float,
        t_acked: float,
        timeout_s: float,
    ) -> None:
        """PX4 main acks DO_SET_MODE twice: mavlink_receiver ACCEPTED at once, then commander,
        which may refuse (TEMPORARILY_REJECTED; to a ground station it also says "Switching to
        X is currently not available"). So a mode command is done only when PX4 shows the mode
        (a heartbeat or CURRENT_MODE after the command); a later refusal raises
        :class:`VehicleCommandDenied` with PX4's answer and its text."""
        deadline = time.monotonic() + min(timeout_s, self.mode_confirm_s)
        while True:
            result = self._judge.refusal(command, t_acked)
            if result is not None:
                rname = MAV_RESULT_NAMES.get(result, f"MAV_RESULT {result}")
                text = await self._telemetry.status_text_since(t_sent - 0.05, wait_s=0.3)
                raise VehicleCommandDenied(
                    f"{name} refused by the vehicle after its first ack ({rname})" + (f": {text}" if text else ""),
                    command=name,
                    result=rname,
                )
            if self._judge.shows(chain, t_sent):
                return
            if time.monotonic() >= deadline:
                mode = self._telemetry.flight_mode
                text = await self._telemetry.status_text_since(t_sent - 0.05, wait_s=0.0)
                raise VehicleCommandDenied(
                    f"{name}: PX4 acknowledged it but stays in {getattr(mode, 'value', mode)}"
                    + (f": {text}" if text else ""),
                    command=name,
                    result="NOT_APPLIED",
                )
            await asyncio.sleep(0.02)

    # ------------------------------------------------------------------ commands

    async def set_takeoff_altitude(self, alt_m: float, timeout_s: float = 10.0) -> None:
        """Set PX4's MIS_TAKEOFF_ALT (m above home) — the altitude ``takeoff`` climbs to."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number of metres, got {alt_m!r}")
        await self._run_action(
            "set_takeoff_altitude",
            lambda cb: self._link.action.set_takeoff_altitude_async(float(alt_m), cb),
            timeout_s,
        )
        self._takeoff_alt_m = float(alt_m)

    async def arm(self, timeout_s: float = 10.0) -> None:
        """Arm. Once PX4 accepted, our origin is latched where the vehicle stands (its armed
        state, which comes with PX4's heartbeat, can arrive after our takeoff has begun)."""
        was_armed = self._telemetry.armed
        await self._run_action("arm", self._link.action.arm_async, timeout_s)
        if not was_armed:
            self._origin.on_our_arming()

    async def disarm(self, timeout_s: float = 10.0) -> None:
        """Disarm; PX4 refuses in the air (:class:`VehicleCommandDenied`)."""
        await self._run_action("disarm", self._link.action.disarm_async, timeout_s)

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 10.0) -> None:
        """Take off to ``alt_m`` above home (sets MIS_TAKEOFF_ALT first unless it is the value
        last set), then PX4 holds there. Returns when PX4 accepted; wait for the altitude with
        :meth:`wait_for` if needed."""
        if alt_m is not None and self._takeoff_alt_m != float(alt_m):
            await self.set_takeoff_altitude(alt_m, timeout_s)
        await self._mode_call("takeoff", CHAIN_TAKEOFF, self._link.action.takeoff_async, timeout_s)

    async def hold(self, timeout_s: float = 10.0) -> None:
        """PX4 Hold: brake and hold the current position."""
        await self._mode_call("hold", CHAIN_HOLD, self._link.action.hold_async, timeout_s, command=MAV_CMD_DO_SET_MODE)

    async def land(self, timeout_s: float = 10.0) -> None:
        await self._mode_call("land", CHAIN_LAND, self._link.action.land_async, timeout_s)

    async def return_to_launch(self, timeout_s: float = 10.0) -> None:
        await self._mode_call(
            "return_to_launch",
            CHAIN_RTL,
            self._link.action.return_to_launch_async,
            timeout_s,
            command=MAV_CMD_DO_SET_MODE,
        )

    def ned_to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED relative to home → (latitude_deg, longitude_deg, altitude_amsl_m)."""
        return self._origin.ned_to_global(north_m, east_m, down_m)

    async def goto_ned(
        self, north_m: float, east_m: float, down_m: float, yaw_rad: float | None = None, timeout_s: float = 10.0
    ) -> None:
        """Fly to a local NED position relative to our origin (:attr:`home`; ``down_m``
        negative above it) and hold there, facing ``yaw_rad`` (None: keep the current yaw).
        PX4's DO_REPOSITION as a COMMAND_INT in MAV_FRAME_GLOBAL_INT (the only frame PX4 main
        accepts for a COMMAND_INT; MAVSDK's goto_location sends frame 0 and is refused), with
        the mode-change flag PX4 requires, at latitude/longitude/AMSL altitude computed from
        the origin — so a target does not move when PX4 corrects its home. Returns when PX4
        accepted and holds, not on arrival."""
        for name, x in (("north_m", north_m), ("east_m", east_m), ("down_m", down_m)):
            if not math.isfinite(x):
                raise ValueError(f"goto_ned: {name} must be finite, got {x!r}")
        lat, lon, alt = self.ned_to_global(north_m, east_m, down_m)
        if yaw_rad is None:
            yaw_rad = self._telemetry.yaw_rad
        yaw = float(yaw_rad if yaw_rad is not None else 0.0)
        fields = {
            "frame": MAV_FRAME_GLOBAL_INT,
            "current": 0,
            "autocontinue": 0,
            "param1": -1.0,  # default speed
            "param2": float(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
            "param3": 0.0,
            "param4": yaw,  # rad
            "x": round(lat * 1e7),
            "y": round(lon * 1e7),
            "z": float(alt),  # AMSL
        }
        await self._mode_call(
            "goto_ned",
            CHAIN_HOLD,
            None,
            timeout_s,
            send=lambda: self._direct_command("goto_ned", "COMMAND_INT", MAV_CMD_DO_REPOSITION, fields, timeout_s),
        )

    async def command_long(self, name: str, command: int, params: Sequence[float], timeout_s: float = 10.0) -> None:
        """Send a MAVLink COMMAND_LONG that MAVSDK has no plugin call for (MAVSDK retries it and
        waits for the final COMMAND_ACK); a refusal raises :class:`VehicleCommandDenied` with
        PX4's MAV_RESULT name."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields: dict[str, Any] = {"confirmation": 0}
        fields.update({f"param{i + 1}": p[i] for i in range(7)})
        await self._direct_command(name, "COMMAND_LONG", command, fields, timeout_s)

    async def _direct_command(
        self, name: str, message: str, command: int, fields: dict[str, Any], timeout_s: float
    ) -> None:
        """COMMAND_LONG / COMMAND_INT through MAVSDK's MavlinkDirect (retries, final ack)."""
        t_sent = time.monotonic()
        mav_result = await self._link.send_command(name, message, command, fields, timeout_s)
        if mav_result == 0:
            return
        rname = MAV_RESULT_NAMES.get(mav_result, f"MAV_RESULT {mav_result}")
        text = await self._telemetry.status_text_since(t_sent - 0.05, wait_s=0.3)
        raise VehicleCommandDenied(
            f"{name} refused by the vehicle ({rname})" + (f": {text}" if text else ""), command=name, result=rname
        )

    async def motor_test(
        self, throttle: float, duration_s: float, motor_count: int = 4, timeout_s: float = 10.0
    ) -> None:
        """Bench only: spin every motor at ``throttle`` (0..1; 0 stops) for ``duration_s``
        seconds of the vehicle clock, with PX4's MAV_CMD_ACTUATOR_TEST (310; PX4 removed
        DO_MOTOR_TEST in 2022 and answers it UNSUPPORTED). PX4 accepts it only disarmed, with
        COM_MOT_TEST_EN = 1 and the safety switch off (else DENIED), and ends each test after
        at most 3 s (Commander::handleCommandActuatorTest), so for a longer ``duration_s`` the
        command is sent again every second in the background until the duration is over
        (a refusal or a lost link ends that: PX4 stops the motors by itself within 3 s).
        Returns when PX4 accepted the first command for every motor. A new call (or
        :meth:`close`) replaces the running one; throttle 0 ends the test at once."""
        if not (math.isfinite(throttle) and 0.0 <= throttle <= 1.0):
            raise ValueError(f"motor_test: throttle must be 0..1, got {throttle!r}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"motor_test: duration_s must be positive, got {duration_s!r}")
        if self._motor_task is not None:
            self._motor_task.cancel()
            self._motor_task = None
        if throttle == 0.0:
            await self._actuator_test_all(0.0, 0.0, motor_count, timeout_s)  # timeout 0: release control
            return
        t_end = self._clock.now() + duration_s
        await self._actuator_test_all(throttle, min(duration_s, ACTUATOR_TEST_MAX_S), motor_count, timeout_s)
        if duration_s > ACTUATOR_TEST_MAX_S:
            self._motor_task = asyncio.create_task(
                self._keep_motors(throttle, t_end, motor_count, timeout_s), name="vehicle-motor-test"
            )

    async def _actuator_test_all(self, value: float, test_s: float, motor_count: int, timeout_s: float) -> None:
        for motor in range(1, motor_count + 1):
            # param1 value, param2 timeout (s), param5 ACTUATOR_OUTPUT_FUNCTION_MOTORn (= n)
            await self.command_long("motor_test", MAV_CMD_ACTUATOR_TEST, (value, test_s, 0, 0, motor, 0, 0), timeout_s)

    async def _keep_motors(self, throttle: float, t_end: float, motor_count: int, timeout_s: float) -> None:
        scale = float(getattr(self._clock, "scale", 1.0)) or 1.0
        try:
            while True:
                await asyncio.sleep(ACTUATOR_TEST_REPEAT_S / scale)
                left = t_end - self._clock.now()
                if left <= 0.05:
                    return
                await self._actuator_test_all(throttle, min(left, ACTUATOR_TEST_MAX_S), motor_count, timeout_s)
        except VehicleError as exc:
            self._events.emit("motor_test_stopped", f"motor test not renewed: {exc}", EventLevel.warning)
