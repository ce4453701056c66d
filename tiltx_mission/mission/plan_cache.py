"""The plan cache: a compiled plan kept for the next ``validate`` or ``run`` of the same mission.

Compiling a mission on a calibrated profile solves the arm's statics (the hover's bend, the
insertion lines, the stow): about 4 s of CPU on the development machine, 16–18 s of wall time
under the Raspberry Pi 4 budget (docs/pi_budget.md), before every run. The plan is a function of
the mission file's text and path, the hardware profile it resolves to, and the code that compiles
it, so it is kept under the SHA-256 of exactly those, with the versions of Python, numpy and
tiltx-mission and a hash of tiltx-mission's source files: a kept plan is used only for the same
file, the same profile (every value, calibration included) and the same code. ``validate`` keeps
the plan it compiled; the ``run`` after it takes it instead of compiling again.

Where: ``$TILTX_PLAN_CACHE`` (a directory; ``off`` for no cache), else
``$XDG_CACHE_HOME/tiltx-mission/plans``, else ``~/.cache/tiltx-mission/plans``; ``validate`` and
``run`` take ``--no-plan-cache``. A kept plan is a pickle (the plan's own objects and arrays),
and loading a pickle runs code: the folder is made private (0700), each file is written private
(0600) and atomically, and a file is loaded only when it is a regular file of this user that
nobody else may write to. A file that cannot be loaded is left out with a warning and the plan is
compiled again (and kept again). Only a plan that took :data:`KEEP_MIN_S` or more to compile is
kept (a default profile's compiles in a tenth of a second). At most :data:`MAX_PLANS` plans are
kept; the least recently used go first. Nothing of a run depends on the cache being there.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import platform
import stat
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import tiltx_mission
from tiltx_mission.mission.plan import MissionSource, Plan, compile_mission, read_mission

ENV = "TILTX_PLAN_CACHE"
MAX_PLANS = 64
KEEP_MIN_S = 0.5
"""A plan that compiles in less (wall seconds) is not kept: only a calibrated profile's is worth it."""
FORMAT = b"tiltx-plan-cache 1"
SUFFIX = ".plan.pickle"

_code_hash: str | None = None


def default_directory() -> Path | None:
    """The cache's folder (see the module docstring); None when ``$TILTX_PLAN_CACHE`` is ``off``."""
    env = os.environ.get(ENV, "").strip()
    if env.lower() in ("off", "0", "no", "none"):
        return None
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no home directory to be found: no cache
            return None
    return Path(base) / "tiltx-mission" / "plans"


def code_hash() -> str:
    """SHA-256 of tiltx-mission's source files (names and contents), computed once per process
    (≈ 25 ms here): a change to any of them, an edit or an upgrade, makes every kept plan stale."""
    global _code_hash
    if _code_hash is None:
        h = hashlib.sha256()
        root = Path(tiltx_mission.__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0")
            h.update(p.read_bytes() + b"\0")
        _code_hash = h.hexdigest()
    return _code_hash


def plan_key(src: MissionSource) -> str:
    """The key of the plan of ``src``: SHA-256 of everything the compile depends on."""
    h = hashlib.sha256(FORMAT)
    for part in (
        platform.python_version(),
        np.__version__,
        tiltx_mission.__version__,
        code_hash(),
        str(Path(src.source).resolve()),
        src.source,
        src.text,
        src.profile.model_dump_json(),
    ):
        h.update(part.encode() + b"\0")
    return h.hexdigest()


@dataclass
class Loaded:
    """A plan from :func:`load_plan` and where it came from."""

    plan: Plan
    from_cache: bool
    path: Path | None = None
    """the cache's file (read or written); None with no cache or when it could not be written"""
    compiled_at: float | None = None
    """Unix time the plan was compiled (when it came from the cache)"""
    compile_s: float | None = None
    """wall seconds this call spent compiling (None when it came from the cache)"""
    warning: str | None = None
    """why the cache was not used or not written, in one line (the plan is good either way)"""

    def origin(self) -> str:
        """Where the plan came from, for the flight log's ``run`` metadata."""
        if self.from_cache and self.compiled_at is not None:
            when = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(self.compiled_at))
            return f"plan cache {self.path} (compiled at {when})"
        return "compiled"

    def describe(self) -> str:
        """One line for the user: where the plan came from."""
        if self.from_cache and self.compiled_at is not None:
            when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.compiled_at))
            return f"plan: compiled at {when}, taken from the plan cache ({self.path}); --no-plan-cache compiles it"
        if self.compile_s is None:
            return "plan: compiled"
        kept = f", kept in the plan cache for the next run ({self.path})" if self.path is not None else ""
        return f"plan: compiled in {self.compile_s:.1f} s{kept}"


def _private(path: Path, kind: str) -> str | None:
    """None when ``path`` is a ``kind`` ("file" or "folder", not a link) of this user that nobody
    else may write to; else why not."""
    try:
        st = path.lstat()
    except OSError as exc:
        return f"cannot read {path} ({exc.strerror})"
    if not (stat.S_ISREG(st.st_mode) if kind == "file" else stat.S_ISDIR(st.st_mode)):
        return f"{path} is not a {'regular file' if kind == 'file' else 'folder'}"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"the {kind} {path} is not yours"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"the {kind} {path} is writable by others"
    return None


def _safe_to_load(path: Path) -> str | None:
    """None when ``path`` may be unpickled: a private file in a private folder (:func:`_private`)."""
    return _private(path.parent, "folder") or _private(path, "file")


def _read(path: Path, key: str) -> tuple[Plan, float] | str:
    why = _safe_to_load(path)
    if why is not None:
        return why
    try:
        with path.open("rb") as f:
            entry = pickle.load(f)  # our own file, checked above (see the module docstring)
    except Exception as exc:
        return f"cannot load {path} ({type(exc).__name__}: {exc})"
    if (
        not isinstance(entry, dict)
        or entry.get("format") != FORMAT
        or entry.get("key") != key
        or not isinstance(entry.get("plan"), Plan)
    ):
        return f"{path} is not a plan of this mission"
    with contextlib.suppress(OSError):  # (a read-only cache is still read)
        os.utime(path)  # least recently used goes first
    return entry["plan"], float(entry.get("compiled_at", 0.0))


def _write(directory: Path, key: str, plan: Plan) -> Path:
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    why = _private(directory, "folder")
    if why is not None:
        raise OSError(why)
    path = directory / f"{key}{SUFFIX}"
    entry = {"format": FORMAT, "key": key, "compiled_at": time.time(), "plan": plan}
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=SUFFIX)  # 0600
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(entry, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _prune(directory)
    return path


def _prune(directory: Path) -> None:
    files = sorted(directory.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in files[MAX_PLANS:]:
        old.unlink(missing_ok=True)


def load_plan(
    path: str | Path, profile: str | Path | None = None, *, cache: bool = True, keep_min_s: float = KEEP_MIN_S
) -> Loaded:
    """Read and validate the mission ``path`` (its profile, or ``profile``) and give its plan: the
    kept one when the cache has the plan of exactly these inputs and this code, else compiled
    (and kept, if it took at least ``keep_min_s``). Raises :class:`~tiltx_mission.mission.plan.MissionError` as ``load_mission``
    does; a cache that cannot be read or written is never an error (``Loaded.warning``)."""
    src = read_mission(path, profile)
    directory = default_directory() if cache else None
    warning = None
    key = None
    if directory is not None:
        key = plan_key(src)
        file = directory / f"{key}{SUFFIX}"
        if file.exists():
            got = _read(file, key)
            if isinstance(got, str):
                warning = f"plan cache: {got}; compiling the plan again"
            else:
                return Loaded(got[0], True, file, compiled_at=got[1])
    t0 = time.monotonic()
    plan = compile_mission(src.mission, src.raw, src.source, src.profile)
    compile_s = time.monotonic() - t0
    written = None
    if directory is not None and key is not None and compile_s >= keep_min_s:
        try:
            written = _write(directory, key, plan)
        except (OSError, pickle.PicklingError, TypeError, AttributeError) as exc:
            warning = f"plan cache: cannot keep the plan in {directory} ({exc})"
    return Loaded(plan, False, written, compile_s=compile_s, warning=warning)


def print_warning(loaded: Loaded, command: str) -> None:
    """The cache's warning, if any, on stderr as the command's warning."""
    if loaded.warning:
        print(f"tiltx-mission {command}: warning: {loaded.warning}", file=sys.stderr, flush=True)


__all__ = ["ENV", "MAX_PLANS", "Loaded", "code_hash", "default_directory", "load_plan", "plan_key"]
