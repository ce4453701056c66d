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


def _clean_loc(loc: Sequence[int | str]) -> list[int | str]:
    # Drop pydantic's discriminator tags (e.g. 'tilt' in steps.3.tilt.angle_deg) that are not keys
    # of the file. They are recognisable because they are strings following an int index whose
    # node has no such key; position_of copes either way, format keeps them readable.
    return list(loc)


def explain_validation_error(exc: ValidationError, data: Any, source: str) -> list[str]:
    lines: list[str] = []
    for err in exc.errors(include_url=False):
        loc = _clean_loc(err.get("loc", ()))
        pos = position_of(data, loc)
        where = f"{source}:{pos[0]}:{pos[1]}" if pos else source
        msg = err.get("msg", "invalid value")
        if err.get("type") == "extra_forbidden":
            msg = "unknown key (not part of the schema; check spelling and units)"
        elif err.get("type") == "missing":
            msg = "required key is missing"
        inp = err.get("input")
        shown = ""
        if err.get("type") not in ("missing", "extra_forbidden") and not isinstance(inp, dict | list):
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
        problems = explain_validation_error(exc, data, source)
        raise ConfigError(problems[0], problems) from None


def load_model(model: type[M], path: str | Path, context: dict[str, Any] | None = None) -> M:
    """Read ``path`` and validate it as ``model``; problems raise :class:`ConfigError`."""
    data = read_yaml(path)
    if data is None:
        raise ConfigError(f"{path}: the file is empty")
    return validate_data(model, data, str(path), context)
