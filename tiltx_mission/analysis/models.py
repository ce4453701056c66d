"""Model against measured, per slice, for constant curvature and the calibrated physical model,
and the residuals by direction (the paper asks which component of the error dominates).

For every propellers-off hold with measurements: the measured tip ``p̄`` (mean over the hold, in
{U}); the constant-curvature tip (the model pose stored in the sample); and, when a calibrated
profile is given, the calibrated physical model's tip for the motor angles the run commanded
(``ArmModel(run profile).config_to_motors(commanded)`` → ``PhysicalArm(calibrated).solve``).
The residual is ``r = p̄ − model``.

Directions of a residual:

* {U}: x forward, y left, z up;
* the section's own: **axial** ``a`` = the section base's axis (−z of {T}, the straight arm's
  direction, in {U}: ``R_y(−α) (0, 0, −1)``), **radial** ``ρ`` = in the bending plane, away from
  the axis (``R_y(−α) (cos φ, sin φ, 0)``), **tangential** ``τ = ρ × a = R_y(−α) (−sin φ, cos φ, 0)``
  (across the bending plane), with α, φ the commanded ones (orthonormal; ρ, τ, −a right-handed).

Per slice row (experiment, tilt, extension, slice): hold count, mean and population σ of ``‖r‖``
for each model, and the RMS of each component (mm). ``dominant`` names, per model, the component
with the largest RMS over all holds.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.analysis.bench import BASELINE, Measured
from tiltx_mission.kinematics.model import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
COMPONENTS_U = ("x", "y", "z")
COMPONENTS_SECTION = ("radial", "tangential", "axial")
CC = "constant_curvature"
CALIBRATED = "calibrated"


def section_axes_u(tilt_rad: F64, phi_rad: F64) -> F64:
    """(n, 3, 3): rows radial, tangential, axial in {U} for commanded tilts and bend-plane angles."""
    ca, sa = np.cos(tilt_rad), np.sin(tilt_rad)
    cp, sp = np.cos(phi_rad), np.sin(phi_rad)

    def to_u(v: F64) -> F64:  # R_y(−α) v, v in {T} (same axes as {B})
        return np.stack([ca * v[:, 0] - sa * v[:, 2], v[:, 1], sa * v[:, 0] + ca * v[:, 2]], axis=-1)

    z = np.zeros_like(cp)
    radial = to_u(np.stack([cp, sp, z], axis=-1))
    tangential = to_u(np.stack([-sp, cp, z], axis=-1))
    axial = to_u(np.stack([z, z, -np.ones_like(cp)], axis=-1))
    return np.stack([radial, tangential, axial], axis=1)


@dataclass
class ModelStats:
    mean_mm: float
    std_mm: float
    rms_u_mm: tuple[float, float, float]
    rms_section_mm: tuple[float, float, float]


@dataclass
class SliceComparison:
    experiment: str
    tilt_deg: float
    extension_mm: float
    slice: int
    n_holds: int
    models: dict[str, ModelStats]


@dataclass
class Comparison:
    rows: list[SliceComparison] = field(default_factory=list)
    overall: dict[str, ModelStats] = field(default_factory=dict)
    residual_u_m: dict[str, F64] = field(default_factory=dict)
    """per model, (n, 3) residuals of every hold in {U}"""
    residual_section_m: dict[str, F64] = field(default_factory=dict)
    """per model, (n, 3) radial, tangential, axial"""
    slices: NDArray[np.int_] = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def models(self) -> list[str]:
        return list(self.overall)

    def dominant(self, model: str) -> tuple[str, str]:
        """The component with the largest RMS: (of x/y/z in {U}, of radial/tangential/axial)."""
        s = self.overall[model]
        return COMPONENTS_U[int(np.argmax(s.rms_u_mm))], COMPONENTS_SECTION[int(np.argmax(s.rms_section_mm))]


def _stats(r_u: F64, r_s: F64) -> ModelStats:
    e = np.linalg.norm(r_u, axis=-1) * 1e3
    rms_u = np.sqrt((r_u**2).mean(axis=0)) * 1e3
    rms_s = np.sqrt((r_s**2).mean(axis=0)) * 1e3
    return ModelStats(
        float(e.mean()),
        float(e.std()),
        (float(rms_u[0]), float(rms_u[1]), float(rms_u[2])),
        (float(rms_s[0]), float(rms_s[1]), float(rms_s[2])),
    )


def compare_models(
    measured: Sequence[Measured], run_profile: HardwareProfile, calibrated: HardwareProfile | None = None
) -> Comparison:
    """The comparison over the propellers-off holds of ``measured`` (see the module doc)."""
    holds = [m for m in measured if m.sample.condition == BASELINE and len(m.t_s)]
    comp = Comparison()
    if not holds:
        return comp
    p = np.array([m.p_u_m.mean(axis=0) for m in holds])
    cmd = np.array(
        [[m.sample.commanded.tilt_rad, m.sample.commanded.extension_m, m.sample.commanded.kappa_per_m,
          m.sample.commanded.phi_rad] for m in holds]
    )  # fmt: skip
    preds = {CC: np.array([m.sample.model_tip_position_u_m for m in holds], dtype=float)}
    if calibrated is not None:
        q = ArmModel(run_profile).config_to_motors(cmd[:, 0], cmd[:, 1], cmd[:, 2], cmd[:, 3])
        uq, inv = np.unique(q, axis=0, return_inverse=True)
        preds[CALIBRATED] = PhysicalArm(calibrated).solve(uq).tip_u[inv.reshape(-1)]
    axes = section_axes_u(cmd[:, 0], cmd[:, 3])
    comp.slices = np.array([m.sample.slice for m in holds])
    groups: dict[tuple[str, float, float, int], list[int]] = defaultdict(list)
    for i, m in enumerate(holds):
        s = m.sample
        groups[(s.experiment, float(s.tilt_deg), float(s.extension_mm), int(s.slice))].append(i)
    for name, pred in preds.items():
        r_u = p - pred
        comp.residual_u_m[name] = r_u
        comp.residual_section_m[name] = np.einsum("nij,nj->ni", axes, r_u)
        comp.overall[name] = _stats(r_u, comp.residual_section_m[name])
    for key in sorted(groups):
        idx = np.array(groups[key])
        stats = {n: _stats(comp.residual_u_m[n][idx], comp.residual_section_m[n][idx]) for n in preds}
        comp.rows.append(SliceComparison(key[0], key[1], key[2], key[3], len(idx), stats))
    return comp


def by_slice(comp: Comparison) -> dict[str, dict[int, ModelStats]]:
    """Per model, per slice over every case: the statistics the figure shows."""
    out: dict[str, dict[int, ModelStats]] = {}
    for name in comp.models:
        out[name] = {}
        for k in sorted(set(comp.slices.tolist())):
            sel = comp.slices == k
            out[name][k] = _stats(comp.residual_u_m[name][sel], comp.residual_section_m[name][sel])
    return out


CSV_COLUMNS = ["experiment", "tilt_deg", "extension_mm", "slice", "n_holds"]


def csv_rows(comp: Comparison) -> tuple[list[str], list[dict[str, str]]]:
    cols = list(CSV_COLUMNS)
    for n in comp.models:
        cols += [f"{n}_err_mean_mm", f"{n}_err_std_mm"]
        cols += [f"{n}_rms_{c}_mm" for c in (*COMPONENTS_U, *COMPONENTS_SECTION)]
    rows = []
    for r in comp.rows:
        row = {
            "experiment": r.experiment,
            "tilt_deg": f"{r.tilt_deg:g}",
            "extension_mm": f"{r.extension_mm:g}",
            "slice": str(r.slice),
            "n_holds": str(r.n_holds),
        }
        for n, s in r.models.items():
            row[f"{n}_err_mean_mm"] = f"{s.mean_mm:.3f}"
            row[f"{n}_err_std_mm"] = f"{s.std_mm:.3f}"
            for c, v in zip((*COMPONENTS_U, *COMPONENTS_SECTION), (*s.rms_u_mm, *s.rms_section_mm), strict=True):
                row[f"{n}_rms_{c}_mm"] = f"{v:.3f}"
        rows.append(row)
    return cols, rows


def format_comparison(comp: Comparison) -> str:
    """The per-slice table (mean ± σ of the tip error per model, mm) and the dominant components."""
    names = comp.models
    head = f"{'tilt':>5s} {'ext':>5s} {'slice':>5s} {'holds':>5s}" + "".join(f" {n[:20]:>22s}" for n in names)
    lines = [head]
    for r in comp.rows:
        line = f"{r.tilt_deg:5g} {r.extension_mm:5g} {r.slice:5d} {r.n_holds:5d}"
        for n in names:
            s = r.models[n]
            line += f" {s.mean_mm:12.2f} ± {s.std_mm:7.2f}"
        lines.append(line)
    for n in names:
        s = comp.overall[n]
        du, ds = comp.dominant(n)
        lines.append(
            f"{n}: all holds {s.mean_mm:.2f} mm; RMS x/y/z {s.rms_u_mm[0]:.2f}/{s.rms_u_mm[1]:.2f}/"
            f"{s.rms_u_mm[2]:.2f} mm, radial/tangential/axial {s.rms_section_mm[0]:.2f}/{s.rms_section_mm[1]:.2f}/"
            f"{s.rms_section_mm[2]:.2f} mm: {du} dominates in {{U}}, {ds} in the section's directions"
        )
    return "\n".join(lines)


def residuals_figure(comp: Comparison, path: str) -> dict[str, dict[str, list[float]]]:
    """``exp1_residuals_by_direction.png``: RMS residual per slice by component (x, y, z in {U};
    radial, tangential, axial), one bar per model. Returns the plotted bar heights
    ``{model: {component: [per slice]}}`` (mm) and ``slices``."""
    from tiltx_mission.analysis.figures import _plt

    plt = _plt()
    per = by_slice(comp)
    slices = sorted(set(comp.slices.tolist()))
    data: dict[str, dict[str, list[float]]] = {"slices": {"slice": [float(k) for k in slices]}}
    for n in comp.models:
        data[n] = {}
        for j, c in enumerate(COMPONENTS_U):
            data[n][c] = [per[n][k].rms_u_mm[j] for k in slices]
        for j, c in enumerate(COMPONENTS_SECTION):
            data[n][c] = [per[n][k].rms_section_mm[j] for k in slices]
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.5), sharey=False)
    colors = {"x": "tab:red", "y": "tab:green", "z": "tab:blue", "radial": "tab:orange", "tangential": "tab:purple",
              "axial": "tab:cyan"}  # fmt: skip
    hatches = {CC: "", CALIBRATED: "//"}
    for ax, comps, title in (
        (axes[0], COMPONENTS_U, "residual components in {U} (x fwd, y left, z up)"),
        (axes[1], COMPONENTS_SECTION, "residual components along the section"),
    ):
        width = 0.8 / (len(comps) * len(comp.models))
        x = np.arange(len(slices))
        i = 0
        for n in comp.models:
            for c in comps:
                ax.bar(x + (i + 0.5) * width - 0.4, data[n][c], width, color=colors[c], hatch=hatches.get(n, ""),
                       edgecolor="k", lw=0.5, label=f"{c} ({'CC' if n == CC else n})")  # fmt: skip
                i += 1
        ax.set_xticks(x, [f"slice {k}" for k in slices])
        ax.set_ylabel("RMS residual, measured − model (mm)")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=7, ncol=2)
        ax.grid(axis="y", alpha=0.3)
    du, ds = comp.dominant(CC)
    fig.suptitle(f"Exp 1 residuals by direction (constant curvature: {du} in {{U}}, {ds} along the section dominate)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return data


__all__ = [
    "CALIBRATED",
    "CC",
    "COMPONENTS_SECTION",
    "COMPONENTS_U",
    "Comparison",
    "ModelStats",
    "SliceComparison",
    "by_slice",
    "compare_models",
    "csv_rows",
    "format_comparison",
    "residuals_figure",
    "section_axes_u",
]
