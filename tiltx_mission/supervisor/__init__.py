"""The run-time supervisor: one asyncio task group that owns the vehicle link, the manipulator
controller, the mission executor, the safety monitor, the flight log and the dashboard publisher.

Modules:

* :mod:`~tiltx_mission.supervisor.safety` — the failsafe policy (part of the mission file) and
  the safety monitor: pure rules, time passed in.
* :mod:`~tiltx_mission.supervisor.watchdog` — the loop-stall watchdog, a thread outside the
  event loop.
* :mod:`~tiltx_mission.supervisor.executor`, :mod:`~tiltx_mission.supervisor.supervisor` — the
  mission state machine and the task group.

This package module imports nothing on purpose: the mission schema imports
:mod:`~tiltx_mission.supervisor.safety`, and the supervisor imports the mission schema.
"""
