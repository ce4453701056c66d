"""The one thread that owns a servo bus's port: :class:`_Owner` runs the submitted jobs in order
and resolves each job's future (an asyncio future for a coroutine, a ``concurrent.futures``
future for plain code). See "Threading" in :mod:`tiltx_mission.servo.dynamixel`."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import queue
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


class _Owner:
    """The one thread that owns the port: runs submitted jobs in order.

    A job from a coroutine resolves an asyncio future straight from this thread with
    ``loop.call_soon_threadsafe`` (one hop back to the loop, fewer than ``wrap_future``'s two);
    a job from plain code resolves a ``concurrent.futures.Future``."""

    def __init__(self, name: str) -> None:
        self._q: queue.SimpleQueue[tuple[Any, Callable[..., Any], tuple[Any, ...], Any] | None]
        self._q = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            fut, fn, args, loop = item
            if loop is None:
                if not fut.set_running_or_notify_cancel():
                    continue
                try:
                    fut.set_result(fn(*args))
                except BaseException as exc:
                    fut.set_exception(exc)
                continue
            if fut.cancelled():  # the awaiting coroutine went away before the job started
                continue
            try:
                result = fn(*args)
            except BaseException as exc:
                with contextlib.suppress(RuntimeError):  # loop closed
                    loop.call_soon_threadsafe(_resolve, fut, None, exc)
            else:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(_resolve, fut, result, None)

    def submit(self, fn: Callable[..., T], *args: Any) -> concurrent.futures.Future[T]:
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        self._q.put((fut, fn, args, None))
        return fut

    def submit_async(self, fn: Callable[..., T], *args: Any) -> asyncio.Future[T]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[T] = loop.create_future()
        self._q.put((fut, fn, args, loop))
        return fut

    def stop(self) -> None:
        self._q.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)


def _resolve(fut: asyncio.Future[Any], result: Any, exc: BaseException | None) -> None:
    if fut.done():
        return
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(result)
