"""`tiltx-mission run ... --tui`: the dashboard in the supervisor's own process and event loop.

The app reads the supervisor's link through an in-process subscriber (``LinkServer.local_source``),
so it sees exactly what a remote ``monitor`` sees and its commands take the same path. Closing the
view (``q``) does not stop the mission: progress lines resume on the terminal until it ends.
Python logging goes to ``<log>.txt`` beside the flight log while Textual owns the terminal.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tiltx_mission.supervisor.supervisor import ExitCode, Supervisor


def run_with_tui(sup: Supervisor) -> ExitCode:
    from tiltx_mission.dashboard import DashboardApp

    async def main() -> ExitCode:
        sup.opts.link = True  # the dashboard reads the link (loopback, or as configured)
        sup.opts.progress = False
        sup.opts.stdin_commands = False
        run = asyncio.create_task(sup.run(), name="supervisor")
        while sup.link is None and not run.done():
            await asyncio.sleep(0.02)
        if sup.link is None:  # setup failed before the link came up
            sup.opts.progress = True
            return await run
        if sup.log_path is not None:
            sup.link.log_path = str(sup.log_path.resolve())  # named in the link's last message
            handler = logging.FileHandler(str(sup.log_path) + ".txt")
            root = logging.getLogger()
            for h in list(root.handlers):
                root.removeHandler(h)
            root.addHandler(handler)
        app = DashboardApp(
            sup.link.local_source(name="tui"), profile=sup.plan.profile, url=sup.link.url, operator="tui"
        )
        view = asyncio.create_task(app.run_async(), name="dashboard")
        done, _ = await asyncio.wait({run, view}, return_when=asyncio.FIRST_COMPLETED)
        if view in done and not run.done():
            sup.opts.progress = True
            print("dashboard closed; the mission goes on (Ctrl-C aborts)", flush=True)
        code = await run
        if not view.done():
            await view  # the final state stays on screen until the operator quits
        return code

    return asyncio.run(main())
