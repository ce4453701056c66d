"""The pilot-guidance panel of the dashboard (piloted flight, docs/piloted.md): what the pilot is
told, in type a spotter beside the pilot reads at a glance.

One line says what to do (``HOLD HERE`` on green, ``LAND`` on red, the offsets to fly on
yellow), under it the offsets to the hover point in the vehicle's own frame — forward, right,
down (m) and the yaw error (deg) — each in Textual's large :class:`~textual.widgets.Digits`, and
the loud message of a failsafe. The panel shows only in piloted flight (a ``StateMsg`` carrying
``guidance``); it reads :attr:`DashboardModel.guidance` and owns nothing else.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Digits, Static

from tiltx_mission.dashboard.model import DashboardModel
from tiltx_mission.messages import GuidanceCue, PilotGuidance

CUE_STYLE = {
    GuidanceCue.hold_here: "bold black on green",
    GuidanceCue.fly_to: "bold black on yellow",
    GuidanceCue.take_off: "bold white on blue",
    GuidanceCue.hold: "bold black on yellow",
    GuidanceCue.land: "bold white on red",
}

AXES = (("forward", "FWD m"), ("right", "RIGHT m"), ("down", "DOWN m"), ("yaw", "YAW deg"))


def _value(g: PilotGuidance, axis: str) -> str:
    if axis == "yaw":
        return "--" if g.yaw_error_rad is None else f"{math.degrees(g.yaw_error_rad):+.0f}"
    v = {"forward": g.forward_m, "right": g.right_m, "down": g.down_m}[axis]
    return "--" if v is None else f"{v:+.2f}"


def cue_line(g: PilotGuidance, width: int) -> Text:
    """The line that says what to do, spaced out and centred over ``width`` cells."""
    word = g.text if len(g.text) * 2 > width else " ".join(g.text)  # letter-spaced when it fits
    return Text(word.center(max(width, len(word))), style=CUE_STYLE.get(g.cue, "bold"), no_wrap=True)


class GuidancePanel(Vertical):
    """See the module docstring. ``show(model)`` redraws it."""

    DEFAULT_CSS = """
    GuidancePanel {
        height: 8;
        border: round $warning;
        border-title-color: $text;
        padding: 0 1;
        display: none;
    }
    GuidancePanel.-shown { display: block; }
    GuidancePanel #g-cue { height: 1; }
    GuidancePanel #g-axes { height: 4; }
    GuidancePanel .g-axis { width: 1fr; height: 4; }
    GuidancePanel .g-label { height: 1; color: $text-muted; }
    GuidancePanel Digits { width: auto; }
    GuidancePanel #g-msg { height: 1; }
    """

    def __init__(self, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.border_title = "pilot guidance"

    def compose(self) -> ComposeResult:
        yield Static("", id="g-cue")
        with Horizontal(id="g-axes"):
            for axis, label in AXES:
                with Vertical(classes="g-axis"):
                    yield Static(label, classes="g-label")
                    yield Digits("--", id=f"g-{axis}")
        yield Static("", id="g-msg")

    def show(self, model: DashboardModel) -> None:
        g = model.guidance
        self.set_class(g is not None, "-shown")
        if g is None or not self.is_mounted:
            return
        where = f" to '{g.target}'" if g.target else ""
        dist = "" if g.distance_m is None else f" · {g.distance_m:.2f} m off (tolerance {g.tolerance_m:g} m)"
        held = f" · held {g.held_s:.1f}/{g.stable_s:g} s" if g.stable_s and g.within_tolerance else ""
        self.border_title = f"pilot guidance{where}{dist}{held} · {g.flight_mode.value}"
        self.query_one("#g-cue", Static).update(cue_line(g, max(10, self.size.width - 4)))
        for axis, _ in AXES:
            self.query_one(f"#g-{axis}", Digits).update(_value(g, axis))
        msg = Text(g.message or "", style="bold red" if g.message else "", no_wrap=True, overflow="ellipsis")
        self.query_one("#g-msg", Static).update(msg)
