"""The calibrated model's solver in a worker process, for work the supervisor does during a run.

The physical (Cosserat) model's statics cost hundreds of milliseconds of CPU here, seconds on the
Pi's core. Run in a thread they hold the GIL against the event loop (the servo ticks' planning,
the state records); run on the loop they stop it. :class:`SolverProcess` runs them in one worker
process instead (``spawn``: the supervisor has MAVSDK's and the bus's threads; niceness
``CHILD_NICE``: on the Pi it gets only the CPU the supervisor leaves), started at the first call
(or earlier by :meth:`SolverProcess.start`) and ended by :meth:`SolverProcess.close`. The child
builds one :class:`~tiltx_mission.kinematics.tip.TipSolver` of the profile; a call sends a
module-level function and its arguments, which the child runs as ``fn(solver, *args)`` — so the
solver's warm start carries over from one call to the next, as it did in the supervisor's process.

A run has one (``Supervisor.solver_process``, made at bring-up and closed at its teardown, after
the controller): the controller's calibrated lines the plan has not
(:class:`~tiltx_mission.manipulator.planning.LineSource`) and the closed-loop tip correction
(:mod:`tiltx_mission.mocap.tip_correction`) share its worker. Making the object costs nothing:
no process runs until the first call or :meth:`~SolverProcess.start`. An uncalibrated profile
needs no process: its solver is constant curvature's closed form, cheap enough to call on the
loop (:func:`needs_process`)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import multiprocessing
import multiprocessing.context
import os
from collections.abc import Callable
from typing import Any

from tiltx_mission.profile import HardwareProfile

CHILD_NICE = 19
"""The worker process's niceness."""

_SOLVER: Any = None  # in the child: the profile's TipSolver


def needs_process(profile: HardwareProfile) -> bool:
    """Whether the profile's tip solver runs the physical model's statics (a calibrated profile)."""
    from tiltx_mission.kinematics.tip import is_calibrated

    return bool(is_calibrated(profile))


class _NiceProcess(multiprocessing.context.SpawnProcess):
    """A ``spawn`` process that gets ``CHILD_NICE`` from the parent as soon as it exists: the
    child's interpreter start and imports (≈ 0.4 s of CPU here, seconds on the Pi's core, at the
    supervisor's bring-up) then run at it too, not only what follows the pool's initializer."""

    def start(self) -> None:
        super().start()
        pid = self.pid
        with contextlib.suppress(OSError):  # (not allowed, or it ended: the initializer tries again)
            if pid is not None:
                os.setpriority(os.PRIO_PROCESS, pid, max(CHILD_NICE, os.getpriority(os.PRIO_PROCESS, 0)))


class NiceSpawnContext(multiprocessing.context.SpawnContext):
    """The worker's ``spawn`` context: its processes run at ``CHILD_NICE`` from their start."""

    Process = _NiceProcess


def _init(profile_json: str) -> None:
    global _SOLVER
    with contextlib.suppress(OSError):  # (not allowed: the worker then runs at the normal priority)
        os.nice(max(0, CHILD_NICE - os.nice(0)))  # (the parent set it already, as a rule)
    from tiltx_mission.kinematics.tip import TipSolver

    _SOLVER = TipSolver(HardwareProfile.model_validate_json(profile_json))


def _worker_pid(_solver: Any) -> int:
    return os.getpid()


def _run(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(_SOLVER, *args)


def _ready() -> None:
    """In the child, after its initializer: nothing (:meth:`SolverProcess.start`'s first task)."""


class SolverProcess:
    """One worker process with the profile's tip solver (see the module docstring)."""

    def __init__(self, profile: HardwareProfile) -> None:
        self._profile_json = profile.model_dump_json()
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self.calls = 0
        """calls made (:meth:`call`, :meth:`pid`); :meth:`start` is none"""
        self.starts = 0
        """worker processes started (one until :meth:`close`)"""

    @property
    def running(self) -> bool:
        """Whether a worker process was started and not closed."""
        return self._pool is not None

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=1,
                mp_context=NiceSpawnContext(),  # spawn (fork: the MAVSDK and bus threads), niced from its start
                initializer=_init,
                initargs=(self._profile_json,),
            )
            self.starts += 1
        return self._pool

    def start(self) -> None:
        """Start the worker now, without waiting for it (its interpreter, imports and solver are
        made in the background), so that the first :meth:`call` finds it ready; idempotent."""
        if self._pool is None:
            self._executor().submit(_ready)  # (the pool spawns its process on the first task)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(solver, *args)`` in the worker process (``fn`` a module-level function; its
        arguments and result pickled)."""
        pool = self._executor()
        self.calls += 1
        return await asyncio.get_running_loop().run_in_executor(pool, _run, fn, args)

    async def pid(self) -> int:
        """The worker's process id (it is started if it was not), for logs and tests."""
        return int(await self.call(_worker_pid))

    def close(self) -> None:
        """End the worker process (if one was started); idempotent. A call under way is left to
        finish in the worker (its caller's await is cancelled with the run); the worker then
        exits and is reaped by the pool's thread (no process outlives the interpreter)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


__all__ = ["CHILD_NICE", "NiceSpawnContext", "SolverProcess", "needs_process"]
