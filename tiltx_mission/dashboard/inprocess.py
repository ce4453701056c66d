"""`tiltx-mission run ... --tui`: the dashboard in the supervisor's terminal.

The dashboard runs in a **child process** (``tiltx-mission monitor`` on the run's own loopback
link, with the run's profile), not in the supervisor's event loop: a redraw of the whole screen
takes tens of milliseconds of Python, and in the supervisor's loop those block the controller's
ticks — at ``--time-scale 10`` the in-process dashboard tripped the tracking-error failsafe in
9 of 12 runs on the 2-core development machine, while the same runs without it (6 of 6), or with
the dashboard in another process, completed (docs/dashboard.md, "run --tui"). The child sees
exactly what a remote ``monitor`` sees and its commands take the same path; it shows the end of
the run (the link's ``run_ended``) until the operator presses ``q``.

Closing the view (``q``) does not stop the mission: progress lines resume on the terminal until
it ends. Python logging goes to ``<log>.txt`` beside the flight log while the dashboard owns the
terminal.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tiltx_mission.supervisor.supervisor import ExitCode, Supervisor

FIRST_CLIENT_WAIT_S = 10.0
"""How long the link waits at the run's end for the dashboard process to connect (it starts in
about a second) so that it gets the run's end."""
ANY_ADDRESS = {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}


def monitor_command(sup: Supervisor, profile_file: Path) -> list[str]:
    """The child's command line: ``monitor`` on the run's link (through loopback when the link
    listens on every address), with the run's operator token when it has one."""
    link = sup.link
    host = ANY_ADDRESS.get(link.host, link.host)
    host = f"[{host}]" if ":" in host else host
    url = f"ws://{host}:{link.port}"
    cmd = [sys.executable, "-m", "tiltx_mission", "monitor", url, "--operator", "tui", "--profile", str(profile_file)]
    if sup.opts.token_file is not None:
        cmd += ["--token-file", str(sup.opts.token_file)]
    return cmd


def run_with_tui(sup: Supervisor) -> ExitCode:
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
        fd, name = tempfile.mkstemp(prefix="tiltx-tui-profile-", suffix=".json")
        profile_file = Path(name)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(sup.plan.profile.model_dump_json())
            try:
                view = await asyncio.create_subprocess_exec(*monitor_command(sup, profile_file))
            except OSError as exc:
                sup.opts.progress = True
                print(f"cannot start the dashboard ({exc}); the mission goes on (Ctrl-C aborts)", flush=True)
                return await run
            sup.link.first_client_wait_s = FIRST_CLIENT_WAIT_S  # a run that ends at once still shows its end
            viewing = asyncio.create_task(view.wait(), name="dashboard")
            done, _ = await asyncio.wait({run, viewing}, return_when=asyncio.FIRST_COMPLETED)
            if viewing in done and not run.done():
                sup.link.first_client_wait_s = 0.0  # nobody to wait for at the end
                sup.opts.progress = True
                print("dashboard closed; the mission goes on (Ctrl-C aborts)", flush=True)
            try:
                code = await run
            finally:
                if not viewing.done():
                    # the final state and how the run ended stay on screen until the operator quits
                    try:
                        await viewing
                    except asyncio.CancelledError:
                        with contextlib.suppress(ProcessLookupError):
                            view.terminate()
                        raise
            return code
        finally:
            profile_file.unlink(missing_ok=True)

    return asyncio.run(main())
