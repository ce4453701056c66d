"""Motive's CSV export → :class:`~tiltx_mission.messages.MocapPose` records.

The layout read here (Motive 2.x/3.x, "Header information" on, rotation type Quaternion)::

    Format Version,1.23,Take Name,...,Rotation Type,Quaternion,Length Units,Meters,...   (metadata)
    <blank>
    ,Type,Rigid Body,Rigid Body,...,Rigid Body Marker,...,Marker,...
    ,Name,TiltX_UAV,TiltX_UAV,...
    ,ID,1,1,...
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...
    0,0.000000,0.0012,...

The header rows are found relative to the ``Frame,Time...`` row (Type, Name, ID and the
Rotation/Position row are the four rows above it), so an export with or without their labels
in the first columns reads the same. Only ``Rigid Body`` columns are used; markers are ignored.
Quaternions are X,Y,Z,W in the file and (w,x,y,z) here. Lengths are converted to metres from the
``Length Units`` entry. An empty cell (the body was not tracked in that frame) drops that body's
pose for that frame. Euler-angle exports are refused (export with Rotation Type: Quaternion).

``MocapPose.t_s`` = the row's ``Time (Seconds)`` + ``offset_s`` (Motive's take time onto the flight
log's clock; see :mod:`tiltx_mission.mocap.align`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

from tiltx_mission.errors import UserError
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.frames import body_to_frame

_UNITS_TO_M = {"meters": 1.0, "centimeters": 0.01, "millimeters": 0.001}


@dataclass
class MotiveTake:
    """What a Motive CSV export holds for the mapped rigid bodies."""

    metadata: dict[str, str]
    poses: list[MocapPose] = field(default_factory=list)
    bodies_found: dict[str, str] = field(default_factory=dict)
    """paper frame -> 'name (id)' of the rigid body it was read from"""


@dataclass
class _BodyColumns:
    name: str
    body_id: int | None
    rot: dict[str, int] = field(default_factory=dict)
    pos: dict[str, int] = field(default_factory=dict)


def _metadata(row: list[str]) -> dict[str, str]:
    return {row[i].strip(): row[i + 1].strip() for i in range(0, len(row) - 1, 2) if row[i].strip()}


def read_motive_csv(path: str | Path, config: MocapConfig, *, offset_s: float = 0.0) -> MotiveTake:
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise UserError(f"{p}: no such Motive CSV file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{p}: cannot read as a CSV text file ({exc})") from None

    header_at = next(
        (i for i, r in enumerate(rows) if len(r) >= 2 and r[0].strip() == "Frame" and r[1].strip().startswith("Time")),
        None,
    )
    if header_at is None or header_at < 4:
        raise UserError(f"{p}: not a Motive CSV export (no 'Frame,Time (Seconds),...' row under the Type/Name/ID rows)")
    meta = _metadata(rows[0]) if rows and rows[0] and rows[0][0].strip() == "Format Version" else {}
    rotation_type = meta.get("Rotation Type", "Quaternion")
    if rotation_type.lower() != "quaternion":
        raise UserError(f"{p}: rotations are exported as {rotation_type!r}; export with Rotation Type: Quaternion")
    units = meta.get("Length Units", "Meters")
    scale = _UNITS_TO_M.get(units.lower())
    if scale is None:
        raise UserError(f"{p}: unknown Length Units {units!r} (expected Meters, Centimeters or Millimeters)")
    if meta.get("Coordinate Space", "Global").lower() != "global":
        raise UserError(
            f"{p}: exported in {meta['Coordinate Space']!r} coordinates; export with Coordinate Space: Global"
        )

    types, names, ids, kinds, axes = (rows[header_at - k] for k in (4, 3, 2, 1, 0))
    ncol = len(axes)

    def cell(r: list[str], j: int) -> str:
        return r[j].strip() if j < len(r) else ""

    columns: dict[tuple[str, str], _BodyColumns] = {}
    for j in range(2, ncol):
        if cell(types, j) != "Rigid Body":
            continue
        name, sid, kind, axis = cell(names, j), cell(ids, j), cell(kinds, j), cell(axes, j)
        key = (name, sid)
        bc = columns.get(key)
        if bc is None:
            try:
                bid = int(sid) if sid else None
            except ValueError:
                bid = None
            bc = columns[key] = _BodyColumns(name, bid)
        if kind == "Rotation" and axis in ("X", "Y", "Z", "W"):
            bc.rot[axis] = j
        elif kind == "Position" and axis in ("X", "Y", "Z"):
            bc.pos[axis] = j

    mapped: list[tuple[BodyMap, _BodyColumns]] = []
    for bc in columns.values():
        body = config.body_for(body_id=bc.body_id, name=bc.name)
        if body is None:
            continue
        if len(bc.rot) != 4 or len(bc.pos) != 3:
            raise UserError(
                f"{p}: rigid body {bc.name!r} lacks Rotation X,Y,Z,W or Position X,Y,Z columns "
                "(export rigid bodies with quaternions)"
            )
        mapped.append((body, bc))
    frames = [b.frame for b, _ in mapped]
    if len(set(frames)) != len(frames):
        raise UserError(f"{p}: more than one rigid body matches the same frame in the mocap config")
    if not mapped:
        found = ", ".join(f"{bc.name} ({bc.body_id})" for bc in columns.values()) or "none"
        raise UserError(f"{p}: no rigid body matches the mocap config; bodies in the file: {found}")

    take = MotiveTake(metadata=meta, bodies_found={b.frame: f"{bc.name} ({bc.body_id})" for b, bc in mapped})
    for lineno, r in enumerate(rows[header_at + 1 :], start=header_at + 2):
        if not r or not any(c.strip() for c in r):
            continue
        try:
            t = float(r[1])
        except (ValueError, IndexError):
            raise UserError(f"{p}:{lineno}: the time column is not a number: {r[1:2]}") from None
        for body, bc in mapped:
            vals = [cell(r, bc.rot[a]) for a in ("W", "X", "Y", "Z")] + [cell(r, bc.pos[a]) for a in ("X", "Y", "Z")]
            if any(v == "" for v in vals):
                continue  # not tracked in this frame
            try:
                w, x, y, z, px, py, pz = (float(v) for v in vals)
            except ValueError:
                raise UserError(f"{p}:{lineno}: a pose value of {bc.name!r} is not a number") from None
            if w == 0.0 and x == 0.0 and y == 0.0 and z == 0.0:
                continue
            take.poses.append(
                body_to_frame(
                    config,
                    body,
                    t + offset_s,
                    (px * scale, py * scale, pz * scale),
                    (w, x, y, z),
                    source="motive_csv",
                )
            )
    return take


def write_motive_csv(
    path: str | Path,
    times_s: list[float],
    bodies: list[tuple[str, int, list[tuple[tuple[float, float, float], tuple[float, float, float, float]] | None]]],
    *,
    units: str = "Meters",
    frame_rate_hz: float = 120.0,
) -> None:
    """Write a file in the layout :func:`read_motive_csv` reads (as Motive exports it), for tests and
    rehearsals: ``bodies`` is ``[(name, id, [(position, q_wxyz) or None per frame])]`` in {M} and
    ``units``; ``None`` leaves the cells empty (not tracked). Each body also gets a Mean Marker Error
    column and one marker column triple, which the reader must skip."""
    meta = [
        "Format Version", "1.23", "Take Name", "Take synthetic", "Take Notes", "",
        "Capture Frame Rate", f"{frame_rate_hz:.6f}", "Export Frame Rate", f"{frame_rate_hz:.6f}",
        "Capture Start Time", "2026-12-13 09.00.00.000 AM", "Capture Start Frame", "0",
        "Total Frames in Take", str(len(times_s)), "Total Exported Frames", str(len(times_s)),
        "Rotation Type", "Quaternion", "Length Units", units, "Coordinate Space", "Global",
    ]  # fmt: skip
    types, names, ids, kinds, axes = [["", "Type"], ["", "Name"], ["", "ID"], ["", ""], ["Frame", "Time (Seconds)"]]
    for name, bid, _ in bodies:
        for kind, ax in (
            [("Rotation", a) for a in "XYZW"] + [("Position", a) for a in "XYZ"] + [("Mean Marker Error", "")]
        ):
            types.append("Rigid Body")
            names.append(name)
            ids.append(str(bid))
            kinds.append(kind)
            axes.append(ax)
        for a in "XYZ":
            types.append("Rigid Body Marker")
            names.append(f"{name}:Marker1")
            ids.append(f"{bid}:1")
            kinds.append("Position")
            axes.append(a)
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(meta)
        w.writerow([])
        for r in (types, names, ids, kinds, axes):
            w.writerow(r)
        for i, t in enumerate(times_s):
            row = [str(i), f"{t:.6f}"]
            for _, _, track in bodies:
                pose = track[i]
                if pose is None:
                    row += [""] * 11
                    continue
                (px, py, pz), (qw, qx, qy, qz) = pose
                row += [f"{v:.9f}" for v in (qx, qy, qz, qw, px, py, pz)] + ["0.000100"]
                row += [f"{v:.6f}" for v in (px, py, pz)]
            w.writerow(row)
