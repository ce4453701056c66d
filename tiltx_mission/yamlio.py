"""YAML files validated by pydantic models, with errors that name file, line and column.

Every file a user edits (hardware profiles, missions) is read here: ruamel.yaml keeps the
position of each key, and :func:`load_model` turns a pydantic ``ValidationError`` into one
line per problem, ``FILE:LINE:COL: key.path: what was expected``.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.error import MarkedYAMLError, YAMLError

from tiltx_mission.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def _yaml() -> YAML:
    y = YAML(typ="rt")
    y.allow_duplicate_keys = False
    return y


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text; a syntax error becomes a :class:`ConfigError` naming ``source:line:col``."""
    try:
        return _yaml().load(io.StringIO(text))
    except MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        problem = exc.problem or exc.context or "invalid YAML"
        ctx = exc.context_mark
        if exc.problem and exc.context and ctx is not None and ctx is not mark:
            problem += f" ({exc.context} that started at line {ctx.line + 1}, column {ctx.column + 1})"
        raise ConfigError(f"{where}: YAML syntax error: {problem}") from None
    except YAMLError as exc:
        raise ConfigError(f"{source}: YAML error: {exc}") from None


def read_yaml(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    return parse_yaml(text, str(p))


def position_of(data: Any, loc: Sequence[int | str]) -> tuple[int, int] | None:
    """1-based (line, column) of the deepest node of ``loc`` that exists in ``data``."""
    node = data
    best: tuple[int, int] | None = None
    if isinstance(node, CommentedMap | CommentedSeq):
        best = (node.lc.line + 1, node.lc.col + 1)
    for key in loc:
        if isinstance(node, CommentedMap) and key not in node and any(node.get(t) == key for t in TAG_KEYS):
            continue
        if isinstance(node, CommentedMap) and key in node:
            try:
                line, col = node.lc.key(key)
                best = (line + 1, col + 1)
            except (KeyError, TypeError, AttributeError):
                pass
            node = node[key]
        elif isinstance(node, CommentedSeq) and isinstance(key, int) and 0 <= key < len(node):
            try:
                line, col = node.lc.item(key)
                best = (line + 1, col + 1)
            except (KeyError, TypeError, AttributeError):
                pass
            node = node[key]
        else:
            break
    return best


def format_loc(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


TAG_KEYS = ("do",)
"""Keys whose value selects the model of a mapping (pydantic discriminators): pydantic puts the
value into error locations (``steps.3.tilt.tilt_deg``); it is not a key of the file."""

UNITS = {
    "m": "metres",
    "mm": "millimetres",
    "cm": "centimetres",
    "km": "kilometres",
    "ft": "feet",
    "in": "inches",
    "min": "minutes",
    "h": "hours",
    "us": "microseconds",
    "mm_s": "millimetres per second",
    "deg_s": "degrees per second",
    "rad_s": "radians per second",
    "deg": "degrees",
    "rad": "radians",
    "s": "seconds",
    "ms": "milliseconds",
    "per_m": "1/metre",
    "m_s": "metres per second",
    "percent": "percent",
    "ned_m": "metres, local NED",
    "u_mm": "millimetres, vehicle frame {U}",
}


def clean_loc(data: Any, loc: Sequence[int | str]) -> list[int | str]:
    """Drop discriminator tags from a pydantic error location, so it names keys of the file."""
    out: list[int | str] = []
    node = data
    for part in loc:
        if isinstance(node, dict) and isinstance(part, str) and part not in node:
            if any(node.get(t) == part for t in TAG_KEYS):
                continue
            out.append(part)
            node = None
            continue
        out.append(part)
        if isinstance(node, dict):
            node = node.get(part)
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            node = node[part]
        else:
            node = None
    return out


def _split_unit(key: str) -> tuple[str, str | None]:
    for unit in sorted(UNITS, key=len, reverse=True):
        if key.endswith("_" + unit):
            return key[: -len(unit) - 1], unit
    return key, None


def model_keys(model: Any, seen: set[int] | None = None) -> set[str]:
    """All field names reachable from a pydantic model (through unions, lists, dicts)."""
    import typing

    seen = seen if seen is not None else set()
    keys: set[str] = set()

    def visit(tp: Any) -> None:
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if id(tp) in seen:
                return
            seen.add(id(tp))
            for name, f in tp.model_fields.items():
                keys.add(name)
                visit(f.annotation)
            return
        for arg in typing.get_args(tp):
            visit(arg)

    visit(model)
    return keys


def unit_hint(key: str, known: set[str]) -> str | None:
    """For an unknown key like ``extension_m``: the known key with the same name in another unit."""
    stem, unit = _split_unit(key)
    for k in sorted(known):
        s2, u2 = _split_unit(k)
        if s2 == stem and u2 != unit and u2 is not None:
            return f"wrong unit: the key is {k} ({UNITS[u2]})"
    return None


def explain_validation_error(
    exc: ValidationError, data: Any, source: str, known_keys: set[str] | None = None
) -> list[str]:
    lines: list[str] = []
    for err in exc.errors(include_url=False):
        loc = clean_loc(data, err.get("loc", ()))
        pos = position_of(data, loc)
        where = f"{source}:{pos[0]}:{pos[1]}" if pos else source
        msg = err.get("msg", "invalid value")
        etype = err.get("type")
        if etype == "extra_forbidden":
            hint = unit_hint(str(loc[-1]), known_keys) if (known_keys and loc) else None
            msg = hint or "unknown key (not part of the schema; check the spelling)"
        elif etype == "missing":
            msg = "required key is missing"
        elif etype == "union_tag_invalid":
            ctx = err.get("ctx") or {}
            msg = f"unknown step kind {ctx.get('tag')!r}; expected one of {ctx.get('expected_tags')}"
        elif etype == "union_tag_not_found":
            msg = "each step needs a 'do:' key naming its kind"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        inp = err.get("input")
        shown = ""
        if etype not in ("missing", "extra_forbidden", "union_tag_invalid", "union_tag_not_found") and not isinstance(
            inp, dict | list
        ):
            shown = f" (got {inp!r})"
        lines.append(f"{where}: {format_loc(loc)}: {msg}{shown}")
    return lines


def to_plain(data: Any) -> Any:
    """ruamel's commented containers → plain dicts and lists (for pydantic and JSON)."""
    if isinstance(data, dict):
        return {str(k) if not isinstance(k, str) else k: to_plain(v) for k, v in data.items()}
    if isinstance(data, list):
        return [to_plain(v) for v in data]
    return data


def validate_data(model: type[M], data: Any, source: str, context: dict[str, Any] | None = None) -> M:
    try:
        return model.model_validate(to_plain(data), context=context)
    except ValidationError as exc:
        problems = explain_validation_error(exc, data, source, model_keys(model))
        raise ConfigError(problems[0], problems) from None


def load_model(model: type[M], path: str | Path, context: dict[str, Any] | None = None) -> M:
    """Read ``path`` and validate it as ``model``; problems raise :class:`ConfigError`."""
    data = read_yaml(path)
    if data is None:
        raise ConfigError(f"{path}: the file is empty")
    return validate_data(model, data, str(path), context)
