"""How coupled the parts of a stack are, measured from the source (issue #23).

A *stack* is a set of modules that together make one object the rest of the package uses (the
vehicle link, the servo bus, the manipulator controller, the log audit). The measure says
whether their classes are parts that each own their state, or layers of one object:

``layers``
    Classes that inherit from a concrete class of the same stack (a mixin layer). Abstract
    interfaces (a base with ``ABC``/``Protocol`` in its bases or an ``@abstractmethod``),
    exceptions, enums and named tuples are not layers.
``shared attrs``
    ``self.X`` attributes of one object that a module other than X's owner reads or writes
    (the owner: the module whose class assigns X in ``__init__``, else the first base that
    assigns it). ``written`` counts those written by a module that is not the owner.
``foreign writes``
    Stores into another object's attribute: ``self.part.x = ...`` or ``param.x = ...`` (a
    function parameter other than ``self``), and ``setattr(...)`` on either. A part changes
    another's state only by calling it.
``upward calls``
    ``self.m`` used in a class where ``m`` is defined neither in it nor in its bases of the
    stack, but in a subclass; and method stubs (a body of ``...``/``pass``/``raise
    NotImplementedError``) in a concrete class of the stack that a subclass overrides.
``private from tests``
    References from ``tests/`` to a private name (``_x``, not dunder) that a class of the stack
    defines (a method or a ``self._x`` attribute), through anything but ``self``/``cls``: an
    attribute access, ``setattr``/``getattr``/``monkeypatch.setattr`` with the name as a string.

A finding on a line that carries ``# arch-ok: REASON`` is not counted (listed as allowed with
``--details``): for a store the design wants, e.g. into a third-party object whose API is an
attribute (dynamixel-sdk's ``PortHandler.is_using``). Keep them few and give the reason.

Run ``python tests/arch_coupling.py`` (``--details`` lists each finding with its place) from the
repository's root; ``tests/unit/test_arch_coupling.py`` asserts zeros for the stacks in
``COMPOSED``.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "tiltx_mission"

STACKS: dict[str, list[str]] = {
    "vehicle": ["vehicle/*.py"],
    "manipulator": ["manipulator/*.py"],
    "servo bus": ["servo/*.py"],
    "audit": ["flightlog/audit*.py"],
}
"""Each stack's modules, as globs under ``tiltx_mission/`` (sub-packages such as
``vehicle/sim`` and ``servo/emulator`` are other objects, not in the stack)."""

COMPOSED: tuple[str, ...] = ("vehicle", "manipulator", "servo bus", "audit")
"""The stacks whose measure must be all zeros (``tests/unit/test_arch_coupling.py``)."""

_NOT_LAYER_BASES = {"ABC", "Protocol", "Exception", "Enum", "IntEnum", "StrEnum", "NamedTuple", "TypedDict"}


@dataclass
class _Class:
    name: str
    module: str
    node: ast.ClassDef
    bases: list[str]
    methods: dict[str, ast.FunctionDef | ast.AsyncFunctionDef] = field(default_factory=dict)
    init_attrs: set[str] = field(default_factory=set)
    all_attrs: set[str] = field(default_factory=set)
    abstract: bool = False


@dataclass
class Finding:
    metric: str
    where: str
    what: str


@dataclass
class Measure:
    stack: str
    modules: int = 0
    layers: int = 0
    shared_attrs: int = 0
    shared_written: int = 0
    foreign_writes: int = 0
    upward_calls: int = 0
    private_from_tests: int = 0
    findings: list[Finding] = field(default_factory=list)
    allowed: list[Finding] = field(default_factory=list)

    def zero(self) -> bool:
        return not (
            self.layers
            or self.shared_attrs
            or self.shared_written
            or self.foreign_writes
            or self.upward_calls
            or self.private_from_tests
        )


def stack_files(stack: str, root: Path = ROOT) -> list[Path]:
    pkg = root / "tiltx_mission"
    out: list[Path] = []
    for g in STACKS[stack]:
        out.extend(sorted(pkg.glob(g)))
    return [p for p in out if p.name != "__init__.py" or p.stat().st_size > 0]


def _base_name(b: ast.expr) -> str:
    if isinstance(b, ast.Name):
        return b.id
    if isinstance(b, ast.Attribute):
        return b.attr
    if isinstance(b, ast.Subscript):
        return _base_name(b.value)
    return ""


def _self_attr(node: ast.AST) -> str | None:
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
        return node.attr
    return None


def _is_stub(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    body = [s for s in fn.body if not (isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant))]
    if not body:
        return True  # docstring only
    if len(body) != 1:
        return False
    s = body[0]
    if isinstance(s, ast.Pass):
        return True
    if isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) and s.value.value is Ellipsis:
        return True
    if isinstance(s, ast.Raise) and s.exc is not None:
        exc = s.exc.func if isinstance(s.exc, ast.Call) else s.exc
        return _base_name(exc) == "NotImplementedError"
    return False


def _classes(files: list[Path]) -> dict[str, _Class]:
    out: dict[str, _Class] = {}
    for f in files:
        mod = str(f.relative_to(f.parents[2]))
        tree = ast.parse(f.read_text(), filename=str(f))
        for node in tree.body:
            if not isinstance(node, ast.ClassDef):
                continue
            c = _Class(node.name, mod, node, [_base_name(b) for b in node.bases])
            for item in node.body:
                if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef):
                    c.methods[item.name] = item
                    if any(_base_name(d) == "abstractmethod" for d in item.decorator_list):
                        c.abstract = True
                    for sub in ast.walk(item):
                        targets: list[ast.expr] = []
                        if isinstance(sub, ast.Assign):
                            targets = sub.targets
                        elif isinstance(sub, ast.AugAssign | ast.AnnAssign):
                            targets = [sub.target]
                        for t in targets:
                            for el in ast.walk(t):
                                a = _self_attr(el)
                                if a is not None and isinstance(el.ctx, ast.Store):
                                    c.all_attrs.add(a)
                                    if item.name == "__init__":
                                        c.init_attrs.add(a)
                elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    c.all_attrs.add(item.target.id)  # class-level field (dataclass, declared attribute)
                elif isinstance(item, ast.Assign):
                    for t in item.targets:
                        if isinstance(t, ast.Name):
                            c.all_attrs.add(t.id)
            if any(b in ("ABC", "Protocol") for b in c.bases):
                c.abstract = True
            out[c.name] = c
    return out


def _not_layer_base(name: str, classes: dict[str, _Class], seen: set[str] | None = None) -> bool:
    """A base that does not make its subclass a layer: abstract, an exception, an enum..."""
    if name in _NOT_LAYER_BASES or name.endswith(("Error", "Exception", "Fault")):
        return True
    c = classes.get(name)
    if c is None:
        return True  # not of this stack
    if c.abstract:
        return True
    seen = seen or set()
    if name in seen:
        return False
    seen.add(name)
    return any(b in _NOT_LAYER_BASES or b.endswith(("Error", "Exception")) for b in c.bases) and not any(
        b in classes and not _not_layer_base(b, classes, seen) for b in c.bases
    )


def _mro(name: str, classes: dict[str, _Class]) -> list[_Class]:
    """The class and its bases within the stack, depth first (good enough for ownership)."""
    out: list[_Class] = []
    stack = [name]
    while stack:
        n = stack.pop(0)
        c = classes.get(n)
        if c is None or c in out:
            continue
        out.append(c)
        stack.extend(c.bases)
    return out


def _owner(attr: str, mro: list[_Class]) -> str | None:
    for c in mro:
        if attr in c.init_attrs:
            return c.module
    for c in reversed(mro):  # the most basic class that assigns it
        if attr in c.all_attrs or attr in c.methods:
            return c.module
    return None


def _subclasses(name: str, classes: dict[str, _Class]) -> list[_Class]:
    return [c for c in classes.values() if c.name != name and any(m.name == name for m in _mro(c.name, classes)[1:])]


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> set[str]:
    a = fn.args
    names = {x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)}
    if a.vararg:
        names.add(a.vararg.arg)
    if a.kwarg:
        names.add(a.kwarg.arg)
    return names - {"self", "cls"}


def _foreign_store(t: ast.expr, params: set[str]) -> str | None:
    if not isinstance(t, ast.Attribute):
        return None
    v = t.value
    if isinstance(v, ast.Attribute) and _self_attr(v) is not None:
        return f"self.{v.attr}.{t.attr}"
    if isinstance(v, ast.Name) and v.id in params:
        return f"{v.id}.{t.attr}"
    return None


def _allowed(path: Path, line: int) -> bool:
    try:
        text = path.read_text().splitlines()[line - 1]
    except (OSError, IndexError):
        return False
    return "# arch-ok:" in text


def measure(stack: str, root: Path = ROOT) -> Measure:
    m = _measure(stack, root)
    kept: list[Finding] = []
    for f in m.findings:
        path, _, line = f.where.partition(":")
        if line.isdigit() and _allowed(root / path, int(line)):
            m.allowed.append(f)
            attr = {
                "foreign write": "foreign_writes",
                "upward call": "upward_calls",
                "private from tests": "private_from_tests",
            }
            setattr(m, attr[f.metric], getattr(m, attr[f.metric]) - 1)
        else:
            kept.append(f)
    m.findings = kept
    return m


def _measure(stack: str, root: Path) -> Measure:
    files = stack_files(stack, root)
    classes = _classes(files)
    m = Measure(stack, modules=len(files))

    # layers
    for c in classes.values():
        layer_bases = [b for b in c.bases if b in classes and not _not_layer_base(b, classes)]
        if layer_bases:
            m.layers += 1
            m.findings.append(Finding("layers", c.module, f"{c.name}({', '.join(layer_bases)})"))

    # shared attributes across the modules of one object (only where there are layers)
    shared: dict[tuple[str, str], set[str]] = defaultdict(set)  # (owner module, attr) -> modules using it
    written: dict[tuple[str, str], set[str]] = defaultdict(set)
    for c in classes.values():
        mro = _mro(c.name, classes)
        if len(mro) < 2:
            continue
        own_names = set(c.all_attrs) | set(c.methods)
        for fn in c.methods.values():
            for node in ast.walk(fn):
                a = _self_attr(node)
                if a is None or a in own_names:
                    continue
                owner = _owner(a, mro)
                if owner is None or owner == c.module:
                    continue
                defined_as_method = any(a in k.methods for k in mro)
                if defined_as_method:
                    continue  # a call to a base's method is the next metric's business
                shared[(owner, a)].add(c.module)
                if isinstance(node.ctx, ast.Store | ast.Del):  # type: ignore[attr-defined]
                    written[(owner, a)].add(c.module)
        # attributes the class writes although a base owns them
        for a in c.all_attrs:
            owner = _owner(a, mro)
            if owner is not None and owner != c.module:
                written[(owner, a)].add(c.module)
                shared[(owner, a)].add(c.module)
    m.shared_attrs = len(shared)
    m.shared_written = len(written)
    for (owner, a), users in sorted(shared.items()):
        w = " (written there)" if (owner, a) in written else ""
        m.findings.append(Finding("shared", owner, f"self.{a} used by {', '.join(sorted(users))}{w}"))

    # foreign writes
    for c in classes.values():
        for fn in c.methods.values():
            params = _params(fn)
            for node in ast.walk(fn):
                targets: list[ast.expr] = []
                if isinstance(node, ast.Assign):
                    targets = node.targets
                elif isinstance(node, ast.AugAssign | ast.AnnAssign):
                    targets = [node.target]
                elif isinstance(node, ast.Delete):
                    targets = node.targets
                for t in targets:
                    for el in ast.walk(t):
                        w = _foreign_store(el, params)  # type: ignore[arg-type]
                        if w is not None:
                            m.foreign_writes += 1
                            m.findings.append(Finding("foreign write", f"{c.module}:{el.lineno}", f"{c.name}: {w} ="))
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Name)
                    and node.func.id == "setattr"
                    and node.args
                    and not (isinstance(node.args[0], ast.Name) and node.args[0].id in ("self", "cls"))
                ):
                    m.foreign_writes += 1
                    m.findings.append(Finding("foreign write", f"{c.module}:{node.lineno}", f"{c.name}: setattr"))

    # upward calls
    for c in classes.values():
        mro = _mro(c.name, classes)
        known = set()
        for k in mro:
            known |= set(k.methods) | k.all_attrs
        subs = _subclasses(c.name, classes)
        sub_names = set()
        for s in subs:
            sub_names |= set(s.methods) | s.all_attrs
        for fn in c.methods.values():
            for node in ast.walk(fn):
                a = _self_attr(node)
                if a is not None and a not in known and a in sub_names:
                    m.upward_calls += 1
                    m.findings.append(Finding("upward call", f"{c.module}:{node.lineno}", f"{c.name}: self.{a}"))
        if not c.abstract:
            for name, fn in c.methods.items():
                if _is_stub(fn) and any(name in s.methods for s in subs):
                    m.upward_calls += 1
                    m.findings.append(Finding("upward call", f"{c.module}:{fn.lineno}", f"{c.name}.{name}: a stub"))

    # private names from tests
    private = set()
    for c in classes.values():
        for n in (*c.methods, *c.all_attrs):
            if n.startswith("_") and not n.startswith("__"):
                private.add(n)
    for f in sorted((root / "tests").rglob("*.py")):
        try:
            tree = ast.parse(f.read_text(), filename=str(f))
        except SyntaxError:
            continue
        rel = f.relative_to(root)
        for node in ast.walk(tree):
            hit = None
            if (
                isinstance(node, ast.Attribute)
                and node.attr in private
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
            ):
                hit = node.attr
            elif isinstance(node, ast.Call) and _base_name(node.func) in ("setattr", "getattr", "hasattr", "delattr"):
                for arg in node.args[1:2]:
                    if isinstance(arg, ast.Constant) and arg.value in private:
                        hit = str(arg.value)
            if hit is not None:
                m.private_from_tests += 1
                m.findings.append(Finding("private from tests", f"{rel}:{node.lineno}", hit))
    return m


def _table(ms: list[Measure]) -> str:
    head = "| stack | modules | layers | shared attrs | written by a non-owner | foreign writes | upward calls | private from tests |"
    rows = [head, "|" + "---|" * 8]
    for m in ms:
        rows.append(
            f"| {m.stack} | {m.modules} | {m.layers} | {m.shared_attrs} | {m.shared_written} | "
            f"{m.foreign_writes} | {m.upward_calls} | {m.private_from_tests} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("stacks", nargs="*", metavar="STACK", help=f"stacks to measure: {', '.join(STACKS)} (default: all)")
    p.add_argument("--details", action="store_true", help="list each finding with its place")
    a = p.parse_args(argv)
    unknown = [s for s in a.stacks if s not in STACKS]
    if unknown:
        p.error(f"unknown stack {unknown[0]!r} (choose from {', '.join(STACKS)})")
    ms = [measure(s) for s in (a.stacks or list(STACKS))]
    print(_table(ms))
    if a.details:
        for m in ms:
            for f in m.findings:
                print(f"{m.stack}: {f.metric}: {f.where}: {f.what}")
            for f in m.allowed:
                print(f"{m.stack}: allowed {f.metric}: {f.where}: {f.what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
