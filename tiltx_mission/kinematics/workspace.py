"""Workspace of Tilt-X: the reachable tip positions over tilt, extension and bending, the reach
figures the paper quotes, and the paper's four views (section "Workspace Enhancement").

Reach figures (in {U}, from the hub centre):
- *forward reach*: the largest x of the tip (ahead of the hub). The paper requires more than the
  wheelbase radius plus the propeller radius, 250 + 127 = 377 mm (``airframe.propeller_tip_radius_m``).
- *total reach*: the largest distance of the tip from the hub centre. The paper quotes 590 mm.

The sample includes the extremes exactly (tilt 0° and 90°, extension min and max, κ = 0), so the
maxima are the true ones, not grid estimates: the straight arm at full tilt and extension gives
the forward reach H_x + s + β_max + L.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from tiltx_mission.kinematics.model import ArmModel

F64 = NDArray[np.float64]

PAPER_TOTAL_REACH_M = 0.590
"""The total reach the paper reports (its Fig. "Workspace of the Tilt-X system")."""


def sample_workspace(
    model: ArmModel, n_tilt: int = 19, n_extension: int = 4, n_bend: int = 11, n_phi: int = 36
) -> tuple[F64, F64]:
    """Tip positions (N, 3) in {U} and the configurations (N, 4) on a regular grid of the limits."""
    lo_t, hi_t = model.profile.geometry.tilt_range_rad
    lo_e, hi_e = model.profile.geometry.extension_range_m
    kmax = model.profile.limits.max_curvature_per_m
    al = np.linspace(lo_t, hi_t, n_tilt)
    be = np.linspace(lo_e, hi_e, n_extension)
    ka = np.linspace(0.0, kmax, n_bend)
    ph = np.linspace(-math.pi, math.pi, n_phi, endpoint=False)
    grids = np.meshgrid(al, be, ka, ph, indexing="ij")
    cfg = np.stack([g.ravel() for g in grids], axis=-1)
    cfg = cfg[model.within_limits(*cfg.T)]
    return model.tip_position_u(*cfg.T), cfg


@dataclass(frozen=True)
class ReachReport:
    forward_reach_m: float
    required_forward_reach_m: float
    total_reach_m: float
    paper_total_reach_m: float
    hinge_reach_m: float
    """Largest tip distance from the hinge, s + β_max + L."""
    x_span_m: tuple[float, float]
    y_span_m: tuple[float, float]
    z_span_m: tuple[float, float]
    section_length_m: float
    hinge_offset_m: tuple[float, float, float]
    samples: int

    @property
    def forward_margin_m(self) -> float:
        return self.forward_reach_m - self.required_forward_reach_m

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["forward_margin_m"] = self.forward_margin_m
        return d

    def lines(self) -> list[str]:
        mm = 1e3
        ok = "meets" if self.forward_margin_m > 0 else "DOES NOT meet"
        need_l = self.paper_total_reach_m - (self.hinge_reach_m - self.section_length_m)
        hx, hy, hz = (v * mm for v in self.hinge_offset_m)
        return [
            f"forward reach (tip x ahead of the hub): {self.forward_reach_m * mm:.1f} mm; "
            f"required > {self.required_forward_reach_m * mm:.0f} mm (wheelbase radius + propeller radius): "
            f"{ok} it by {self.forward_margin_m * mm:+.1f} mm",
            f"total reach (tip distance from the hub): {self.total_reach_m * mm:.1f} mm; "
            f"the paper reports {self.paper_total_reach_m * mm:.0f} mm",
            f"  hinge to tip at most s + beta_max + L = {self.hinge_reach_m * mm:.1f} mm with the profile's "
            f"L = {self.section_length_m * mm:.0f} mm and hinge offset ({hx:.0f}, {hy:.0f}, {hz:.0f}) mm "
            "(both PLACEHOLDER values, the paper gives neither);",
            f"  {self.paper_total_reach_m * mm:.0f} mm from the hinge would need L = {need_l * mm:.0f} mm, "
            f"so the difference comes from the placeholder L (or the paper measures reach differently).",
            f"workspace extent in {{U}}: x {self.x_span_m[0] * mm:.0f}..{self.x_span_m[1] * mm:.0f} mm, "
            f"y {self.y_span_m[0] * mm:.0f}..{self.y_span_m[1] * mm:.0f} mm, "
            f"z {self.z_span_m[0] * mm:.0f}..{self.z_span_m[1] * mm:.0f} mm ({self.samples} samples)",
        ]


def reach_report(model: ArmModel, points: F64 | None = None) -> ReachReport:
    pts = sample_workspace(model)[0] if points is None else points
    g = model.profile.geometry
    return ReachReport(
        forward_reach_m=float(pts[:, 0].max()),
        required_forward_reach_m=model.profile.airframe.propeller_tip_radius_m,
        total_reach_m=float(np.linalg.norm(pts, axis=-1).max()),
        paper_total_reach_m=PAPER_TOTAL_REACH_M,
        hinge_reach_m=g.s_m + g.extension_range_m[1] + g.section_length_m,
        x_span_m=(float(pts[:, 0].min()), float(pts[:, 0].max())),
        y_span_m=(float(pts[:, 1].min()), float(pts[:, 1].max())),
        z_span_m=(float(pts[:, 2].min()), float(pts[:, 2].max())),
        section_length_m=g.section_length_m,
        hinge_offset_m=g.hinge_offset.m,
        samples=int(pts.shape[0]),
    )


def plot_workspace(model: ArmModel, path: str | Path, points: F64 | None = None) -> Path:
    """The paper's four views of the workspace to a PNG: (a) isometric coloured by the distance
    from the hub, (b) front X–Z, (c) top X–Y, (d) side Y–Z; in {U}, mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = sample_workspace(model)[0] if points is None else points
    mm = pts * 1e3
    dist = np.linalg.norm(mm, axis=-1)
    need = model.profile.airframe.propeller_tip_radius_m * 1e3
    hinge = np.array([model.hinge_offset[0], model.hinge_offset[1], -model.hinge_offset[2]]) * 1e3

    fig = plt.figure(figsize=(12, 10), dpi=100)
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    sc = ax.scatter(mm[:, 0], mm[:, 1], mm[:, 2], c=dist, cmap="viridis", s=1, alpha=0.5)
    ax.scatter([0], [0], [0], c="red", s=30, marker="x")
    ax.set_xlabel("x fwd [mm]")
    ax.set_ylabel("y left [mm]")
    ax.set_zlabel("z up [mm]")
    ax.view_init(elev=25, azim=-135)
    ax.set_box_aspect((np.ptp(mm[:, 0]), np.ptp(mm[:, 1]), np.ptp(mm[:, 2])))
    ax.set_title("(a) isometric, colour = distance from hub")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="distance from hub [mm]")
    views = [
        (2, "(b) front view X–Z", 0, 2, "x fwd [mm]", "z up [mm]"),
        (3, "(c) top view X–Y", 0, 1, "x fwd [mm]", "y left [mm]"),
        (4, "(d) side view Y–Z", 1, 2, "y left [mm]", "z up [mm]"),
    ]
    for idx, title, i, j, xl, yl in views:
        a2 = fig.add_subplot(2, 2, idx)
        a2.scatter(mm[:, i], mm[:, j], c=dist, cmap="viridis", s=1, alpha=0.3)
        a2.plot([0], [0], "rx", label="hub {U}")
        a2.plot([hinge[i]], [hinge[j]], "k+", markersize=10, label="hinge {H}")
        if i == 0:
            a2.axvline(need, color="tab:red", linestyle="--", linewidth=1, label=f"{need:.0f} mm (rotor tips)")
        a2.set_xlabel(xl)
        a2.set_ylabel(yl)
        a2.set_aspect("equal", adjustable="datalim")
        a2.grid(True, linewidth=0.3)
        a2.set_title(title)
        a2.legend(loc="best", fontsize=8)
    fig.suptitle(f"Tilt-X workspace ({model.profile.name}), frame {{U}}: x forward, y left, z up")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out
