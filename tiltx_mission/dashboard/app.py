"""The Textual dashboard: ``DashboardApp(source)``.

``source`` is anything with the :class:`~tiltx_mission.link.source.DashboardSource` interface: a
:class:`~tiltx_mission.link.LinkClient` (``tiltx-mission monitor``) or the supervisor's
``LinkServer.local_source()`` (``tiltx-mission run ... --tui``). The app reads the source in a
worker, keeps a :class:`~tiltx_mission.dashboard.model.DashboardModel` and redraws the panels
after every item — states at most every ``render_interval_s`` (``monitor`` and ``run --tui``
use :data:`RENDER_INTERVAL_S`, 0.5 s: the first state after a quiet spell at once, the rest of a
burst in one redraw at the end of the interval, so the 10 Hz state stream costs 2 redraws a
second, and 50 Hz under ``--time-scale`` no more; the default 0 redraws on every state, which
tests rely on) — and on a ``tick_s`` timer (ages, staleness; :data:`TICK_S` in ``monitor``)
when no state redrew within it. A redraw repaints only the lines of the panels whose content
changed. Events and safety decisions are drawn in the log at once (they change no panel: the
panels keep the states' rate); link changes and the end of the run redraw everything at once.

Keys (in the footer): ``p`` pause, ``r`` resume, ``c`` confirm the waiting step, ``a`` abort
(asks once more: ``y`` aborts, ``n``/``esc`` keeps going), ``q`` quits the dashboard only —
closing the dashboard never stops the mission. Commands are sent in workers, so a slow reply
never freezes the screen; every reply (or failure to deliver) goes to the log.

The end of the run (the supervisor's last message, ``run_ended``, in-process or over the link):
the :class:`RunEndedScreen` says how it ended — outcome, exit code, reason, the flight log's path
and what to press (``q`` quits, ``esc`` goes back to the final state); the banner keeps a line of
it, the command keys are disabled, and nothing reconnects.

Layout: three rows (vehicle · manipulator · mission; drawing · servos; log). At 80×24 the rows
have fixed heights; from 32 rows (``-tall``) and 120 columns (``-wide``) the panels grow and
show more detail.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any, ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.events import Key, Resize
from textual.screen import ModalScreen
from textual.timer import Timer
from textual.widget import Widget
from textual.widgets import Footer, Static

from tiltx_mission.dashboard.guidance import GuidancePanel
from tiltx_mission.dashboard.model import DashboardModel, ended_text
from tiltx_mission.dashboard.widgets import (
    RUN_STYLE,
    ArmPanel,
    DrawingPanel,
    EventLog,
    MissionPanel,
    Panel,
    ServoPanel,
    VehiclePanel,
    fmt_age,
)
from tiltx_mission.link.source import DashboardSource, LinkStatus, LinkUnavailable
from tiltx_mission.messages import (
    CommandKind,
    EventLevel,
    EventMsg,
    OperatorCommand,
    RunEnded,
    RunState,
    SafetyMsg,
    StateMsg,
)
from tiltx_mission.profile import HardwareProfile, default_profile

RENDER_INTERVAL_S = 0.5
"""Shortest time between two redraws for states in the operator's dashboards (``monitor``,
``run --tui``): 2 Hz, a rate a person reads numbers at, not the state rate (10 Hz at time scale
1, up to 50 Hz under ``--time-scale``). A redraw repaints only the panels whose content changed
(:meth:`~tiltx_mission.dashboard.widgets.Panel.show`); the repaint of a panel is most of the
dashboard's CPU (docs/pi_budget.md)."""
TICK_S = 1.0
"""The operator's dashboards' timer (ages, staleness) between states: the panels whose text
changed are redrawn (a state redraw inside the period makes it a no-op)."""
OBSERVER_KEYS = {"p": "pause", "r": "resume", "c": "confirm", "a": "abort"}
TALL_ROWS = 32
WIDE_COLS = 120


class ConfirmAbort(ModalScreen[bool]):
    """Asks once more before an abort is sent."""

    BINDINGS: ClassVar[list[Binding | tuple[str, str] | tuple[str, str, str]]] = [
        Binding("y", "answer(True)", "abort the mission"),
        Binding("n", "answer(False)", "keep going"),
        Binding("escape", "answer(False)", "keep going", show=False),
    ]
    DEFAULT_CSS = """
    ConfirmAbort { align: center middle; background: $background 60%; }
    #ask { width: 52; height: auto; border: thick $error; background: $surface; padding: 1 2; }
    """

    def compose(self) -> ComposeResult:
        yield Static(
            Text.assemble(
                ("ABORT THE MISSION?\n\n", "bold red"),
                "The supervisor stops the mission and runs its abort\n(retract the arm, hold or land).\n\n",
                ("y", "bold"),
                " abort      ",
                ("n", "bold"),
                " / ",
                ("esc", "bold"),
                " keep going",
            ),
            id="ask",
        )
        yield Footer()

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


OUTCOME_STYLE = {"completed": "bold white on green"}
"""Banner style per outcome; any other outcome (aborted, failsafe, step_failed, ...) is red."""
ENDED_STYLE = "bold white on dark_red"


def outcome_title(e: RunEnded) -> str:
    """``FAILSAFE (exit 4)``."""
    code = "" if e.exit_code is None else f" (exit {e.exit_code})"
    return e.outcome.upper().replace("_", " ") + code


class RunEndedScreen(ModalScreen[None]):
    """How the run ended: outcome, reason, the flight log and the keys (``q`` quits the dashboard,
    ``esc`` closes this box to look at the final state)."""

    BINDINGS: ClassVar[list[Binding | tuple[str, str] | tuple[str, str, str]]] = [
        Binding("q", "quit_app", "quit"),
        Binding("escape", "close", "back to the final state"),
    ]
    DEFAULT_CSS = """
    RunEndedScreen { align: center middle; background: $background 60%; }
    #ended { width: 70; max-width: 100%; height: auto; border: thick $primary; background: $surface; padding: 1 2; }
    #ended.-bad { border: thick $error; }
    #ended.-good { border: thick $success; }
    """

    def __init__(self, ended: RunEnded) -> None:
        super().__init__()
        self.ended = ended

    def compose(self) -> ComposeResult:
        e = self.ended
        good = e.outcome == "completed"
        t = Text()
        t.append("MISSION ENDED", "bold")
        if e.mission:
            t.append(f"  {e.mission}")
        t.append("\n\n")
        t.append(f" {outcome_title(e)} ", OUTCOME_STYLE.get(e.outcome, ENDED_STYLE))
        t.append("\n")
        if e.reason:
            t.append(f"\n{e.reason}\n")
        t.append("\nflight log: ", "bold")
        t.append(e.log_path or "(not known to this dashboard)", "" if e.log_path else "dim")
        if e.log_path:
            t.append("\n  tiltx-mission log report " + e.log_path + " --out report", "dim")
        t.append("\n\nThe supervisor has closed the link; the panels show the final state.\n\n")
        t.append("q", "bold")
        t.append(" quit      ")
        t.append("esc", "bold")
        t.append(" back to the final state")
        yield Static(t, id="ended", classes="-good" if good else "-bad")
        yield Footer()

    async def action_quit_app(self) -> None:
        app = self.app
        assert isinstance(app, DashboardApp)
        await app.action_quit()

    def action_close(self) -> None:
        self.dismiss(None)


class DashboardApp(App[None]):
    TITLE = "tiltx-mission"
    ENABLE_COMMAND_PALETTE = False
    CSS_PATH = "dashboard.tcss"
    BINDINGS: ClassVar[list[Binding | tuple[str, str] | tuple[str, str, str]]] = [
        Binding("p", "command('pause')", "pause"),
        Binding("r", "command('resume')", "resume"),
        Binding("c", "command('confirm')", "confirm"),
        Binding("a", "abort", "ABORT"),
        Binding("q", "quit", "quit"),
    ]

    def __init__(
        self,
        source: DashboardSource,
        *,
        profile: HardwareProfile | None = None,
        clock: Callable[[], float] = time.monotonic,
        stale_after_s: float = 2.0,
        tick_s: float = 0.5,
        render_interval_s: float = 0.0,
        url: str = "",
        operator: str = "dashboard",
        close_source_on_exit: bool = True,
    ) -> None:
        super().__init__()
        self.source = source
        self.profile = profile or default_profile()
        self.model = DashboardModel(clock, stale_after_s)
        self.tick_s = tick_s
        self.render_interval_s = render_interval_s
        self.renders = 0  # full redraws (tests and the load measurement read it)
        self._rendered_at = -math.inf
        self._render_timer: Timer | None = None
        self.url = url
        self.operator = operator
        self.close_source_on_exit = close_source_on_exit
        self.items_seen = 0  # tests wait on this
        self.commands_sent: list[OperatorCommand] = []
        self._consumer_done = asyncio.Event()
        self._widgets: dict[str, Widget] = {}
        self._ended_shown = False

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        w: dict[str, Widget] = {
            "topbar": Static(id="topbar"),
            "banner": Static(id="banner"),
            "guidance": GuidancePanel(id="guidance"),  # piloted flight only (dashboard/guidance.py)
            "vehicle": VehiclePanel(id="vehicle"),
            "arm": ArmPanel(id="arm"),
            "mission": MissionPanel(id="mission"),
            "drawing": DrawingPanel(self.profile, id="drawing"),
            "servos": ServoPanel(self.profile, id="servos"),
            "log": EventLog(id="log"),
        }
        yield w["topbar"]
        yield w["banner"]
        yield w["guidance"]
        with Vertical(id="body"):
            with Horizontal(id="row1"):
                yield w["vehicle"]
                yield w["arm"]
                yield w["mission"]
            with Horizontal(id="row2"):
                yield w["drawing"]
                yield w["servos"]
            yield w["log"]
        yield Footer()
        self._widgets = w

    def on_mount(self) -> None:
        self._apply_size(self.size.width, self.size.height)
        self.render_all()
        self.run_worker(self._consume(), name="link-reader", exclusive=True, group="link")
        if self.tick_s > 0:
            self.set_interval(self.tick_s, self._tick, name="tick")

    def _tick(self) -> None:
        """The timer: a redraw for the ages and staleness, unless a state redrew within the period."""
        if time.monotonic() - self._rendered_at >= 0.5 * self.tick_s:
            self.render_all()

    def on_resize(self, event: Resize) -> None:
        self._apply_size(event.size.width, event.size.height)
        self.call_after_refresh(self.render_all)

    def _apply_size(self, width: int, height: int) -> None:
        screen = self.screen_stack[0] if self.screen_stack else self.screen
        screen.set_class(height >= TALL_ROWS, "-tall")
        screen.set_class(width >= WIDE_COLS, "-wide")

    # ------------------------------------------------------------------ data
    async def _consume(self) -> None:
        try:
            async for item in self.source:
                self.model.apply(item)
                self.items_seen += 1
                if isinstance(item, StateMsg):
                    self._render_soon()
                elif isinstance(item, EventMsg | SafetyMsg):
                    self._render_log()  # at once; an event changes no panel (they keep the states' rate)
                else:
                    self.render_all()
                if self.model.run_ended is not None and not self._ended_shown:
                    self._ended_shown = True
                    self.refresh_bindings()
                    self.push_screen(RunEndedScreen(self.model.run_ended))
            # The source ended (the supervisor stopped its link, or the client was closed).
            if self.model.connected:
                self.model.apply(LinkStatus(connected=False, reason="the link source ended"))
                self.render_all()
        finally:
            self._consumer_done.set()

    def _render_soon(self) -> None:
        """Redraw now if the last redraw is ``render_interval_s`` old, else once when it is."""
        now = time.monotonic()
        wait = self._rendered_at + self.render_interval_s - now
        if wait <= 0:
            self.render_all()
        elif self._render_timer is None:
            self._render_timer = self.set_timer(wait, self._render_due, name="render")

    def _render_due(self) -> None:
        self._render_timer = None
        self.render_all()

    def _render_log(self) -> None:
        """Draw the log's new lines (an event or a safety decision), nothing else."""
        log = self._widgets.get("log")
        if isinstance(log, EventLog) and self.is_running and log.is_attached:
            log.show(self.model)

    def render_all(self) -> None:
        """Redraw every panel from the model (called per item, at most every
        ``render_interval_s`` for states, and on the tick)."""
        w = self._widgets
        if not w or not self.is_running:
            return
        self._rendered_at = time.monotonic()
        self.renders += 1
        if self._render_timer is not None:
            self._render_timer.stop()
            self._render_timer = None
        m = self.model
        topbar, banner = w["topbar"], w["banner"]
        if not topbar.is_attached:
            return
        assert isinstance(topbar, Static) and isinstance(banner, Static)
        bar = self._topbar()
        if bar != topbar.content:  # (an update repaints it, changed or not)
            topbar.update(bar, layout=False)  # one line, fixed height: no layout pass
        lost = not m.connected
        banner.set_class(lost or m.ended, "-shown")
        if lost or m.ended:
            text = self._banner()
            if text != banner.content:
                banner.update(text, layout=False)
        for name in ("vehicle", "arm", "mission", "drawing", "servos"):
            panel = w[name]
            assert isinstance(panel, Panel)
            panel.show(m)
        log = w["log"]
        assert isinstance(log, EventLog)
        log.show(m)
        guidance = w["guidance"]
        assert isinstance(guidance, GuidancePanel)
        guidance.show(m)

    def _topbar(self) -> Text:
        m = self.model
        t = Text(no_wrap=True, overflow="ellipsis")
        t.append(" tiltx-mission ", "bold reverse")
        mission = m.mission
        name = mission.mission if mission else (m.hello.mission if m.hello and m.hello.mission else None)
        if name:
            t.append(f" {name} ")
        if mission is not None:
            t.append(f" {mission.state.value.upper().replace('_', ' ')} ", RUN_STYLE.get(mission.state, "bold"))
        prompt = m.waiting_prompt
        if prompt:
            t.append(" CONFIRM: ", "bold black on yellow")
            t.append(f"{prompt} — press c ", "black on yellow")
            return t
        if m.role:
            t.append(f" {m.role}", "bold" if m.role == "operator" else "yellow")
        if self.url:
            t.append(f"  {self.url}", "dim")
        return t

    def _banner(self) -> Text:
        m = self.model
        if m.run_ended is not None:
            e = m.run_ended
            text = f" MISSION ENDED: {outcome_title(e)} · q quits" + (f" · {e.reason}" if e.reason else "")
            return Text(text, OUTCOME_STYLE.get(e.outcome, ENDED_STYLE), no_wrap=True, overflow="ellipsis")
        if not m.ever_connected:
            head = f" NO LINK — connecting to {self.url or 'the supervisor'}"
        else:
            head = f" LINK LOST {fmt_age(m.down_for())} ago — reconnecting"
        tail = f" (attempt {m.link_attempts}): {m.link_reason}" if m.link_reason else ""
        return Text(head + tail, "bold white on red", no_wrap=True, overflow="ellipsis")

    # ------------------------------------------------------------------ commands
    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action in ("command", "abort"):
            if self.model.ended:
                return False  # hidden: an ended run takes no commands (the footer shows q quit)
            if self.model.role == "observer":
                return None  # shown disabled: observers cannot command
        return True

    def on_key(self, event: Key) -> None:
        """A command key pressed in an observer's view: its binding is disabled, so say why in the
        log rather than doing nothing (the web dashboard's default view is an observer's)."""
        kind = OBSERVER_KEYS.get(event.key)
        if kind is None or self.model.role != "observer" or self.model.ended:
            return
        self.model.note(
            f"{kind} refused: this is an observer view (read-only); commands need the operator token",
            EventLevel.warning,
        )
        self.render_all()

    def action_command(self, kind: str) -> None:
        self._send(CommandKind(kind))

    def action_abort(self) -> None:
        def answered(yes: bool | None) -> None:
            if yes:
                self._send(CommandKind.abort)
            else:
                self.model.note("abort cancelled at the dashboard", EventLevel.info)
                self.render_all()

        self.push_screen(ConfirmAbort(), answered)

    def _send(self, kind: CommandKind) -> None:
        if self.model.ended:
            assert self.model.run_ended is not None
            self.model.note(f"{kind.value} not sent: {ended_text(self.model.run_ended)}", EventLevel.warning)
            self.render_all()
            return
        step = None
        mission = self.model.mission
        if kind == CommandKind.confirm and mission is not None:
            if mission.current is not None:
                step = mission.current
            if mission.state != RunState.waiting_confirm and not mission.prompt:
                self.model.note("confirm sent, but no step is waiting for confirmation", EventLevel.warning)
        cmd = OperatorCommand(command=kind, operator=self.operator, step=step)
        self.commands_sent.append(cmd)
        self.run_worker(self._deliver(cmd), group="commands")

    async def _deliver(self, cmd: OperatorCommand) -> None:
        try:
            reply = await self.source.send_command(cmd)
        except LinkUnavailable as exc:
            self.model.note_reply(cmd.command.value, None, str(exc))
        else:
            self.model.note_reply(cmd.command.value, reply)
        self.render_all()

    async def action_quit(self) -> None:
        await self._close_source()
        self.exit()

    async def _close_source(self) -> None:
        if self.close_source_on_exit:
            await self.source.close()

    async def on_unmount(self) -> None:
        await self._close_source()

    @property
    def consumer_done(self) -> asyncio.Event:
        return self._consumer_done


def run_dashboard(source: DashboardSource, **kw: Any) -> None:
    """Run the dashboard in the terminal until the operator quits."""
    DashboardApp(source, **kw).run()
