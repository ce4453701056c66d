"""`log export --csv`: one CSV file per topic, one flat column per value, units kept in the names.

Column names (the field names of :mod:`tiltx_mission.messages`, flattened):

* ``log_time_unix_s`` first: the wall clock when the record was written (Unix seconds).
* Nested models join with ``_``: ``commanded.tilt_rad`` → ``commanded_tilt_rad``.
* Vectors get one column per axis, the axis placed before the unit so the unit stays last:
  NED vectors ``position_ned_m`` → ``position_ned_n_m``, ``position_ned_e_m``, ``position_ned_d_m``;
  vehicle-frame {U} vectors ``tip_position_u_m`` → ``tip_position_u_x_m`` … ``_z_m``;
  quaternions (w, x, y, z) ``attitude_q`` → ``attitude_q_w`` … ``attitude_q_z``;
  mocap ``position_m`` → ``position_x_m`` …; tendons ``tendon_deltas_m`` → ``tendon_deltas_1_m`` …;
  any other list of numbers: ``<name>_<index>`` (from 0).
* Lists of servos become columns per servo role: ``tendon1_position_rad``, ``tilt_current_a``, …
* Free-form values (``Event.data``, ``MissionProgress.wall``, step lists) are one JSON-text column.
* Missing values are empty cells; booleans are ``True``/``False``.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from tiltx_mission.flightlog.reader import read_log
from tiltx_mission.flightlog.writer import inline_refs
from tiltx_mission.messages import TOPICS

UNITS = ("m_s", "rad_s", "per_m", "mm", "deg", "rad", "m", "s", "a", "v", "c")
FRAME_AXES = {"ned": ("n", "e", "d"), "u": ("x", "y", "z")}
NAMED_AXES = {"position_m": ("x", "y", "z"), "tendon_deltas_m": ("1", "2", "3")}
JSON_KEYS = {"data", "wall", "steps"}


def _split_unit(key: str) -> tuple[str, str]:
    for unit in UNITS:
        if key.endswith("_" + unit):
            return key[: -len(unit) - 1], unit
    return key, ""


def vector_columns(key: str, n: int) -> list[str]:
    """Column names of an ``n``-vector field ``key`` (see the module docstring)."""
    tokens = key.split("_")
    if n == 4 and "q" in tokens:
        return [f"{key}_{c}" for c in "wxyz"]
    if key in NAMED_AXES and n == len(NAMED_AXES[key]):
        stem, unit = _split_unit(key)
        return [f"{stem}_{a}_{unit}" for a in NAMED_AXES[key]]
    stem, unit = _split_unit(key)
    frame = stem.rsplit("_", 1)[-1] if "_" in stem else ""
    if frame in FRAME_AXES and n == 3:
        return [f"{stem}_{a}_{unit}" for a in FRAME_AXES[frame]]
    return [f"{key}_{i}" for i in range(n)]


def _variant(schema: dict[str, Any] | None) -> dict[str, Any] | None:
    """The non-null variant of an optional property's schema."""
    if not schema:
        return None
    for v in schema.get("anyOf", []):
        if v.get("type") != "null":
            return dict(v)
    return schema


def _fixed_length(schema: dict[str, Any] | None) -> int | None:
    if schema and schema.get("type") == "array":
        n = schema.get("maxItems")
        if n is not None and n == schema.get("minItems"):
            return int(n)
    return None


def flatten(data: dict[str, Any], schema: dict[str, Any] | None = None, prefix: str = "") -> dict[str, Any]:
    """Flat columns of one message. ``schema`` (the model's inlined JSON schema) lets a missing
    vector or nested model still produce its axis columns, so columns do not depend on whether
    the first record had the value."""
    props: dict[str, Any] = (schema or {}).get("properties", {})
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = prefix + key
        sub = _variant(props.get(key))
        if key in JSON_KEYS and value is not None:
            out[name] = json.dumps(value, separators=(",", ":"))
        elif isinstance(value, dict):
            out.update(flatten(value, sub, name + "_"))
        elif value is None and sub is not None and sub.get("type") == "object" and sub.get("properties"):
            out.update(flatten(dict.fromkeys(sub["properties"]), sub, name + "_"))
        elif value is None and (n := _fixed_length(sub)) is not None:
            out.update(dict.fromkeys(vector_columns(name, n)))
        elif isinstance(value, list) and value and all(isinstance(v, dict) and "role" in v for v in value):
            item = _variant((sub or {}).get("items"))
            for v in value:
                out.update(flatten({k: x for k, x in v.items() if k != "role"}, item, prefix + f"{v['role']}_"))
        elif (
            isinstance(value, list)
            and value
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            out.update(zip(vector_columns(name, len(value)), value, strict=True))
        elif isinstance(value, list):
            out[name] = json.dumps(value, separators=(",", ":")) if value else ""
        else:
            out[name] = value
    return out


def topic_schema(topic: str) -> dict[str, Any] | None:
    model = TOPICS.get(topic)
    return None if model is None else inline_refs(model.model_json_schema())


def csv_name(topic: str) -> str:
    return topic.strip("/").replace("/", "_") + ".csv"


def export_csv(
    path: str | os.PathLike[str], out_dir: str | os.PathLike[str], topics: list[str] | None = None
) -> dict[str, Path]:
    """Write ``<out_dir>/<topic>.csv`` for each topic with records; returns topic → file."""
    out = Path(out_dir)
    columns: dict[str, dict[str, None]] = {}
    schemas: dict[str, dict[str, Any] | None] = {}
    for rec in read_log(path, topics):  # pass 1: the union of the columns, in order of appearance
        if not rec.data and rec.topic not in TOPICS:  # a protobuf channel (Foxglove's): not for CSV
            continue
        if rec.topic not in schemas:
            schemas[rec.topic] = topic_schema(rec.topic)
        cols = columns.setdefault(rec.topic, {"log_time_unix_s": None})
        for c in flatten(rec.data, schemas[rec.topic]):
            cols.setdefault(c, None)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    writers: dict[str, csv.DictWriter[str]] = {}
    handles = []
    try:
        for topic, cols in columns.items():
            files[topic] = out / csv_name(topic)
            fh = open(files[topic], "w", newline="")  # noqa: SIM115 - closed below
            handles.append(fh)
            writers[topic] = csv.DictWriter(fh, fieldnames=list(cols), restval="")
            writers[topic].writeheader()
        for rec in read_log(path, topics):  # pass 2: the rows
            if rec.topic not in writers:
                continue
            row = flatten(rec.data, schemas[rec.topic])
            row["log_time_unix_s"] = f"{rec.log_time_ns / 1e9:.6f}"
            writers[rec.topic].writerow({k: ("" if v is None else v) for k, v in row.items()})
    finally:
        for fh in handles:
            fh.close()
    return files
