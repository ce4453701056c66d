"""The ``analyze`` pipeline: log (+ mocap) → measurements → metrics → tables and figures.

Outputs in ``out_dir``: ``slice_errors.csv`` (one row per experiment/condition/tilt/extension/
throttle/slice), ``point_errors.csv`` (the same per sample point, with the measured mean and the
reference position in {U}, mm), ``summary.json`` (pose source, mocap time offset, notes, files)
and the PNG figures of :mod:`tiltx_mission.analysis.figures`.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltx_mission.analysis.bench import (
    TABLE_COLUMNS,
    Measured,
    Results,
    analyze,
    measurements_from_track,
    state_track,
    table_rows,
)
from tiltx_mission.analysis.logio import iter_records, load_log
from tiltx_mission.errors import UserError
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.align import estimate_offset_s, log_tip_track, relative_track, shift
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.profile import HardwareProfile, default_profile


@dataclass
class Report:
    results: Results
    source: str
    mocap_offset_s: float | None
    offset_estimated: bool
    files: list[Path] = field(default_factory=list)
    comparison: Any = None
    """:class:`~tiltx_mission.analysis.models.Comparison` of the propellers-off holds (both models)"""


def load_mocap_file(path: str | Path, config: MocapConfig) -> list[MocapPose]:
    """Mocap poses from a Motive CSV export or from an MCAP file with ``/mocap/poses``."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        from tiltx_mission.mocap.motive_csv import read_motive_csv

        return read_motive_csv(p, config).poses
    poses = [MocapPose.model_validate(r.data) for r in iter_records(p, {"/mocap/poses"})]
    if not poses:
        raise UserError(f"{p}: no /mocap/poses messages (give a Motive CSV export or an MCAP log with mocap)")
    return poses


def run_analysis(
    log_path: str | Path,
    out_dir: str | Path,
    *,
    mocap_path: str | Path | None = None,
    mocap_config: MocapConfig | None = None,
    mocap_offset_s: float | None = None,
    settle_s: float = 0.0,
    figures: bool = True,
    profile: HardwareProfile | None = None,
    calibrated: HardwareProfile | None = None,
) -> Report:
    log = load_log(log_path)
    if not log.samples:
        raise UserError(f"{log_path}: no /bench/samples in the log (was a bench mission run?)")
    config = mocap_config or MocapConfig()
    offset: float | None = None
    estimated = False
    measured: list[Measured]
    if mocap_path is not None or log.mocap:
        if mocap_path is not None:
            poses = load_mocap_file(mocap_path, config)
            if mocap_offset_s is None:
                t_m, p_m, _ = relative_track(poses)
                t_l, p_l = log_tip_track(log.states, log.samples)
                offset = estimate_offset_s(t_m, p_m, t_l, p_l)
                estimated = True
            else:
                offset = mocap_offset_s
            poses = shift(poses, offset)
            source = f"mocap {Path(mocap_path).name}"
        else:
            poses = log.mocap
            offset = 0.0 if mocap_offset_s is None else mocap_offset_s
            poses = shift(poses, offset) if offset else poses
            source = "mocap /mocap/poses"
        t, p, q = relative_track(poses)
        if len(t) == 0:
            raise UserError("the mocap data have no instant with both {U} and {E} tracked")
        measured = measurements_from_track(log.samples, t, p, q, settle_s=settle_s)
    else:
        t, p, q2 = state_track(log)
        if len(t) == 0:
            raise UserError(
                f"{log_path}: no measured tip: the log has no /mocap/poses and no /manipulator/state with "
                "tip_position_u_m; give --mocap CSV"
            )
        measured = measurements_from_track(log.samples, t, p, q2, settle_s=settle_s)
        source = "/manipulator/state measured tip"
    results = analyze(measured, source=source)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [_write_csv(out / "slice_errors.csv", results, points=False)]
    files.append(_write_csv(out / "point_errors.csv", results, points=True))
    if figures:
        from tiltx_mission.analysis.figures import write_all

        files += write_all(results, out)
    # both models against the measured tip (constant curvature; the calibrated physical model if given)
    from tiltx_mission.analysis.models import compare_models, csv_rows, residuals_figure

    comparison = compare_models(measured, profile or default_profile(), calibrated)
    model_summary: dict[str, Any] = {}
    if comparison.rows:
        cols, rows = csv_rows(comparison)
        with (out / "model_errors.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
        files.append(out / "model_errors.csv")
        if figures:
            residuals_figure(comparison, str(out / "exp1_residuals_by_direction.png"))
            files.append(out / "exp1_residuals_by_direction.png")
        for n in comparison.models:
            st = comparison.overall[n]
            du, ds = comparison.dominant(n)
            model_summary[n] = {
                "err_mean_mm": st.mean_mm,
                "rms_u_mm": list(st.rms_u_mm),
                "rms_radial_tangential_axial_mm": list(st.rms_section_mm),
                "dominant_u": du,
                "dominant_section": ds,
            }
    summary = {
        "log": str(log_path),
        "source": source,
        "mocap_offset_s": offset,
        "mocap_offset_estimated": estimated,
        "settle_s": settle_s,
        "n_bench_samples": len(log.samples),
        "notes": results.notes,
        "files": [f.name for f in files],
        "models": model_summary,
        "calibrated_profile": None if calibrated is None else calibrated.name,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    files.append(out / "summary.json")
    return Report(results, source, offset, estimated, files, comparison)


def _write_csv(path: Path, results: Results, *, points: bool) -> Path:
    groups = results.points if points else results.slices
    rows = table_rows(groups)
    cols = list(TABLE_COLUMNS)
    if points:
        cols += [f"{w}_{a}_mm" for w in ("measured", "reference") for a in "xyz"]
        for r, g in zip(rows, groups, strict=True):
            for w, v in (("measured", g.measured_mean_u_m), ("reference", g.reference_u_m)):
                for k, a in enumerate("xyz"):
                    r[f"{w}_{a}_mm"] = "" if v is None else f"{1e3 * v[k]:.3f}"
    else:
        cols.remove("point_id")
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return path


__all__ = ["Report", "load_mocap_file", "run_analysis"]
