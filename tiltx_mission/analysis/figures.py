"""PNG figures like the paper's (matplotlib, Agg backend; nothing opens a window).

* ``exp1_xyz_tilt{α}_ext{β}.png`` — for each propellers-off case: the tip's x, y, z in {U} (mm)
  per sample point, measured mean ± σ (all repeats) against the model (the paper's
  "x, y, z positions of the end effector" figure).
* ``exp1_error_per_slice.png`` — propellers-off position error against the model: top, mean ± σ
  per slice for each tilt/extension case; bottom, mean per point with ±σ shading.
* ``downwash_position_error.png`` / ``downwash_orientation_error.png`` — propellers-on cases
  against the propellers-off mean: one panel per tilt, the error per point (P13–P24 in the
  paper) with a line for the mean and ±σ shading per condition and extension.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tiltx_mission.analysis.bench import BASELINE, GroupResult, Results, point_sort_key


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _case_label(g: GroupResult) -> str:
    return f"tilt {g.tilt_deg:g}°, β {g.extension_mm:g} mm"


def _ordered_points(groups: Sequence[GroupResult]) -> list[str]:
    return sorted({g.point_id for g in groups if g.point_id is not None}, key=point_sort_key)


def xyz_vs_model(results: Results, out: Path) -> list[Path]:
    plt = _plt()
    written = []
    cases: dict[tuple[str, float, float], list[GroupResult]] = defaultdict(list)
    for g in results.points:
        if g.condition == BASELINE:
            cases[(g.experiment, g.tilt_deg, g.extension_mm)].append(g)
    for (exp, tilt, ext), groups in sorted(cases.items()):
        groups = sorted(groups, key=lambda g: (g.slice, point_sort_key(g.point_id or "")))
        labels = [g.point_id or "" for g in groups]
        x = np.arange(len(groups))
        fig, axes = plt.subplots(3, 1, figsize=(max(8.0, 0.28 * len(groups) + 3), 8.0), sharex=True)
        for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
            model = [1e3 * (g.reference_u_m or (math.nan,) * 3)[k] for g in groups]
            meas = [1e3 * (g.measured_mean_u_m or (math.nan,) * 3)[k] for g in groups]
            sd = [1e3 * (g.measured_std_u_m or (0.0,) * 3)[k] for g in groups]
            ax.plot(x, model, "k--o", ms=4, lw=1, mfc="none", label="model")
            ax.errorbar(x, meas, yerr=sd, fmt="o", ms=4, color="tab:blue", capsize=2, label="measured (mean ± σ)")
            ax.set_ylabel(f"{name} in {{U}} [mm]")
            ax.grid(True, alpha=0.3)
            _slice_bands(ax, groups, label=k == 0)
        axes[0].legend(loc="upper left", bbox_to_anchor=(0.0, 1.25), ncol=2, fontsize=8, frameon=False)
        axes[-1].set_xticks(x)
        axes[-1].set_xticklabels(labels, rotation=90, fontsize=7)
        axes[-1].set_xlabel("sample point (shaded bands: slices)")
        fig.suptitle(f"{exp}: end-effector position vs model, tilt {tilt:g}°, extension {ext:g} mm ({results.source})")
        fig.tight_layout()
        path = out / f"{exp}_xyz_tilt{tilt:g}_ext{ext:g}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _slice_bands(ax: Any, groups: Sequence[GroupResult], *, label: bool = False) -> None:
    start = 0
    for i in range(1, len(groups) + 1):
        if i == len(groups) or groups[i].slice != groups[start].slice:
            if groups[start].slice % 2 == 0:
                ax.axvspan(start - 0.5, i - 0.5, color="0.92", zorder=0)
            if label:
                ax.text(
                    (start + i - 1) / 2, 1.01, f"slice {groups[start].slice}", transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=8,
                )  # fmt: skip
            start = i


def error_per_slice(results: Results, out: Path) -> list[Path]:
    plt = _plt()
    slices = [g for g in results.slices if g.condition == BASELINE]
    if not slices:
        return []
    cases = sorted({(g.experiment, g.tilt_deg, g.extension_mm) for g in slices})
    slice_ids = sorted({g.slice for g in slices})
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10.0, 8.0))
    width = 0.8 / max(1, len(cases))
    for ci, case in enumerate(cases):
        rows = {g.slice: g for g in slices if (g.experiment, g.tilt_deg, g.extension_mm) == case}
        xs = np.arange(len(slice_ids)) + (ci - (len(cases) - 1) / 2) * width
        mu = [1e3 * rows[s].position.mean if s in rows else math.nan for s in slice_ids]
        sd = [1e3 * rows[s].position.std if s in rows else 0.0 for s in slice_ids]
        ax1.bar(xs, mu, width, yerr=sd, capsize=3, label=f"{case[0]} tilt {case[1]:g}°, β {case[2]:g} mm")
    ax1.set_xticks(np.arange(len(slice_ids)))
    ax1.set_xticklabels([f"slice {s}" for s in slice_ids])
    ax1.set_ylabel("position error vs model [mm]\n(mean ± σ)")
    ax1.grid(True, axis="y", alpha=0.3)
    ax1.legend(fontsize=8)
    points = [g for g in results.points if g.condition == BASELINE]
    order = sorted({(g.slice, g.point_id or "") for g in points}, key=lambda sp: (sp[0], point_sort_key(sp[1])))
    idx = {sp: i for i, sp in enumerate(order)}
    for case in cases:
        prows = sorted(
            (g for g in points if (g.experiment, g.tilt_deg, g.extension_mm) == case),
            key=lambda g: idx[(g.slice, g.point_id or "")],
        )
        x = np.array([idx[(g.slice, g.point_id or "")] for g in prows])
        pmu = np.array([1e3 * g.position.mean for g in prows])
        psd = np.array([1e3 * g.position.std for g in prows])
        (line,) = ax2.plot(x, pmu, "-o", ms=3, label=f"tilt {case[1]:g}°, β {case[2]:g} mm")
        ax2.fill_between(x, pmu - psd, pmu + psd, color=line.get_color(), alpha=0.2)
    ax2.set_xticks(np.arange(len(order)))
    ax2.set_xticklabels([p for _, p in order], rotation=90, fontsize=7)
    ax2.set_ylabel("position error vs model [mm]\n(mean, ±σ shaded)")
    ax2.set_xlabel("sample point")
    ax2.grid(True, alpha=0.3)
    fig.suptitle(f"Propellers off: Euclidean position error against the model ({results.source})")
    fig.tight_layout()
    path = out / "exp1_error_per_slice.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def downwash_errors(results: Results, out: Path) -> list[Path]:
    plt = _plt()
    points = [g for g in results.points if g.condition != BASELINE]
    if not points:
        return []
    written = []
    tilts = sorted({g.tilt_deg for g in points})
    labels = _ordered_points(points)
    idx = {p: i for i, p in enumerate(labels)}
    for what, unit, scale, attr in (
        ("position", "mm", 1e3, "position"),
        ("orientation", "deg", 180 / math.pi, "orientation_rad"),
    ):
        fig, axes = plt.subplots(len(tilts), 1, figsize=(9.0, 3.2 * len(tilts) + 0.8), sharex=True, squeeze=False)
        any_data = False
        for ax, tilt in zip(axes[:, 0], tilts, strict=True):
            series: dict[tuple[str, float, float], list[GroupResult]] = defaultdict(list)
            for g in points:
                if g.tilt_deg == tilt:
                    series[(g.condition, g.extension_mm, g.throttle)].append(g)
            for (cond, ext, thr), rows in sorted(series.items()):
                rows = sorted(rows, key=lambda g: idx[g.point_id or ""])
                st = [getattr(g, attr) for g in rows]
                if all(s.n == 0 for s in st):
                    continue
                any_data = True
                x = np.array([idx[g.point_id or ""] for g in rows])
                mu = np.array([scale * s.mean for s in st])
                sd = np.array([scale * s.std for s in st])
                (line,) = ax.plot(x, mu, "-o", ms=3, label=f"{cond}, β {ext:g} mm, throttle {thr:.0%}")
                ax.fill_between(x, mu - sd, mu + sd, color=line.get_color(), alpha=0.2)
            ax.set_title(f"tilt {tilt:g}°", fontsize=10)
            ax.set_ylabel(f"{what} error [{unit}]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="upper left")
        if not any_data:
            plt.close(fig)
            continue
        axes[-1, 0].set_xticks(np.arange(len(labels)))
        axes[-1, 0].set_xticklabels(labels, rotation=0 if len(labels) <= 14 else 90, fontsize=8)
        axes[-1, 0].set_xlabel("sample point")
        fig.suptitle(
            f"{what.capitalize()} error with propellers on, against the propellers-off mean\n"
            f"(line: mean, shading: ±σ; {results.source})",
            fontsize=11,
        )
        fig.tight_layout()
        path = out / f"downwash_{what}_error.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_all(results: Results, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    return xyz_vs_model(results, out) + error_per_slice(results, out) + downwash_errors(results, out)
