"""The dashboard's panels. Each renders from a :class:`~tiltx_mission.dashboard.model.DashboardModel`
in :meth:`show`; content lines are ordered by importance, so a small terminal clips the least
important ones. Human units at this edge: degrees, millimetres, percent."""

from __future__ import annotations

import math
from typing import TypedDict

from rich.table import Table
from rich.text import Text
from textual.content import Content
from textual.geometry import Region
from textual.strip import Strip
from textual.visual import Visual, visualize
from textual.widget import Widget
from textual.widgets import RichLog

from tiltx_mission.dashboard.drawing import Point3, WallInBody, draw_views, drawing_key, wall_in_body
from tiltx_mission.dashboard.model import (
    BATTERY_BAD,
    BATTERY_WARN,
    DashboardModel,
    LogLine,
    hardware_error_names,
    servo_problems,
)
from tiltx_mission.messages import ArmConfig, EventLevel, FlightMode, MoveStatus, RunState, StepStatus
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile


def fmt_age(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min"


def fmt_clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--"
    s = int(max(0.0, seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


def _num(v: float | None, fmt: str, unit: str = "") -> str:
    return "—" if v is None else f"{v:{fmt}}{unit}"


def servo_table(
    columns: list[tuple[str, bool]], rows: list[list[Text]], width: int, style: str, header_style: str
) -> Text | Table:
    """The servo panel's table: a header and one line per servo, each column as wide as its
    widest cell and one space after it (the last one none), right-justified where asked. Laid out
    as one :class:`~rich.text.Text` — what a borderless rich ``Table`` draws, cell for cell and
    style for style (``tests/dashboard/test_servo_names.py`` compares the two), without the
    table's render through a console on every repaint (most of the dashboard's CPU while the
    servos move: they change on every redraw). A table wider than ``width`` is the rich
    ``Table`` itself, which shrinks its columns; so is a stale one (``style`` set: the table
    draws its cells without it, where the panel would grey a ``Text`` all over)."""
    widths = [max([len(h)] + [r[k].cell_len for r in rows]) for k, (h, _) in enumerate(columns)]
    if style or sum(widths) + len(widths) - 1 > width:
        table = Table(box=None, pad_edge=False, padding=(0, 1, 0, 0), show_edge=False, expand=False,
                      header_style=header_style, style=style)  # fmt: skip
        for h, right in columns:
            table.add_column(h, justify="right" if right else "left", no_wrap=True)
        for r in rows:
            table.add_row(*r)
        return table
    out = Text(no_wrap=True, overflow="ellipsis", end="")
    last = len(columns) - 1
    # the header line is one span of the header style, the spaces between its cells too
    out.append(" ".join(h.rjust(widths[k]) if right else h.ljust(widths[k]) for k, (h, right) in enumerate(columns)),
               header_style)  # fmt: skip
    for r in rows:
        out.append("\n")
        for k, (_, right) in enumerate(columns):
            c = r[k].copy()  # padded within its own style, as a table cell is
            if right:
                c.pad_left(widths[k] - c.cell_len)
            else:
                c.pad_right(widths[k] - c.cell_len)
            out.append_text(c)
            if k < last:
                out.append(" ")
    return out


LEVEL_STYLE = {
    EventLevel.debug: "dim",
    EventLevel.info: "",
    EventLevel.warning: "yellow",
    EventLevel.error: "bold red",
    EventLevel.critical: "bold white on red",
}
RUN_STYLE = {
    RunState.starting: "cyan",
    RunState.running: "bold green",
    RunState.paused: "bold yellow",
    RunState.waiting_confirm: "bold black on yellow",
    RunState.failsafe: "bold white on red",
    RunState.completed: "bold green",
    RunState.aborted: "bold red",
    RunState.failed: "bold red",
}
STEP_MARK = {
    StepStatus.pending: ("·", "dim"),
    StepStatus.running: ("▶", "bold green"),
    StepStatus.waiting: ("?", "bold black on yellow"),
    StepStatus.done: ("✓", "green"),
    StepStatus.failed: ("✗", "bold red"),
    StepStatus.skipped: ("-", "dim"),
    StepStatus.aborted: ("✗", "red"),
}


STALE_STYLE = "bright_black"
"""A stale servo table's style (a rich ``Table``, drawn by rich); stale text is the panel's -stale style."""
_NOTHING = object()


class Panel(Widget):
    """A bordered panel whose title carries the staleness ("stale 3.2 s").

    Drawn line by line (textual's line API, :meth:`render_line`): a redraw whose content changed
    repaints only the lines that changed, each converted to its strip once. A ``Static`` re-renders
    its whole content, borders and title included, on every update — that was most of the
    dashboard's CPU, while a state every 0.5 s changes two or three of a panel's lines (the ages,
    a position). A line is drawn exactly as a ``Static`` draws it (the same textual conversion, one
    line at a time: ``tests/dashboard/test_panel_lines.py`` compares the two); content that is not
    a :class:`~rich.text.Text` (the servos' rich ``Table``) is drawn whole."""

    PART: str | None = None
    TITLE = ""
    LINE_CACHE = 256
    """strips kept per panel (a line shown again, an age going back and forth, is not converted again)"""

    def __init__(self, **kw: object) -> None:
        super().__init__(classes="panel", **kw)  # type: ignore[arg-type]
        self.border_title = self.TITLE
        # no links in a panel: textual would copy every strip drawn to style them (Strip._apply_link_style)
        self.set_reactive(Widget.auto_links, False)
        self._shown_key: object = _NOTHING
        self._content: Text | Table = Text("")
        self._lines: list[Text] | None = []  # the content's lines (None: drawn whole)
        self._line_keys: list[object] = []
        self._strips: dict[object, Strip] = {}  # line key → strip, for _strips_for
        self._strips_for: tuple[int, object] | None = None  # (width, visual style) of the strips
        self._whole: list[Strip] | None = None  # a content drawn whole: its strips
        self.updates = 0
        """how many times the panel's content was replaced (a redraw of the panel)"""
        self.lines_drawn = 0
        """how many content lines were converted to strips (tests and the load measurement)"""

    @property
    def content(self) -> Text | Table:
        """What the panel shows now."""
        return self._content

    def render(self) -> Text | Table:
        return self._content  # (textual's own uses: selection, sizes; the panel draws in render_line)

    def show(self, model: DashboardModel) -> None:
        """Redraw the panel from ``model`` — only when what it shows changed: a panel whose
        :meth:`key` (what it is drawn from) or whose content is the same as last time is left as
        it is, so the terminal repaints nothing for it, and of a changed content only the lines
        that changed are repainted (the repaint was most of the dashboard's CPU: a state every
        0.1 s changes few of the characters on the screen)."""
        if self.PART is not None:
            stale = model.stale(self.PART)
            self.set_class(stale, "-stale")
            age = model.age(self.PART)
            if age is None:
                title = f"{self.TITLE} · no data"
            elif stale:
                title = f"{self.TITLE} stale {fmt_age(age).replace(' ', '')}"
            else:
                title = self.TITLE
            if self.border_title != title:
                self.border_title = title
        key = self.key(model)
        if key is not None:
            key = (key, self.has_class("-stale"), self.content_size)
            if key == self._shown_key:
                return
        content = self.build(model)
        if self.has_class("-stale") and isinstance(content, Text):
            # Stale data loses its colours (a red "ARMED" from 10 s ago is not news): all grey, in
            # the panel's -stale style (dashboard.tcss). (A Text style "bright_black" has no effect
            # in textual, which does not know that colour name — it tried to parse it, failing,
            # on every repaint.)
            content = Text(content.plain, no_wrap=True, overflow="ellipsis")
        self._shown_key = key if key is not None else _NOTHING
        if isinstance(content, Text) and isinstance(self._content, Text) and content == self._content:
            return
        self.updates += 1
        self._set_content(content)

    def _set_content(self, content: Text | Table) -> None:
        """Show ``content``; repaint the lines that differ from what is shown (no layout pass: the
        panels' sizes come from the layout, never from their content)."""
        self._content = content
        self._whole = None
        width, height = self.size
        if not isinstance(content, Text):
            self._lines, self._line_keys = None, []
            self.refresh()
            return
        lines = list(content.split("\n", allow_blank=True))
        keys: list[object] = [(line.plain, tuple(line.spans), str(line.style)) for line in lines]
        old = self._line_keys if self._lines is not None else None
        self._lines, self._line_keys = lines, keys
        if old is None or not width or not height:
            self.refresh()
            return
        n = min(height, max(len(old), len(keys)))
        changed = [y for y in range(n) if y >= len(old) or y >= len(keys) or old[y] != keys[y]]
        if changed:
            self.refresh(*(Region(0, y, width, 1) for y in changed))

    def render_line(self, y: int) -> Strip:
        width, height = self.size
        style = self.visual_style
        if self._strips_for != (width, style):
            self._strips_for = (width, style)
            self._strips.clear()
            self._whole = None
        if self._lines is None:  # not a Text: drawn whole, as a Static draws it
            if self._whole is None:
                self._whole = Visual.to_strips(self, visualize(self, self._content), width, height, style)
            strips = self._whole
            return strips[y] if y < len(strips) else Strip.blank(width, style.rich_style)
        if y >= len(self._lines):
            return Strip.blank(width, style.rich_style)
        key = (y, self._line_keys[y])
        strip = self._strips.get(key)
        if strip is None:
            line = Content.from_rich_text(self._lines[y], console=self.app.console)
            drawn = Visual.to_strips(self, line, width, 1, style)
            strip = drawn[0] if drawn else Strip.blank(width, style.rich_style)
            if y and drawn:
                strip = strip.apply_offsets(0, y)  # the cells' (x, y) for text selection, as in a whole render
            if len(self._strips) >= self.LINE_CACHE:
                self._strips.clear()
            self._strips[key] = strip
            self.lines_drawn += 1
        return strip

    def key(self, model: DashboardModel) -> object:
        """What the panel is drawn from, hashable and comparable, for a panel whose content
        costs to build (None: build it every time and compare the content)."""
        return None

    def build(self, model: DashboardModel) -> Text | Table:
        return Text("")


class VehiclePanel(Panel):
    PART = "vehicle"
    TITLE = "vehicle"

    def build(self, model: DashboardModel) -> Text:
        v = model.vehicle
        t = Text(no_wrap=True, overflow="ellipsis")
        if v is None:
            t.append("waiting for vehicle state", "dim")
            return t
        mode_style = "bold" if v.flight_mode != FlightMode.unknown else "dim"
        t.append(v.flight_mode.value, mode_style)
        t.append(" ")
        t.append("ARMED" if v.armed else "disarmed", "bold red" if v.armed else "dim")
        t.append(" ")
        t.append("in air" if v.in_air else "on ground", "bold" if v.in_air else "dim")
        if not v.connected:
            t.append("  PX4 LOST", "bold white on red")
        p = v.position_ned_m
        t.append("\nNED ")
        t.append("—" if p is None else f"{p[0]:+.1f} {p[1]:+.1f} {p[2]:+.1f} m")
        d = model.hold_distance_m()
        t.append("\nto hold ")
        t.append(_num(d, ".2f", " m"), "" if d is None or d < 0.5 else "yellow")
        t.append("\nbatt ")
        b = v.battery_remaining
        b_style = "" if b is None else ("bold red" if b < BATTERY_BAD else "yellow" if b < BATTERY_WARN else "green")
        t.append(_num(None if b is None else b * 100, ".0f", "%"), b_style)
        t.append(" " + _num(v.battery_voltage_v, ".1f", " V"))
        t.append("\nGPS ")
        fix = v.gps_fix_type or "—"
        t.append(fix, "" if fix.upper().startswith(("FIX_3D", "3D", "RTK")) else "yellow")
        t.append(f" {v.gps_satellites} sats" if v.gps_satellites is not None else "")
        if v.vision is not None:  # the mocap bridge to PX4 (issue #24)
            vis = v.vision
            t.append("\nmocap ")
            t.append(
                vis.state,
                "green" if vis.state == "tracking" else "bold white on red" if vis.state == "lost" else "yellow",
            )
            t.append(f" {vis.rate_hz:.0f} Hz " + _num(vis.latency_ms_p50, ".1f", " ms"))
        t.append("\nhb ")
        hb = v.heartbeat_age_s
        t.append(fmt_age(hb), "" if hb is None or hb < 1.0 else "bold red")
        t.append(" · link ")
        la = model.link_age()
        fresh = model.ended or (model.connected and (la or 0) <= model.stale_after_s)
        t.append(fmt_age(la), "" if fresh else "bold red")
        # more room, more detail
        vel = v.velocity_ned_m_s
        if vel is not None:
            t.append(f"\nvel {vel[0]:+.2f} {vel[1]:+.2f} {vel[2]:+.2f} m/s")
        if v.yaw_rad is not None:
            t.append(f"\nyaw {math.degrees(v.yaw_rad):.0f}°")
        if v.relative_altitude_m is not None:
            t.append(f"  alt {v.relative_altitude_m:.1f} m")
        t.append("\nhealth ")
        for name, ok in (
            ("gpos", v.health_global_position_ok),
            ("lpos", v.health_local_position_ok),
            ("home", v.health_home_position_ok),
            ("arm", v.health_armable),
        ):
            t.append(name + ("✓ " if ok else "✗ "), "green" if ok else "yellow")
        if v.last_status_text:
            t.append(f"\n{v.last_status_text}", "italic")
        return t


class ArmPanel(Panel):
    PART = "manipulator"
    TITLE = "manipulator"

    def build(self, model: DashboardModel) -> Text:
        m = model.manipulator
        t = Text(no_wrap=True, overflow="ellipsis")
        if m is None:
            t.append("waiting for arm state", "dim")
            return t
        st_style = {MoveStatus.fault: "bold white on red", MoveStatus.paused: "yellow", MoveStatus.moving: "green"}
        t.append(m.status.value, st_style.get(m.status, "bold"))
        if m.move:
            t.append(f" {m.move}")
        if m.move_progress is not None:
            t.append(f" {m.move_progress * 100:.0f}%")
        if m.stowed:
            t.append(" stowed", "dim")
        c = m.measured
        if c is None:
            t.append("\nno measured configuration", "dim")
        else:
            t.append(f"\ntilt {math.degrees(c.tilt_rad):.1f}° ext {c.extension_m * 1000:.1f}mm")
            t.append(f"\nκ {c.kappa_per_m:5.2f}/m  φ {math.degrees(c.phi_rad):6.1f}°")
        tip = m.tip_position_u_m
        t.append("\ntip ")
        t.append("—" if tip is None else f"{tip[0]:+.2f} {tip[1]:+.2f} {tip[2]:+.2f} m")
        t.append("\ntrack err ")
        e = m.tracking_error_rad
        t.append(_num(None if e is None else math.degrees(e), ".1f", "°"))
        if m.fault:
            t.append(f"\n{m.fault}", "bold red")
        cmd = m.commanded
        if cmd is not None and cmd != m.measured:
            t.append("\ncmd ", "magenta")
            t.append(
                f"{math.degrees(cmd.tilt_rad):.1f}° {cmd.extension_m * 1000:.1f} mm "
                f"κ {cmd.kappa_per_m:.2f} φ {math.degrees(cmd.phi_rad):.0f}°",
                "magenta",
            )
        return t


class MissionPanel(Panel):
    PART = "mission"
    TITLE = "mission"

    def build(self, model: DashboardModel) -> Text:
        m = model.mission
        t = Text(no_wrap=True, overflow="ellipsis")
        if m is None:
            t.append("waiting for mission progress", "dim")
            return t
        t.append(m.state.value.upper().replace("_", " "), RUN_STYLE.get(m.state, "bold"))
        t.append(f" {m.mission}")
        n = len(m.steps)
        cur = m.current
        t.append(f"\nstep {'-' if cur is None else cur + 1}/{n}  ")
        t.append(fmt_clock(m.elapsed_s))
        t.append(" / ~" + fmt_clock(m.estimate_total_s) if m.estimate_total_s is not None else "")
        prompt = model.waiting_prompt
        rows = max(1, (self.content_size.height or 6) - 2 - (1 if prompt else 0))
        if m.steps:
            i0 = 0 if cur is None else max(0, min(cur - 1, n - rows))
            for step in m.steps[i0 : i0 + rows]:
                mark, style = STEP_MARK.get(step.status, ("·", ""))
                t.append("\n")
                t.append(mark, style)
                t.append(f" {step.index + 1} ", "bold" if step.index == cur else "")
                t.append(step.label, "bold" if step.index == cur else "dim" if step.status == StepStatus.done else "")
                if step.index == cur and step.estimate_s is not None:
                    t.append(f" ~{fmt_clock(step.estimate_s)}", "dim")
        if prompt:
            t.append("\n")
            t.append(f"? {prompt} [c]", "bold black on yellow")
        return t


class ServoPanel(Panel):
    PART = "manipulator"
    TITLE = "servos"

    def __init__(self, profile: HardwareProfile, **kw: object) -> None:
        super().__init__(**kw)
        self.profile = profile

    def key(self, model: DashboardModel) -> object:
        m = model.manipulator
        if m is None or not m.servos:
            return ()
        # the values as shown (rounded as the cells are): a new reading that shows the same is no redraw
        return tuple(
            (
                s.role,
                s.id,
                s.online,
                _r(s.position_rad, 0.1),
                _r(s.goal_position_rad, 0.1),
                _r(s.velocity_rad_s, 1.0),
                None if s.current_a is None else round(s.current_a * 1000),
                None if s.temperature_c is None else round(s.temperature_c),
                None if s.voltage_v is None else round(s.voltage_v, 1),
                s.hardware_error,
                s.alert,
                s.torque_enabled,
            )
            for s in m.servos
        )

    def build(self, model: DashboardModel) -> Text | Table:
        m = model.manipulator
        if m is None or not m.servos:
            return Text("no servo data", "dim")
        width = self.content_size.width or 36
        wide = width >= 60
        stale = self.has_class("-stale")
        # (header, right-justified) of each column
        columns: list[tuple[str, bool]] = [("servo", False), ("pos°", True)]
        if wide:
            columns += [("goal°", True), ("vel°/s", True)]
        columns += [("mA", True), ("°C", True), ("V", True), ("err", False)]
        if wide:
            columns.append(("torque", False))
        rows: list[list[Text]] = []
        order = {r: i for i, r in enumerate(SERVO_ROLES)}
        for s in sorted(m.servos, key=lambda s: order.get(s.role, 99)):
            limit = None
            if s.role in SERVO_ROLES:
                limit = self.profile.servos.axis(s.role).current_limit_ma / 1000.0
            bad = servo_problems(s, limit)

            def cell(text: str, key: str, bad: dict[str, str] = bad) -> Text:
                sev = None if stale else bad.get(key)
                return Text(text, "bold white on red" if sev == "bad" else "black on yellow" if sev == "warn" else "")

            # the profile's role names, as the flags (--fault overload:telescope), logs and docs say them
            name = s.role + (f"#{s.id}" if wide else "")
            row: list[Text] = [cell(name if s.online else f"{name} off", "online")]
            row.append(Text(_num(None if s.position_rad is None else math.degrees(s.position_rad), ".1f")))
            if wide:
                g = s.goal_position_rad
                row.append(Text(_num(None if g is None else math.degrees(g), ".1f")))
                vv = s.velocity_rad_s
                row.append(Text(_num(None if vv is None else math.degrees(vv), ".0f")))
            row.append(cell(_num(None if s.current_a is None else s.current_a * 1000, ".0f"), "current"))
            row.append(cell(_num(s.temperature_c, ".0f"), "temperature"))
            row.append(cell(_num(s.voltage_v, ".1f"), "voltage"))
            errs = hardware_error_names(s.hardware_error)
            if s.alert and not errs:
                errs = ["alert"]
            row.append(cell(",".join(errs) if errs else "ok", "error"))
            if wide:
                row.append(Text({True: "on", False: "off", None: "—"}[s.torque_enabled]))
            rows.append(row)
        return servo_table(columns, rows, width, STALE_STYLE if stale else "", STALE_STYLE if stale else "bold")


class DrawingArgs(TypedDict):
    """:func:`draw_views`'s and :func:`drawing_key`'s arguments after the profile: the key is
    made from exactly what the drawing is drawn from."""

    cols: int
    rows: int
    measured: ArmConfig | None
    commanded: ArmConfig | None
    tip_u: Point3 | None
    wall: WallInBody | None


class DrawingPanel(Panel):
    PART = "manipulator"
    TITLE = "arm (side · top)"

    def __init__(self, profile: HardwareProfile, **kw: object) -> None:
        super().__init__(**kw)
        self.profile = profile
        self._args_from: tuple[object, ...] = ()  # the model's parts self._args were made from
        self._args: DrawingArgs | None = None

    def key(self, model: DashboardModel) -> object:
        # the arm as drawn: what moves no braille dot by half a dot is no redraw
        return drawing_key(self.profile, **self._drawing_args(model))

    def build(self, model: DashboardModel) -> Text:
        return draw_views(self.profile, **self._drawing_args(model))

    def _drawing_args(self, model: DashboardModel) -> DrawingArgs:
        """What the arm is drawn from, made once for :meth:`key` and :meth:`build` of a redraw
        (and kept while the panel's size and the parts stay: the model replaces a part whole when
        a state brings it, so the same part objects are the same arguments)."""
        cols, rows = self._cells()
        m, mission, vehicle = parts = (model.manipulator, model.mission, model.vehicle)
        args = self._args
        if (
            args is None
            or (args["cols"], args["rows"]) != (cols, rows)
            or any(a is not b for a, b in zip(parts, self._args_from, strict=True))
        ):
            args = self._args = DrawingArgs(
                cols=cols,
                rows=rows,
                measured=None if m is None else m.measured,
                commanded=None if m is None else m.commanded,
                tip_u=None if m is None else m.tip_position_u_m,
                wall=wall_in_body(mission, vehicle),
            )
            self._args_from = parts
        return args

    def _cells(self) -> tuple[int, int]:
        size = self.content_size
        return max(8, size.width or 36), max(2, size.height or 6)


def _r(v: float | None, step_deg: float) -> float | None:
    """An angle (rad) as shown, in steps of ``step_deg`` degrees."""
    return None if v is None else round(math.degrees(v) / step_deg)


class EventLog(RichLog):
    """Events, safety decisions, link changes and command replies, newest at the bottom."""

    def __init__(self, **kw: object) -> None:
        super().__init__(wrap=False, markup=False, highlight=False, max_lines=2000, auto_scroll=True, **kw)  # type: ignore[arg-type]
        self.border_title = "events"
        self._shown = 0

    def show(self, model: DashboardModel) -> None:
        new = model.log_serial - self._shown
        if new <= 0:
            return
        lines = list(model.log)[-min(new, len(model.log)) :]
        for line in lines:
            self.write(format_log_line(line))
        self._shown = model.log_serial


def format_log_line(line: LogLine) -> Text:
    t = Text(no_wrap=True)
    t.append("        " if line.t_s is None else f"{line.t_s:7.1f} ", "dim")
    style = LEVEL_STYLE.get(line.level, "")
    if line.kind == "safety":
        t.append("SAFETY ", "bold white on red")
        t.append(line.text, "bold red")
        return t
    t.append(f"{line.source}: ", "bold" if line.kind != "link" else "cyan")
    t.append(line.text, style)
    return t
