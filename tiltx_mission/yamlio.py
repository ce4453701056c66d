"""YAML files validated by pydantic models, with errors that name file, line and column.

Every file a user edits (hardware profiles, missions) is read here: ruamel.yaml keeps the
position of each key, and :func:`load_model` turns a pydantic ``ValidationError`` into one
line per problem, ``FILE:LINE:COL: key.path: what was expected``.

Every such file is bounded before it can cost much (the "billion laughs" of nested aliases, a
huge or deeply nested file): at most :data:`MAX_YAML_BYTES` bytes, :data:`MAX_YAML_NODES` nodes
once every alias is expanded (counted while composing, so nothing is ever expanded),
:data:`MAX_YAML_ALIASES` aliases and :data:`MAX_YAML_DEPTH` levels of nesting. A file over a
limit raises :class:`ConfigError` naming the file (and the line of the node that crossed it),
the limit and what was found. The largest shipped file (``missions/bench_downwash.yaml``) has
6 KB and 464 nodes, so the limits leave a margin of 20x and more; they are set so that a file
just under all of them is still read in well under a second (ruamel's round-trip parser costs
about 30-60 us per node here).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.composer import Composer
from ruamel.yaml.error import MarkedYAMLError, YAMLError
from ruamel.yaml.events import AliasEvent, ScalarEvent
from ruamel.yaml.scanner import RoundTripScanner

from tiltx_mission.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


MAX_YAML_BYTES = 256 * 1024
"""Largest YAML file (mission, profile, mocap config) read, in bytes."""
MAX_YAML_NODES = 10_000
"""Most nodes (scalars, lists, mappings, keys included) of a document with its aliases expanded."""
MAX_YAML_ALIASES = 1_000
"""Most aliases (``*name``) in a document."""
MAX_YAML_DEPTH = 32
"""Deepest nesting of lists and mappings in a document (the top-level mapping is level 1)."""


class _LimitExceeded(Exception):
    """A document crossed one of the limits; ``mark`` is where (ruamel mark, 0-based)."""

    def __init__(self, message: str, mark: Any) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _BoundedComposer(Composer):
    """ruamel's composer that counts, while it composes, the nodes the document would have with
    its aliases expanded, its aliases and its depth, and stops at the first limit crossed.

    An alias adds the expanded size of the node it names (known, since that node is complete),
    so the count is exact and costs one addition per alias; nothing is expanded. An alias to a
    node still being composed (a recursive structure) is refused: it expands without end."""

    def compose_document(self) -> Any:
        self._expanded = 0
        self._aliases = 0
        self._nesting = 0
        self._sizes: dict[int, int] = {}
        return super().compose_document()

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.parser.check_event(AliasEvent):
            event = self.parser.peek_event()
            target = self.anchors.get(event.anchor)
            if target is not None:
                self._aliases += 1
                if self._aliases > MAX_YAML_ALIASES:
                    raise _LimitExceeded(
                        f"more than {MAX_YAML_ALIASES} YAML aliases (the limit) in one document", event.start_mark
                    )
                size = self._sizes.get(id(target))
                if size is None:
                    raise _LimitExceeded(
                        f"recursive YAML alias *{event.anchor}: it refers to a node that contains it", event.start_mark
                    )
                self._expanded += size
                if self._expanded > MAX_YAML_NODES:
                    raise _LimitExceeded(
                        f"YAML aliases expand this document to more than {MAX_YAML_NODES} nodes "
                        f"(the limit; at least {self._expanded} with alias *{event.anchor}, which expands "
                        f"to {size})",
                        event.start_mark,
                    )
            return super().compose_node(parent, index)
        event = self.parser.peek_event()
        collection = not isinstance(event, ScalarEvent)
        if collection:
            self._nesting += 1
            if self._nesting > MAX_YAML_DEPTH:
                raise _LimitExceeded(f"nested more than {MAX_YAML_DEPTH} levels deep (the limit)", event.start_mark)
        self._expanded += 1
        if self._expanded > MAX_YAML_NODES:
            raise _LimitExceeded(f"more than {MAX_YAML_NODES} YAML nodes in one document (the limit)", event.start_mark)
        before = self._expanded - 1
        node = super().compose_node(parent, index)
        if collection:
            self._nesting -= 1
        if node.anchor is not None:
            self._sizes[id(node)] = self._expanded - before
        return node


class _BoundedScanner(RoundTripScanner):
    """ruamel's round-trip scanner that stops at a flow collection (``[`` or ``{``) nested deeper
    than :data:`MAX_YAML_DEPTH`. The composer's depth check alone comes too late for a long run of
    ``[``: the scanner looks ahead up to 1024 characters for a simple key, and each open bracket
    is a candidate it rescans (about half a second for ``[`` x 1000)."""

    def fetch_flow_collection_start(self, TokenClass: Any, to_push: str) -> None:
        if self.flow_level >= MAX_YAML_DEPTH:
            raise _LimitExceeded(f"nested more than {MAX_YAML_DEPTH} levels deep (the limit)", self.reader.get_mark())
        super().fetch_flow_collection_start(TokenClass, to_push)


def _yaml() -> YAML:
    y = YAML(typ="rt")
    y.allow_duplicate_keys = False
    y.Composer = _BoundedComposer
    y.Scanner = _BoundedScanner
    return y


def _where(source: str, mark: Any) -> str:
    return f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source


def _kib(n: int) -> str:
    return f"{n / 1024:.0f} KiB" if n >= 10 * 1024 else f"{n} bytes"


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text; a syntax error or a crossed limit (see the module) becomes a
    :class:`ConfigError` naming ``source:line:col``."""
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_YAML_BYTES:
        raise ConfigError(
            f"{source}: {_kib(size)}, larger than the {_kib(MAX_YAML_BYTES)} limit of YAML files; is it the right file?"
        )
    try:
        return _yaml().load(io.StringIO(text))
    except _LimitExceeded as exc:
        raise ConfigError(f"{_where(source, exc.mark)}: {exc.message}") from None
    except RecursionError:  # pragma: no cover - the depth limit comes first
        raise ConfigError(f"{source}: nested too deeply to read") from None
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
    except (ValueError, TypeError, OverflowError, ArithmeticError) as exc:
        # ruamel's constructors raise these for a value of a known tag that is not one
        # (``2020-02-30``, ``!!int x``); they carry no position.
        raise ConfigError(f"{source}: YAML value that cannot be read: {exc}") from None


def read_yaml(path: str | Path) -> Any:
    """Read and parse the YAML file ``path`` (at most :data:`MAX_YAML_BYTES` bytes are read)."""
    return parse_yaml(read_yaml_text(path), str(path))


def read_yaml_text(path: str | Path) -> str:
    """The text of the YAML file ``path``, as :func:`read_yaml` parses it (at most
    :data:`MAX_YAML_BYTES` bytes, UTF-8, universal newlines); ConfigError naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
            if len(raw) > MAX_YAML_BYTES:
                try:
                    size = os.fstat(f.fileno()).st_size
                except OSError:  # pragma: no cover
                    size = 0
                found = _kib(size) if size > MAX_YAML_BYTES else f"more than {_kib(MAX_YAML_BYTES)}"
                raise ConfigError(
                    f"{p}: {found}, larger than the {_kib(MAX_YAML_BYTES)} limit of YAML files; is it the right file?"
                )
        # As Path.read_text does (universal newlines), so positions stay those of an editor.
        text = raw.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    return text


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
