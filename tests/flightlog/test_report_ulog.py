"""PX4's ULog beside ours (tiltx_mission/flightlog/ulog.py): the clock alignment on synthetic
traces with a known shift, a small ULog written here in PX4's format and read back by pyulog,
and — marked ``sitl`` — a real PX4 SITL run's MCAP + ULog pair."""

from __future__ import annotations

import glob
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.flightlog.ulog import (
    NAV_STATES,
    Px4Log,
    UlogError,
    align,
    overlay,
    read_px4,
    xcorr_offset,
)

# ---------------------------------------------------------------- a minimal ULog writer (PX4's format)

_TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "?"}


def write_ulog(path: Path, topics: dict[str, tuple[list[tuple[str, str]], list[tuple]]]) -> None:
    """``topics``: name → (fields [(type, name)], rows); the first field must be
    ``uint64_t timestamp`` (µs since boot). Written as PX4's logger writes: file header, flag bits,
    format definitions, then add-logged and data messages in time order."""

    def msg(kind: bytes, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), kind[0]) + payload

    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += msg(b"B", bytes(16) + struct.pack("<QQQ", 0, 0, 0))
    for name, (fields, _) in topics.items():
        out += msg(b"F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())
    rows = []
    for msg_id, (name, (fields, data)) in enumerate(topics.items()):
        out += msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
        fmt = "<" + "".join(_TYPES[t] for t, _ in fields)
        rows += [(row[0], msg_id, struct.pack(fmt, *row)) for row in data]
    for _, msg_id, payload in sorted(rows, key=lambda r: r[0]):
        out += msg(b"D", struct.pack("<H", msg_id) + payload)
    path.write_bytes(bytes(out))


LPOS = [("uint64_t", "timestamp"), ("float", "x"), ("float", "y"), ("float", "z")]
STATUS = [("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("bool", "failsafe")]
FLAGS = [("uint64_t", "timestamp"), ("bool", "battery_warning"), ("bool", "geofence_breached")]
GPS = [("uint64_t", "timestamp"), ("uint64_t", "time_utc_usec")]


def px4_ulog(
    path: Path,
    unix_s: np.ndarray,
    ned: np.ndarray,
    boot_unix_s: float,
    frame_offset: np.ndarray,
    *,
    gps: bool,
    setpoint: np.ndarray | None = None,
) -> None:
    """A ULog of a PX4 that booted at Unix time ``boot_unix_s`` and whose local frame is ours
    shifted by ``frame_offset`` (PX4 = ours − offset), seen at ``unix_s``."""
    us = np.round((unix_s - boot_unix_s) * 1e6).astype(np.int64)
    p = ned - frame_offset
    sp = (setpoint if setpoint is not None else ned) - frame_offset
    n = len(us)
    topics: dict[str, tuple[list[tuple[str, str]], list[tuple]]] = {
        "vehicle_local_position": (LPOS, [(int(u), *map(float, row)) for u, row in zip(us, p, strict=True)]),
        "vehicle_local_position_setpoint": (
            LPOS,
            [(int(u), *map(float, row)) for u, row in zip(us, sp, strict=True)][::5],
        ),
        "vehicle_status": (
            STATUS,
            [
                (int(us[0]), 4, False),
                (int(us[n // 4]), 17, False),
                (int(us[n // 2]), 4, False),
                (int(us[3 * n // 4]), 5, True),
            ],
        ),
        "failsafe_flags": (FLAGS, [(int(us[0]), False, False), (int(us[3 * n // 4]), True, False)]),
    }
    if gps:
        topics["vehicle_gps_position"] = (GPS, [(int(u), round((u / 1e6 + boot_unix_s) * 1e6)) for u in us[::10]])
    write_ulog(path, topics)


def flight_profile(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Down (m) of a flight: 10 s on the ground, a 5 s climb to 2 m, a hover with wiggles, a landing."""
    up = np.interp(t, [0, 10, 15, 45, 50, 60], [0, 0, 2, 2, 0, 0])
    up = up + 0.05 * np.sin(0.7 * t) * (up > 0.5) + rng.normal(0, 0.01, len(t))
    return -up


# ---------------------------------------------------------------- alignment on synthetic traces


@pytest.mark.parametrize("shift", [-37.25, 0.0, 3.1, 1234.567])
def test_xcorr_recovers_a_known_shift(shift: float) -> None:
    rng = np.random.default_rng(7)
    t_ours = np.arange(0, 60, 0.1) + 1.7e9  # Unix seconds, 10 Hz
    t_px4 = np.arange(0, 60, 0.02)  # the same flight on PX4's boot clock, 50 Hz
    ours = -flight_profile(t_ours - 1.7e9, rng)
    px4 = -flight_profile(t_px4, rng)
    # PX4's boot time t corresponds to Unix t + 1.7e9 + shift: our trace is PX4's shifted by it
    got, peak = xcorr_offset(t_ours + shift, ours, t_px4, px4)
    assert got == pytest.approx(1.7e9 + shift, abs=0.05)
    assert peak > 0.95


def test_a_flat_altitude_cannot_be_aligned() -> None:
    t = np.arange(0, 30, 0.1)
    with pytest.raises(UlogError, match=r"changes by less than 0\.5 m"):
        xcorr_offset(t, np.zeros_like(t), t, np.zeros_like(t))


def _px4(t_boot: np.ndarray, pos: np.ndarray, gps: tuple[np.ndarray, np.ndarray] | None = None) -> Px4Log:
    e = np.zeros(0)
    g = gps or (e, e)
    return Px4Log("synthetic", t_boot, pos, e, np.zeros((0, 3)), None, e, e.astype(int), e.astype(bool), {}, g[0], g[1])


def test_gps_time_is_preferred_and_checked_against_the_altitude() -> None:
    rng = np.random.default_rng(3)
    boot_unix = 1.8e9
    t_boot = np.arange(5, 65, 0.02)
    pos = np.column_stack([0 * t_boot, 0 * t_boot, flight_profile(t_boot - 5, rng)])
    wall = np.arange(5, 65, 0.1) + boot_unix
    ours = flight_profile(wall - boot_unix - 5, rng)
    al = align(_px4(t_boot, pos, (t_boot[::50], t_boot[::50] + boot_unix)), wall, ours)
    assert al.method == "gps_time" and al.offset_s == pytest.approx(boot_unix, abs=1e-6)
    assert al.check_s is not None and abs(al.check_s) < 0.05
    assert "GPS time" in al.detail and "cross-correlation" in al.detail
    al2 = align(_px4(t_boot, pos), wall, ours)
    assert al2.method == "altitude_xcorr" and al2.offset_s == pytest.approx(boot_unix, abs=0.05)


# ---------------------------------------------------------------- a ULog file, read by pyulog


def test_read_px4_from_a_ulog_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    wall = 1.75e9 + np.arange(0, 60, 0.1)
    ned = np.column_stack([np.linspace(0, 4, len(wall)), 0.1 * np.ones(len(wall)), flight_profile(wall - wall[0], rng)])
    off = np.array([0.5, -0.25, 0.125])
    f = tmp_path / "px4.ulg"
    px4_ulog(f, wall, ned, boot_unix_s=wall[0] - 30.0, frame_offset=off, gps=True)
    assert f.stat().st_size < 100_000
    px = read_px4(f)
    np.testing.assert_allclose(px.t_pos, wall - wall[0] + 30.0, atol=1e-6)
    np.testing.assert_allclose(px.pos, ned - off, atol=1e-5)
    assert px.setpoint_topic == "vehicle_local_position_setpoint" and len(px.sp) == len(range(0, len(wall), 5))
    assert [NAV_STATES[int(s)] for s in px.nav_state] == ["AUTO_LOITER", "AUTO_TAKEOFF", "AUTO_LOITER", "AUTO_RTL"]
    assert list(px.flags) == ["battery_warning"]  # the flag never raised is left out
    ov = overlay(px, wall, wall - wall[0] + 12.0, ned)  # our t_s starts at 12 s
    assert ov.alignment.method == "gps_time"
    np.testing.assert_allclose(ov.frame_offset_ned_m, off, atol=1e-5)
    np.testing.assert_allclose(ov.t_pos, wall - wall[0] + 12.0, atol=1e-4)
    np.testing.assert_allclose(ov.pos, ned, atol=1e-5)
    changes = ov.nav_changes()
    assert [name for _, name in changes] == ["AUTO_LOITER", "AUTO_TAKEOFF", "AUTO_LOITER", "AUTO_RTL"]
    assert changes[1][0] == pytest.approx(12.0 + (wall[len(wall) // 4] - wall[0]), abs=1e-4)
    raised = [(name, up) for _, name, up in ov.failsafe_changes()]
    assert raised == [("failsafe_flags.battery_warning", True), ("vehicle_status.failsafe", True)]


def test_not_a_ulog_is_one_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "x.ulg"
    f.write_bytes(b"not a ulog at all")
    with pytest.raises(UlogError, match="not a readable ULog"):
        read_px4(f)
    with pytest.raises(UlogError, match="no such file"):
        read_px4(tmp_path / "missing.ulg")
    write_ulog(f, {"vehicle_status": (STATUS, [(1000, 4, False)])})
    with pytest.raises(UlogError, match="no vehicle_local_position"):
        read_px4(f)


# ---------------------------------------------------------------- a real SITL pair


def _sitl_pair() -> tuple[Path, Path] | None:
    """A wall-inspection SITL test's MCAP and PX4's ULog beside it: TILTX_SITL_RUN_DIR (the test's
    folder), else the newest under pytest's base folders."""
    dirs = [os.environ["TILTX_SITL_RUN_DIR"]] if os.environ.get("TILTX_SITL_RUN_DIR") else []
    dirs += sorted(
        glob.glob("/tmp/pytest-of-*/pytest-*/test_wall_inspection_mission*"), key=os.path.getmtime, reverse=True
    )
    for d in dirs:
        mcap = Path(d) / "run.mcap"
        ulogs = sorted(Path(d).glob("px4/log/**/*.ulg"))
        if mcap.is_file() and ulogs:
            return mcap, ulogs[-1]
    return None


@pytest.mark.sitl
def test_real_sitl_run_with_its_ulog(tmp_path: Path) -> None:
    from tiltx_mission.flightlog.report import write_report
    from tiltx_mission.flightlog.report_series import timeline_items

    if not os.environ.get("PX4_SITL_DIR"):
        pytest.skip(
            "needs a PX4 SITL run at speed 1 (the alignment assumes PX4's clock runs at wall speed): "
            "set PX4_SITL_DIR and run TILTX_SITL_SPEED=1 tests/sitl/run_sitl_tests.sh -k wall first"
        )
    pair = _sitl_pair()
    if pair is None:
        pytest.skip("no SITL wall-inspection run with its ULog found (set TILTX_SITL_RUN_DIR to the test's folder)")
    mcap, ulg = pair
    r = write_report(mcap, tmp_path / "sitl", ulog=ulg)
    px4 = r.px4
    assert px4 is not None
    assert px4.alignment.xcorr_peak is not None and px4.alignment.xcorr_peak > 0.9
    # after alignment PX4's estimate and ours (PX4's own, through MAVLink) agree closely
    d = r.data
    inside = (px4.t_pos > d.v_t[0]) & (px4.t_pos < d.v_t[-1])
    ours = np.column_stack([np.interp(px4.t_pos[inside], d.v_t, d.v_pos[:, i]) for i in range(3)])
    err = np.linalg.norm(ours - px4.pos[inside], axis=1)
    assert np.median(err) < 0.05, np.median(err)
    names = [name for _, name in px4.nav_changes()]
    assert "AUTO_TAKEOFF" in names and "AUTO_LAND" in names
    takeoff_t = next(t for t, name in px4.nav_changes() if name == "AUTO_TAKEOFF")
    step = next(i for i in timeline_items(d) if i.kind == "step" and "takeoff" in i.text)
    assert step.t_s - 1.0 < takeoff_t < (step.end_s or step.t_s) + 1.0  # PX4 took off during our takeoff step
    assert "PX4 nav state AUTO_TAKEOFF" in r.html.read_text(encoding="utf-8")
