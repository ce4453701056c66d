"""The ground-station dashboard (Textual): ``DashboardApp(source)``.

Only the CLI imports this package (``tiltx-mission monitor``, ``tiltx-mission run --tui``).
See :mod:`tiltx_mission.dashboard.app` for keys and layout, :mod:`.model` for staleness and the
checks that highlight bad values, :mod:`.drawing` for the arm views. User guide: docs/dashboard.md.
"""

from tiltx_mission.dashboard.app import ConfirmAbort, DashboardApp, run_dashboard
from tiltx_mission.dashboard.model import DashboardModel

__all__ = ["ConfirmAbort", "DashboardApp", "DashboardModel", "run_dashboard"]
