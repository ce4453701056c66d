"""A harness that runs real PX4 SITL (the built-in SIH quadrotor, headless) for the tests.

Model: PX4's own ``test/mavsdk_tests`` runner — one PX4 process per test case, its own log,
a speed factor, a timeout per case. Nothing of PX4 is in this repository and nothing here builds
it: the user points ``PX4_SITL_DIR`` at a PX4 build folder (the one holding ``bin/px4`` and
``etc/``, e.g. ``PX4-Autopilot/build/px4_sitl_default`` after ``make px4_sitl_default``).

Conventions
-----------
* **Instance and ports.** Each PX4 gets an instance number ``N`` in 0..9 (:func:`ports_for`):
  its API link sends to UDP ``14540+N`` and listens on ``14580+N``; its ground-station link
  listens on ``18570+N``; its MAVLink system id is ``N+1``. :func:`allocate_instance` takes the
  first ``N`` whose lock file (``$TMPDIR/tiltx-sitl-locks/instance-N.lock``, ``flock``) it can
  hold, whose PX4 daemon lock (``/tmp/px4_lock-N``) nobody holds and whose ports are free, so
  parallel test processes and a user's own PX4 never share ports.
* **Process.** ``PX4_SIM_MODEL=sihsim_quadx PX4_SIMULATOR=sihsim HEADLESS=1 <build>/bin/px4 -i N
  -d <build>/etc`` (airframe 10040), started in an empty working folder of the test, in its own
  session (process group). PX4's stdout/stderr go to ``px4.stdout.log`` / ``px4.stderr.log``
  there and its ULog files stay under ``log/`` there, beside our MCAP log.
* **Speed.** ``TILTX_SITL_SPEED`` (default 1) becomes ``PX4_SIM_SPEED_FACTOR``.
* **Stop.** :func:`stop_process_group`: SIGINT to the whole group, then SIGKILL after a grace
  period; always, also when a test fails or times out (the fixtures call it in ``finally``).
* **Ready.** MAVSDK connected and PX4's health good (:meth:`tiltx_mission.vehicle.Vehicle.wait_ready`)
  within a timeout, while checking that PX4 is still running (an early exit reports the end of
  PX4's log).
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import errno
import fcntl
import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import AsyncIterator, Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

ENV_BUILD = "PX4_SITL_DIR"
ENV_SPEED = "TILTX_SITL_SPEED"
PX4_DOCS = "https://docs.px4.io/main/en/dev_setup/building_px4.html"
SIH_DOCS = "https://docs.px4.io/main/en/sim_sih/"
SIH_MODEL = "sihsim_quadx"  # airframe 10040
MAX_INSTANCE = 9  # above 9 PX4 sends every API link to 14549
SIH_IMU_NOISE = {"EKF2_ACC_NOISE": 1.0, "EKF2_GYR_NOISE": 0.1}
"""EKF2's IMU process noise for SIH's IMU (PX4's own per-airframe tuning step, "ECL/EKF Overview &
Tuning"; not advice for a real vehicle, whose IMU is far quieter). SIH adds white noise to every IMU
sample when armed, accel 0.5/1.7/1.4 m/s^2 and gyro 0.14/0.07/0.03 rad/s on body x/y/z (sih.cpp);
PX4's defaults (0.35 m/s^2, 0.015 rad/s) model body y and the roll gyro 3-6x too quiet. With them
PX4's ULog against SIH's truth showed the velocity estimate off by up to 0.8-1.1 m/s on GPS and
the east estimate 0.28 s behind the truth on vision, and the position controller closing on that
estimate moved the vehicle (tests/sitl/ulog_truth.py; docs/sitl.md). Both values are at their
maxima; the mocap flights also run SIH at 1 kHz (halving the noise density)."""

SKIP_MESSAGE = (
    f"PX4 SITL tests need a PX4 SITL build: build PX4-Autopilot per PX4's docs ({PX4_DOCS}) with "
    f"`make px4_sitl_default`, then set {ENV_BUILD} to the build folder that holds bin/px4 and etc/ "
    f"(e.g. {ENV_BUILD}=~/PX4-Autopilot/build/px4_sitl_default) and run tests/sitl/run_sitl_tests.sh; "
    "see docs/sitl.md"
)


class SitlSetupError(RuntimeError):
    """PX4_SITL_DIR is set but unusable, or PX4 did not come up."""


# ---------------------------------------------------------------------- finding PX4


def build_problem(build: Path) -> str | None:
    """Why ``build`` is not a usable PX4 SITL build folder, or None if it is."""
    if not build.is_dir():
        return f"{ENV_BUILD}={build}: no such folder"
    px4 = build / "bin" / "px4"
    if not px4.is_file():
        return f"{ENV_BUILD}={build}: no bin/px4 there (point it at PX4-Autopilot/build/px4_sitl_default)"
    if not os.access(px4, os.X_OK):
        return f"{ENV_BUILD}={build}: bin/px4 is not executable"
    airframes = build / "etc" / "init.d-posix" / "airframes"
    if not (build / "etc").is_dir():
        return f"{ENV_BUILD}={build}: no etc/ folder (ROMFS) beside bin/"
    if airframes.is_dir() and not any(airframes.glob(f"*_{SIH_MODEL}")):
        return f"{ENV_BUILD}={build}: this build has no SIH airframe *_{SIH_MODEL} (10040); see {SIH_DOCS}"
    return None


def find_build(env: Mapping[str, str] | None = None) -> Path | None:
    """The PX4 build folder from ``PX4_SITL_DIR``; None if unset. Raises :class:`SitlSetupError`
    when it is set but unusable (a misconfiguration must not pass as a skip)."""
    env = os.environ if env is None else env
    text = env.get(ENV_BUILD, "").strip()
    if not text:
        return None
    build = Path(text).expanduser().resolve()
    problem = build_problem(build)
    if problem:
        raise SitlSetupError(problem)
    return build


def require_build() -> Path:
    """:func:`find_build` for a test: skipped, saying how to enable it, when ``PX4_SITL_DIR`` is
    unset; failed (not skipped) when it is set but unusable."""
    import pytest

    try:
        build = find_build()
    except SitlSetupError as exc:
        pytest.fail(str(exc), pytrace=False)
    if build is None:
        pytest.skip(SKIP_MESSAGE)
    return build


def speed_factor(env: Mapping[str, str] | None = None) -> float:
    env = os.environ if env is None else env
    text = env.get(ENV_SPEED, "1").strip() or "1"
    try:
        k = float(text)
    except ValueError:
        raise SitlSetupError(f"{ENV_SPEED}={text!r}: not a number") from None
    if not 0 < k <= 10:
        raise SitlSetupError(f"{ENV_SPEED}={text}: must be within (0, 10]")
    return k


# ---------------------------------------------------------------------- instances and ports


@dataclass(frozen=True)
class Ports:
    """What PX4 instance ``n`` uses (ROMFS init.d-posix/px4-rc.mavlink)."""

    instance: int
    api_remote: int  # PX4 sends the API/offboard link here (MAVSDK listens)
    api_local: int  # PX4 listens for the API link here
    gcs_local: int  # PX4's ground-station link listens here (QGC, a pilot)
    system_id: int
    others: tuple[int, ...]  # payload, gimbal and SIH display links PX4 also binds

    @property
    def all_bound_by_px4(self) -> tuple[int, ...]:
        return (self.api_local, self.gcs_local, *self.others)


def ports_for(n: int) -> Ports:
    if not 0 <= n <= MAX_INSTANCE:
        raise ValueError(f"PX4 instance {n}: must be 0..{MAX_INSTANCE} (above 9 all API links share 14549)")
    return Ports(
        instance=n,
        api_remote=14540 + n,
        api_local=14580 + n,
        gcs_local=18570 + n,
        system_id=n + 1,
        others=(14280 + n, 13030 + n, 19450 + n),
    )


def udp_port_free(port: int) -> bool:
    """Nothing is bound to UDP ``port`` (checked on the wildcard address, as PX4 binds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _px4_lock_held(n: int, px4_lock_dir: Path) -> bool:
    path = px4_lock_dir / f"px4_lock-{n}"
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


@dataclass
class InstanceLease:
    ports: Ports
    lock_path: Path
    _fd: int | None = field(default=None, repr=False)

    @property
    def instance(self) -> int:
        return self.ports.instance

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __enter__(self) -> InstanceLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def default_lock_dir() -> Path:
    return Path(tempfile.gettempdir()) / "tiltx-sitl-locks"


def allocate_instance(
    candidates: Iterable[int] = range(MAX_INSTANCE + 1),
    *,
    lock_dir: Path | None = None,
    px4_lock_dir: Path = Path("/tmp"),
    port_free: Callable[[int], bool] = udp_port_free,
) -> InstanceLease:
    """Hold the first free PX4 instance number (see the module docstring). Raises
    :class:`SitlSetupError` if none is free."""
    lock_dir = lock_dir or default_lock_dir()
    lock_dir.mkdir(parents=True, exist_ok=True)
    busy: list[str] = []
    for n in candidates:
        ports = ports_for(n)
        path = lock_dir / f"instance-{n}.lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            busy.append(f"{n}: held by another test process")
            continue
        why = None
        if _px4_lock_held(n, px4_lock_dir):
            why = f"{n}: a PX4 instance {n} is already running ({px4_lock_dir}/px4_lock-{n})"
        else:
            taken = [p for p in (ports.api_remote, *ports.all_bound_by_px4) if not port_free(p)]
            if taken:
                why = f"{n}: UDP port(s) {', '.join(map(str, taken))} in use"
        if why:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            busy.append(why)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return InstanceLease(ports, path, fd)
    raise SitlSetupError("no free PX4 instance: " + "; ".join(busy))


# ---------------------------------------------------------------------- command line


def px4_command(build: Path, instance: int) -> list[str]:
    return [str(build / "bin" / "px4"), "-i", str(instance), "-d", str(build / "etc")]


def px4_env(
    base: Mapping[str, str], speed: float = 1.0, home: tuple[float, float, float] | None = None
) -> dict[str, str]:
    env = dict(base)
    env.update(
        {
            "PX4_SIM_MODEL": SIH_MODEL,
            "PX4_SIMULATOR": "sihsim",
            "HEADLESS": "1",
            "PX4_SIM_SPEED_FACTOR": f"{speed:g}",
        }
    )
    if home is not None:
        env["PX4_HOME_LAT"], env["PX4_HOME_LON"], env["PX4_HOME_ALT"] = (f"{v:.7f}" for v in home)
    return env


# ---------------------------------------------------------------------- process groups


_GROUPS: dict[int, subprocess.Popen[Any]] = {}


def _kill_leftover_groups() -> None:
    """At interpreter exit: no process group of ours outlives the test run, even if a fixture's
    teardown never ran (e.g. an event loop broken by a timeout)."""
    for proc in list(_GROUPS.values()):
        with contextlib.suppress(Exception):
            stop_process_group(proc, sigint_wait_s=2.0)


atexit.register(_kill_leftover_groups)


def start_process_group(
    cmd: list[str], *, cwd: Path, env: Mapping[str, str], stdout_path: Path, stderr_path: Path
) -> subprocess.Popen[bytes]:
    """Start ``cmd`` as the leader of a new session (its own process group), output to files.
    Every group started here is stopped at interpreter exit if nobody stopped it before."""
    out: IO[bytes] = open(stdout_path, "wb")  # noqa: SIM115 - closed once the child has them
    err: IO[bytes] = open(stderr_path, "wb")  # noqa: SIM115
    try:
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=dict(env), stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True
        )
        _GROUPS[proc.pid] = proc
        return proc
    finally:
        out.close()
        err.close()


def stop_process_group(proc: subprocess.Popen[Any], sigint_wait_s: float = 5.0, kill_wait_s: float = 5.0) -> int:
    """SIGINT to the process group of ``proc`` (the leader of its session), SIGKILL to the group
    if the leader has not exited after ``sigint_wait_s``; also SIGKILL to any member left behind.
    Returns the leader's exit status (negative: the signal)."""
    pgid = proc.pid
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, signal.SIGINT)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(sigint_wait_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)
    if proc.returncode is None:
        proc.wait(kill_wait_s)
    _GROUPS.pop(pgid, None)
    return int(proc.returncode)


def group_members(pgid: int) -> list[int] | None:
    """Live (not zombie) processes of group ``pgid`` from /proc; None where there is no /proc."""
    proc = Path("/proc")
    if not (proc / "self" / "stat").exists():
        return None
    out = []
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return out


def group_alive(pgid: int) -> bool:
    """Whether any process of group ``pgid`` is still running (zombies do not count)."""
    members = group_members(pgid)
    if members is not None:
        return bool(members)
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ---------------------------------------------------------------------- PX4 SITL


def tail(path: Path, lines: int = 30) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return f"({path} unreadable)"
    return "\n".join(text.splitlines()[-lines:])


@dataclass
class Px4Sitl:
    """One PX4 SITL process (see the module docstring). ``with Px4Sitl(...) as px4`` starts and
    always stops it."""

    build: Path
    workdir: Path
    lease: InstanceLease
    speed: float = 1.0
    home: tuple[float, float, float] | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    """PX4 parameters set at boot (``PX4_PARAM_<name>``, rcS: after the airframe's defaults)."""
    proc: subprocess.Popen[bytes] | None = None
    returncode: int | None = None
    has_px4_params = True  # a stand-in (the harness's own tests) has not got PX4's parameters

    @property
    def ports(self) -> Ports:
        return self.lease.ports

    @property
    def stdout_path(self) -> Path:
        return self.workdir / "px4.stdout.log"

    @property
    def stderr_path(self) -> Path:
        return self.workdir / "px4.stderr.log"

    @property
    def api_url(self) -> str:
        """Where a MAVSDK client listens to get PX4's API link directly."""
        return f"udpin://127.0.0.1:{self.ports.api_remote}"

    @property
    def gcs_address(self) -> tuple[str, int]:
        return ("127.0.0.1", self.ports.gcs_local)

    def command(self) -> list[str]:
        return px4_command(self.build, self.ports.instance)

    def environment(self) -> dict[str, str]:
        env = px4_env(os.environ, self.speed, self.home)
        env.update({f"PX4_PARAM_{k}": f"{v:g}" for k, v in self.params.items()})
        return env

    def start(self) -> Px4Sitl:
        self.workdir.mkdir(parents=True, exist_ok=True)
        if any(p for p in self.workdir.iterdir() if p.name not in (self.stdout_path.name, self.stderr_path.name)):
            raise SitlSetupError(f"PX4 working folder {self.workdir} is not empty")
        self.proc = start_process_group(
            self.command(),
            cwd=self.workdir,
            env=self.environment(),
            stdout_path=self.stdout_path,
            stderr_path=self.stderr_path,
        )
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check_running(self) -> None:
        if self.proc is not None and self.proc.poll() is not None:
            raise SitlSetupError(
                f"PX4 exited with {self.proc.returncode}; end of {self.stdout_path}:\n{tail(self.stdout_path)}"
                f"\n{self.stderr_path}:\n{tail(self.stderr_path, 10)}"
            )

    def stop(self) -> int | None:
        if self.proc is not None and self.returncode is None:
            self.returncode = stop_process_group(self.proc)
        self.lease.release()
        return self.returncode

    def ulogs(self) -> list[Path]:
        return sorted(self.workdir.rglob("*.ulg"))

    def output(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def __enter__(self) -> Px4Sitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def wait(self, what: Callable[[], Any], timeout_s: float, description: str) -> Any:
        """Await ``what()`` (a coroutine factory) while checking that PX4 keeps running."""
        task = asyncio.ensure_future(what())
        deadline = time.monotonic() + timeout_s
        try:
            while not task.done():
                self.check_running()
                if time.monotonic() > deadline:
                    raise SitlSetupError(
                        f"PX4 not {description} within {timeout_s:g} s; end of its log:\n{tail(self.stdout_path)}"
                    )
                await asyncio.wait({task}, timeout=0.2)
            return task.result()
        finally:
            if not task.done():
                task.cancel()
                with contextlib.suppress(BaseException):
                    await task

    async def connect_ready(self, url: str | None = None, timeout_s: float = 60.0, **connect_kwargs: Any) -> Any:
        """A :class:`~tiltx_mission.vehicle.Vehicle` connected on ``url`` (default: PX4's API
        link) once PX4 reports ready (health good, home set), as PX4's companion computer (our
        system id is this instance's, N+1)."""
        from tiltx_mission.vehicle import Vehicle

        url = url or self.api_url
        connect_kwargs.setdefault("system_id", self.ports.system_id)
        t_end = time.monotonic() + timeout_s

        async def connect_and_wait() -> Any:
            v = await Vehicle.connect(url, timeout_s=max(1.0, t_end - time.monotonic()), **connect_kwargs)
            try:
                await v.wait_ready(min_battery=0.3, timeout_s=max(1.0, t_end - time.monotonic()))
            except BaseException:
                await v.close()
                raise
            return v

        return await self.wait(connect_and_wait, timeout_s + 5.0, f"ready on {url}")

    async def wait_ready(self, url: str | None = None, timeout_s: float = 60.0) -> None:
        """Wait until PX4 is ready (as :meth:`connect_ready`), then release the link again."""
        v = await self.connect_ready(url, timeout_s)
        await v.close()


@dataclass
class SitlRig:
    """What the vehicle-interface tests get (the fields of tests/vehicle's ``Rig``)."""

    kind: str
    vehicle: Any
    faults: Any
    time_scale: float
    px4: Px4Sitl
    sim: None = None


@contextlib.contextmanager
def px4_sitl(
    build: Path,
    workdir: Path,
    *,
    speed: float | None = None,
    cls: type[Px4Sitl] = Px4Sitl,
    home: tuple[float, float, float] | None = None,
    params: Mapping[str, float] | None = None,
) -> Iterator[Px4Sitl]:
    """Allocate an instance, start PX4 in ``workdir``, stop it and free the instance afterwards.
    (``cls``: a stand-in with another ``command()``, for the harness's own tests; ``home``: SIH's
    home; ``params``: PX4 parameters set at boot.)"""
    lease = allocate_instance()
    px4 = cls(
        build, workdir, lease, speed=speed_factor() if speed is None else speed, home=home, params=dict(params or {})
    )
    try:
        px4.start()
        yield px4
    finally:
        px4.stop()


@contextlib.asynccontextmanager
async def px4_rig(
    build: Path, workdir: Path, *, speed: float | None = None, cls: type[Px4Sitl] = Px4Sitl
) -> AsyncIterator[tuple[Any, Any, Px4Sitl]]:
    """PX4 SITL with a :class:`~tiltx_mission.vehicle.Vehicle` connected through a UDP relay (so
    the link can be cut) and a fault injector: ``(vehicle, faults, px4)``. For the shared
    vehicle-interface tests (tests/vehicle) and tests/sitl."""
    from px4faults import Px4Faults
    from udp_relay import UdpRelay, free_udp_port

    from tiltx_mission.clock import ScaledClock

    with px4_sitl(build, workdir, speed=speed, cls=cls) as px4:
        client_port = free_udp_port()
        relay = UdpRelay(("127.0.0.1", px4.ports.api_remote), ("127.0.0.1", client_port))
        relay.start()
        faults = Px4Faults(px4, relay)
        try:
            vehicle = await px4.connect_ready(f"udpin://127.0.0.1:{client_port}", clock=ScaledClock(px4.speed))
            try:
                yield vehicle, faults, px4
            finally:
                await vehicle.close()
        finally:
            faults.close()
            relay.stop()
