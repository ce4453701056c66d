"""The arm drawn in the dashboard: side view (x–z) and top view (x–y) of the vehicle's frame {U}.

{U} is the kinematics' body frame: x forward, y left, z up (see :mod:`tiltx_mission.kinematics`).
Side view: forward to the right, up is up. Top view (looking down): forward to the right, the
vehicle's left (+y) is up. Both views share one fixed scale, set from the hardware profile (the
arm's full reach and the propeller discs), so the picture does not jump while the arm moves.

The backbone comes from the forward kinematics of the *measured* configuration
(:func:`backbone_points_u`), drawn on a braille canvas (2×4 dots per character cell).
"""

from __future__ import annotations

import functools
import itertools
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rich.style import Style
from rich.text import Span, Text

from tiltx_mission.messages import ArmConfig, MissionProgress, VehicleState
from tiltx_mission.profile import HardwareProfile

Point3 = tuple[float, float, float]

log = logging.getLogger(__name__)

_BRAILLE_BASE = 0x2800
# dot bit for (column 0..1, row 0..3) inside a cell
_DOT_BITS = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))


class BrailleCanvas:
    """A cols×rows character canvas with 2×4 dots per cell; later drawing wins a cell's colour.
    Pixel (0, 0) is the top-left dot."""

    def __init__(self, cols: int, rows: int) -> None:
        self.cols = max(1, cols)
        self.rows = max(1, rows)
        self.width = self.cols * 2
        self.height = self.rows * 4
        self._bits = [[0] * self.cols for _ in range(self.rows)]
        self._style: list[list[str]] = [[""] * self.cols for _ in range(self.rows)]
        self._chars: dict[tuple[int, int], tuple[str, str]] = {}

    def dot(self, x: float, y: float, style: str = "") -> None:
        ix, iy = math.floor(x), math.floor(y)
        if 0 <= ix < self.width and 0 <= iy < self.height:
            c, r = ix // 2, iy // 4
            self._bits[r][c] |= _DOT_BITS[ix % 2][iy % 4]
            if style:
                self._style[r][c] = style

    def line(self, x0: float, y0: float, x1: float, y1: float, style: str = "") -> None:
        # dot() inlined (the drawing's hot loop): the same points, the same dots
        n = max(1, int(max(abs(x1 - x0), abs(y1 - y0)) * 1.5))
        dx, dy = x1 - x0, y1 - y0
        width, height, bits, styles, floor = self.width, self.height, self._bits, self._style, math.floor
        for i in range(n + 1):
            t = i / n
            ix, iy = floor(x0 + dx * t), floor(y0 + dy * t)
            if 0 <= ix < width and 0 <= iy < height:
                c, r = ix // 2, iy // 4
                bits[r][c] |= _DOT_BITS[ix % 2][iy % 4]
                if style:
                    styles[r][c] = style

    def copy(self) -> BrailleCanvas:
        out = BrailleCanvas(self.cols, self.rows)
        out._bits = [row[:] for row in self._bits]
        out._style = [row[:] for row in self._style]
        out._chars = dict(self._chars)
        return out

    def polyline(self, pts: Sequence[tuple[float, float]], style: str = "") -> None:
        for (xa, ya), (xb, yb) in itertools.pairwise(pts):
            self.line(xa, ya, xb, yb, style)

    def circle(self, cx: float, cy: float, r: float, style: str = "") -> None:
        n = max(12, int(2 * math.pi * r * 1.5))
        for i in range(n):
            a = 2 * math.pi * i / n
            self.dot(cx + r * math.cos(a), cy + r * math.sin(a), style)

    def char(self, x: float, y: float, ch: str, style: str = "") -> None:
        """Put a character over the cell holding pixel (x, y) (markers, labels)."""
        c, r = math.floor(x) // 2, math.floor(y) // 4
        if 0 <= c < self.cols and 0 <= r < self.rows:
            self._chars[(r, c)] = (ch, style)

    def text(self, col: int, row: int, s: str, style: str = "") -> None:
        for i, ch in enumerate(s):
            if 0 <= col + i < self.cols and 0 <= row < self.rows:
                self._chars[(row, col + i)] = (ch, style)

    def lines(self) -> list[str]:
        out = []
        for r in range(self.rows):
            row = []
            for c in range(self.cols):
                if (r, c) in self._chars:
                    row.append(self._chars[(r, c)][0])
                else:
                    b = self._bits[r][c]
                    row.append(chr(_BRAILLE_BASE + b) if b else " ")
            out.append("".join(row))
        return out

    def row_cells(self, r: int) -> tuple[str, list[tuple[int, int, str]]]:
        """Row ``r`` as its characters and its runs of one style: ``(start, end, style)`` cell
        ranges, styled cells only."""
        chars = self._chars
        bits, styles = self._bits[r], self._style[r]
        out: list[str] = []
        runs: list[tuple[int, int, str]] = []
        run_style, run_start = "", 0
        for c in range(self.cols):
            hit = chars.get((r, c)) if chars else None
            if hit is not None:
                ch, style = hit
            else:
                b = bits[c]
                ch, style = (chr(_BRAILLE_BASE + b), styles[c]) if b else (" ", "")
            out.append(ch)
            if style != run_style:
                if run_style:
                    runs.append((run_start, c, run_style))
                run_style, run_start = style, c
        if run_style:
            runs.append((run_start, self.cols, run_style))
        return "".join(out), runs

    def row_text(self, r: int) -> Text:
        """Row ``r`` as a :class:`~rich.text.Text`, one span per run of one style."""
        plain, runs = self.row_cells(r)
        return Text(plain, spans=[Span(a, b, _style(st)) for a, b, st in runs])

    def to_text(self) -> Text:
        text = Text()
        for r in range(self.rows):
            text.append_text(self.row_text(r))
            if r < self.rows - 1:
                text.append("\n")
        return text


@functools.lru_cache(maxsize=64)
def _style(name: str) -> Style:
    return Style.parse(name)


# ---------------------------------------------------------------------------- kinematics
_MODELS: dict[int, tuple[HardwareProfile, Any]] = {}


def _arm_model(profile: HardwareProfile) -> Any:
    from tiltx_mission.kinematics import ArmModel

    hit = _MODELS.get(id(profile))
    if hit is not None and hit[0] is profile:
        return hit[1]
    model = ArmModel(profile)
    _MODELS[id(profile)] = (profile, model)
    return model


def backbone_points_u(profile: HardwareProfile, cfg: ArmConfig, n: int = 12) -> list[Point3]:
    """The arm's backbone in {U}: the hinge, the telescope end {T}, then points along the section
    to the tip {E}, from :meth:`tiltx_mission.kinematics.ArmModel.backbone_points_u` (the one
    implementation of the chain). A drawing never takes the dashboard down: on an error it is
    empty."""
    try:
        pts = _arm_model(profile).backbone_points_u(cfg.tilt_rad, cfg.extension_m, cfg.kappa_per_m, cfg.phi_rad, n + 2)
        return [(float(p[0]), float(p[1]), float(p[2])) for p in pts]
    except Exception:
        log.exception("ArmModel.backbone_points_u failed; no arm drawing")
        return []


# ---------------------------------------------------------------------------- the scene
@dataclass(frozen=True)
class WallInBody:
    """The mission's target in {U}: the point and the unit direction into the wall."""

    point_u: Point3
    direction_u: Point3
    is_wall: bool = True


def wall_in_body(mission: MissionProgress | None, vehicle: VehicleState | None) -> WallInBody | None:
    """Where ``mission.wall`` (NED: ``target_ned_m``, ``direction_ned``, ``hover_ned_m``,
    ``yaw_rad``) lies in {U}, from the vehicle's position and yaw (the planned hover point and
    yaw when they are not known). None without a wall or with an unreadable one."""
    if mission is None or not mission.wall:
        return None
    w = mission.wall
    try:
        target = [float(v) for v in w["target_ned_m"]]
        direction = [float(v) for v in w.get("direction_ned", (1.0, 0.0, 0.0))]
        if vehicle is not None and vehicle.position_ned_m is not None and vehicle.yaw_rad is not None:
            pos, yaw = list(vehicle.position_ned_m), vehicle.yaw_rad
        else:
            pos, yaw = [float(v) for v in w["hover_ned_m"]], float(w["yaw_rad"])
    except (KeyError, TypeError, ValueError):
        return None
    if len(target) != 3 or len(direction) != 3 or len(pos) != 3:
        return None
    cy, sy = math.cos(yaw), math.sin(yaw)

    def ned_to_u(v: Sequence[float]) -> Point3:
        fwd = cy * v[0] + sy * v[1]
        right = -sy * v[0] + cy * v[1]
        return (fwd, -right, -v[2])  # FRD → {U}: y left, z up

    d = ned_to_u(direction)
    n = math.sqrt(sum(c * c for c in d)) or 1.0
    rel = ned_to_u([target[i] - pos[i] for i in range(3)])
    return WallInBody(rel, (d[0] / n, d[1] / n, d[2] / n), bool(w.get("wall", True)))


STYLE_ARM = "bold cyan"
STYLE_TELESCOPE = "cyan"
STYLE_TIP = "bold bright_red"
STYLE_BODY = "white"
STYLE_PROP = "bright_black"
STYLE_WALL = "yellow"
STYLE_COMMANDED = "magenta"


@dataclass(frozen=True)
class ViewBox:
    """World rectangle shown by a view: horizontal a ∈ [a0, a1], vertical b ∈ [b0, b1] (b up)."""

    a0: float
    a1: float
    b0: float
    b1: float


def view_boxes(profile: HardwareProfile) -> tuple[ViewBox, ViewBox]:
    """The fixed (side, top) world boxes for ``profile``: full reach plus the propellers."""
    g, air = profile.geometry, profile.airframe
    hx, hy, hz = g.hinge_offset.m
    reach = g.s_m + g.extension_range_m[1] + g.section_length_m
    wb = air.wheelbase_radius_mm / 1000.0
    rp = air.propeller_radius_mm / 1000.0
    arm = math.radians(air.motor_arm_angle_deg)
    fx = wb * math.cos(arm) + rp
    fy = wb * math.sin(arm) + rp
    m = 0.03
    side = ViewBox(-fx - m, max(fx, hx + reach) + m, -(hz + reach) - m, 0.06 + m)
    top = ViewBox(
        -fx - m,
        max(fx, hx + reach) + m,
        -max(fy, abs(hy) + g.section_length_m) - m,
        max(fy, abs(hy) + g.section_length_m) + m,
    )
    return side, top


class _Projector:
    def __init__(self, box: ViewBox, canvas: BrailleCanvas, scale: float) -> None:
        self.box = box
        self.scale = scale
        # centre the box in the canvas
        self.ox = (canvas.width - (box.a1 - box.a0) * scale) / 2
        self.oy = (canvas.height - (box.b1 - box.b0) * scale) / 2

    def __call__(self, a: float, b: float) -> tuple[float, float]:
        return (self.ox + (a - self.box.a0) * self.scale, self.oy + (self.box.b1 - b) * self.scale)


def _fit(box: ViewBox, canvas: BrailleCanvas) -> float:
    return min(canvas.width / (box.a1 - box.a0), canvas.height / (box.b1 - box.b0))


WALL_VIEW_MAX_M = 0.6
"""A wall target up to this far beyond the arm's reach widens the views to show it."""


def _rotor_centres(profile: HardwareProfile) -> list[tuple[float, float]]:
    air = profile.airframe
    wb = air.wheelbase_radius_mm / 1000.0
    arm = math.radians(air.motor_arm_angle_deg)
    return [(sx * wb * math.cos(arm), sy * wb * math.sin(arm)) for sx in (1, -1) for sy in (1, -1)]


def draw_views(
    profile: HardwareProfile,
    cols: int,
    rows: int,
    measured: ArmConfig | None,
    *,
    commanded: ArmConfig | None = None,
    tip_u: Point3 | None = None,
    wall: WallInBody | None = None,
) -> Text:
    """Side and top view next to each other in ``cols``×``rows`` cells (labels on the first row)."""
    gap = 1
    side, top, side_box, top_box, scale = _layout(profile, cols, rows, wall)
    ps, pt = _Projector(side_box, side, scale), _Projector(top_box, top, scale)
    # body and propellers: the same for every drawing of this layout, drawn once
    side, top = (c.copy() for c in _body(profile, side, top, side_box, top_box, scale))
    # wall / target
    if wall is not None:
        _draw_wall(side, ps, top, pt, wall)
    # arm
    # the commanded arm (only where it differs), then the measured one on top of it
    if commanded is not None and commanded != measured:
        pts = backbone_points_u(profile, commanded)
        _draw_arm(side, [ps(p[0], p[2]) for p in pts], STYLE_COMMANDED, STYLE_COMMANDED)
        _draw_arm(top, [pt(p[0], p[1]) for p in pts], STYLE_COMMANDED, STYLE_COMMANDED)
    if measured is not None:
        pts = backbone_points_u(profile, measured)
        _draw_arm(side, [ps(p[0], p[2]) for p in pts], STYLE_TELESCOPE, STYLE_ARM)
        _draw_arm(top, [pt(p[0], p[1]) for p in pts], STYLE_TELESCOPE, STYLE_ARM)
        tip = tip_u if tip_u is not None else pts[-1]
        side.char(*ps(tip[0], tip[2]), "●", STYLE_TIP)
        top.char(*pt(tip[0], tip[1]), "●", STYLE_TIP)
    side.text(0, 0, "side", "dim")
    top.text(0, 0, "top", "dim")
    if measured is None:
        side.text(0, rows - 1, "no arm data", "dim italic")
    lines, spans, at = [], [], 0
    for r in range(rows):  # the two views' rows side by side, one Text, one span per run of a style
        a, a_runs = side.row_cells(r)
        b, b_runs = top.row_cells(r)
        spans += [Span(at + x, at + y, _style(st)) for x, y, st in a_runs]
        off = at + len(a) + gap
        spans += [Span(off + x, off + y, _style(st)) for x, y, st in b_runs]
        lines.append(a + " " * gap + b)
        at = off + len(b) + 1
    return Text("\n".join(lines), spans=spans)


_BODIES: dict[tuple[object, ...], tuple[HardwareProfile, BrailleCanvas, BrailleCanvas]] = {}


def _body(
    profile: HardwareProfile, side: BrailleCanvas, top: BrailleCanvas, side_box: ViewBox, top_box: ViewBox, scale: float
) -> tuple[BrailleCanvas, BrailleCanvas]:
    """The empty canvases with the vehicle's body and propellers drawn (kept per layout)."""
    key = (id(profile), side.cols, top.cols, side.rows, side_box, top_box, scale)
    hit = _BODIES.get(key)
    if hit is not None and hit[0] is profile:
        return hit[1], hit[2]
    ps, pt = _Projector(side_box, side, scale), _Projector(top_box, top, scale)
    rp = profile.airframe.propeller_radius_mm / 1000.0
    rotors = _rotor_centres(profile)
    for x, y in rotors:
        side.line(*ps(x - rp, 0.03), *ps(x + rp, 0.03), STYLE_PROP)
        top.circle(*pt(x, y), rp * pt.scale, STYLE_PROP)
        top.line(*pt(0.0, 0.0), *pt(x, y), STYLE_BODY)
    xs = [x for x, _ in rotors]
    side.line(*ps(min(xs), 0.0), *ps(max(xs), 0.0), STYLE_BODY)
    if len(_BODIES) >= 16:
        _BODIES.clear()
    _BODIES[key] = (profile, side, top)
    return side, top


def _layout(
    profile: HardwareProfile, cols: int, rows: int, wall: WallInBody | None
) -> tuple[BrailleCanvas, BrailleCanvas, ViewBox, ViewBox, float]:
    """The two views' canvases for ``cols``×``rows`` cells, their world boxes and the common
    scale (dots per metre)."""
    gap = 1
    wv = max(4, (cols - gap) // 2)
    side = BrailleCanvas(wv, rows)
    top = BrailleCanvas(max(4, cols - gap - wv), rows)
    side_box, top_box = view_boxes(profile)
    if wall is not None and side_box.a1 < wall.point_u[0] + 0.05 <= side_box.a1 + WALL_VIEW_MAX_M:
        a1 = wall.point_u[0] + 0.05
        side_box = ViewBox(side_box.a0, a1, side_box.b0, side_box.b1)
        top_box = ViewBox(top_box.a0, a1, top_box.b0, top_box.b1)
    scale = min(_fit(side_box, side), _fit(top_box, top))
    return side, top, side_box, top_box, scale


def drawing_key(
    profile: HardwareProfile,
    cols: int,
    rows: int,
    measured: ArmConfig | None,
    *,
    commanded: ArmConfig | None = None,
    tip_u: Point3 | None = None,
    wall: WallInBody | None = None,
) -> tuple[object, ...]:
    """What :func:`draw_views` draws, to the drawing's resolution: the configurations, the tip
    and the wall quantised to half a braille dot of these views (a move that shifts no dot by
    half a dot or more gives the same key, so it is no redraw). A dot is ≈ 1/50 of the views'
    width at 100 columns: the raw readings (0.1 mm, 0.06°) change on every state while the arm
    holds, the picture does not."""
    _s, _t, _sb, _tb, scale = _layout(profile, cols, rows, wall)
    h = 0.5 / scale  # half a dot, m
    g = profile.geometry
    length = g.section_length_m
    reach = g.s_m + g.extension_range_m[1] + length

    def cfg(c: ArmConfig | None) -> tuple[int, ...] | None:
        if c is None:
            return None
        bend = 0.5 * length * length * abs(c.kappa_per_m)  # the section tip's offset from straight, m
        return (
            round(c.tilt_rad * reach / h),
            round(c.extension_m / h),
            round(c.kappa_per_m * 0.5 * length * length / h),
            round(c.phi_rad * bend / h) if bend > h else 0,
        )

    def vec(v: Sequence[float] | None, step: float) -> tuple[int, ...] | None:
        return None if v is None else tuple(round(x / step) for x in v)

    w = None if wall is None else (vec(wall.point_u, h), vec(wall.direction_u, h), wall.is_wall)
    differs = commanded is not None and commanded != measured
    return (cols, rows, cfg(measured), cfg(commanded) if differs else None, differs, vec(tip_u, h), w)


def _draw_arm(canvas: BrailleCanvas, pts: list[tuple[float, float]], style_tel: str, style_arm: str) -> None:
    canvas.line(*pts[0], *pts[1], style_tel)
    canvas.polyline(pts[1:], style_arm)


def _draw_wall(side: BrailleCanvas, ps: _Projector, top: BrailleCanvas, pt: _Projector, wall: WallInBody) -> None:
    (tx, ty, tz), (dx, dy, _dz) = wall.point_u, wall.direction_u
    if wall.is_wall:
        # Top view: the wall is the line through the target, perpendicular to the direction.
        hn = math.hypot(dx, dy)
        if hn > 1e-6:
            ux, uy = -dy / hn, dx / hn
            span = 2.0
            top.line(*pt(tx - ux * span, ty - uy * span), *pt(tx + ux * span, ty + uy * span), STYLE_WALL)
        # Side view: where the wall plane crosses the body's x–z plane (if it faces us).
        if abs(dx) > 0.3:
            xw = tx + dy * ty / dx
            side.line(*ps(xw, ps.box.b0), *ps(xw, ps.box.b1), STYLE_WALL)
    side.char(*ps(tx, tz), "×", STYLE_WALL)
    top.char(*pt(tx, ty), "×", STYLE_WALL)


def describe(points: Iterable[Point3]) -> str:
    """A one-line description of backbone points (for logs and debugging)."""
    return " ".join(f"({x:+.3f},{y:+.3f},{z:+.3f})" for x, y, z in points)
