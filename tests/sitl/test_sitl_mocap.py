"""The shipped mocap missions, unchanged, on real PX4 SITL flying on external vision (issue #24).

Per PX4 instance N the harness starts PX4 (SIH quadrotor) with EKF2 set for external vision and
GPS off (:data:`MOCAP_PARAMS`, as ``tiltx-mission mocap px4-params`` sets them), and a motion-capture
stand-in (:class:`~tiltx_mission.mocap.standin.GroundTruthMotive`) on SIH's display link
(UDP 19410+N): SIH's ground truth (HIL_STATE_QUATERNION, asked for at 100 Hz) served as NatNet
on 127.0.0.1 with 0.5 mm noise and 4 ms latency. The run is the user's command with
``--mocap-config`` naming the stand-in and the vehicle's rigid body: the bridge inside the
supervisor sends PX4 the pose (MAVSDK Mocap, VISION_POSITION_ESTIMATE), preflight checks that PX4 fuses it and
gives the GPS-less EKF2 its origin.

* ``missions/wall_inspection.yaml`` and ``missions/slice_cycle_flight.yaml`` complete (exit 0);
  PX4's hold distance during the arm moves (p50/p95/max, from our log) within the missions'
  0.15 m, printed for docs/sitl.md;
* a tracking loss during the insertion (the stand-in streams the body untracked): the
  ``positioning_lost`` decision, the retract before any vehicle command, a clean ``log audit``;
  what PX4 does on its own is printed (and recorded in docs/sitl.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from px4sitl import SIH_IMU_NOISE, Px4Sitl, px4_sitl
from sitl_mission import ROOT, start_mission

from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.hold_figures import hold_figures
from tiltx_mission.mocap.standin import GroundTruthMotive

pytestmark = pytest.mark.sitl

WALL = ROOT / "missions" / "wall_inspection.yaml"
SLICE = ROOT / "missions" / "slice_cycle_flight.yaml"
HOME = (47.397742, 8.545594, 488.0)
"""SIH's home (PX4_HOME_*) and the stand-in's origin; the bridge sends EKF2 its default origin, this
latitude/longitude at altitude 0 (``VisionSettings.px4_global_origin_deg``: PX4's EV height reset)."""
MOCAP_PARAMS = {
    "EKF2_EV_CTRL": 11,
    "EKF2_HGT_REF": 3,
    "EKF2_GPS_CTRL": 0,
    "EKF2_MAG_TYPE": 5,
    "EKF2_EV_NOISE_MD": 0,
    "EKF2_EVP_NOISE": 0.01,
    "EKF2_EVA_NOISE": 0.05,
    "EKF2_EV_DELAY": 10,  # the stand-in's 4 ms, the truth stream's age (up to its 10 ms period), the bridge
    "EKF2_BARO_CTRL": 0,  # indoors the barometer drifts in the wash; EV is the height reference
    "EKF2_RNG_CTRL": 0,  # SIH's range finder fused beside EV height put PX4's height 0.25 m off the truth
    # SIH's IMU, not advice for a vehicle (docs/sitl.md, "Why the holds wandered east"): SIH adds white
    # noise per sample, armed accel 0.5/1.7/1.4 m/s2 and gyro 0.14/0.07/0.03 rad/s on body x/y/z
    # (sih.cpp). At SIH's 250 Hz, EKF2's defaults model body y and the roll gyro 3-6x too quiet: PX4's
    # east estimate lagged SIH's truth 0.28 s and the holds wandered east. SIH runs at
    # min(IMU_GYRO_RATEMAX, IMU_INTEG_RATE): at 1 kHz the same noise per sample is half the density,
    # and EKF2 is told the noise it has (both at their maxima).
    "IMU_INTEG_RATE": 1000,
    "IMU_GYRO_RATEMAX": 1000,
    **SIH_IMU_NOISE,
}
EXIT_FAILSAFE = 4


@contextlib.contextmanager
def mocap_px4(build: Path, workdir: Path) -> Iterator[tuple[Px4Sitl, GroundTruthMotive, Path]]:
    """PX4 on external vision, the stand-in on its SIH display link, and the run's mocap config."""
    cfg = MocapConfig(
        server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False,
        bodies=[BodyMap(frame="U", name="TiltX_UAV", id=1)],
    )  # fmt: skip
    with px4_sitl(build, workdir / "px4", home=HOME, params=MOCAP_PARAMS) as px4:
        truth_port = 19410 + px4.ports.instance
        with GroundTruthMotive(cfg, HOME, truth_port=truth_port, rate_hz=100.0, noise_m=0.0005, latency_s=0.004) as m:
            path = workdir / "mocap.yaml"
            path.write_text(
                "server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: false\n"
                f"command_port: {m.command_port}\nbodies:\n  - {{frame: U, name: TiltX_UAV, id: 1}}\n"
            )
            asyncio.run(_booted(px4, m))
            yield px4, m, path


async def _booted(px4: Px4Sitl, motive: GroundTruthMotive, timeout_s: float = 90.0) -> None:
    """PX4 booted: heartbeats on its API link and SIH's ground truth at the stand-in."""
    from tiltx_mission.vehicle import Vehicle

    async def go() -> None:
        v = await Vehicle.connect(px4.api_url, timeout_s=timeout_s, system_id=px4.ports.system_id)
        try:
            while motive.truth_received < 50 or v.estimator.flags() is None:
                await asyncio.sleep(0.2)
        finally:
            await v.close()

    await px4.wait(go, timeout_s, "booted with SIH's ground truth at the stand-in")


@pytest.mark.parametrize("mission", [WALL, SLICE], ids=["wall_inspection", "slice_cycle_flight"])
def test_shipped_mission_flies_on_mocap(px4_build: Path, tmp_path: Path, mission: Path) -> None:
    with mocap_px4(px4_build, tmp_path) as (px4, motive, cfg):
        run = start_mission(mission, px4, tmp_path, "--mocap-config", str(cfg))
        code = run.wait_exit(1200.0 / px4.speed)
        assert code == 0, run.output()
        kinds = run.kinds()
        assert "positioning_ok" in kinds and "vision_tracking" in kinds, kinds
        assert "vision_tracking_lost" not in kinds
        figures = hold_figures(run.log)
        assert figures is not None
        print(f"{mission.name} on PX4 SITL ({px4.build}) with mocap: {figures.format()}")
        vision = [s.vision for s in run.vehicle_states() if s.vision is not None and s.vision.state == "tracking"]
        if vision:
            lat = sorted(v.latency_ms_p50 for v in vision if v.latency_ms_p50 is not None)
            print(
                f"bridge: {min(v.rate_hz for v in vision):.0f}-{max(v.rate_hz for v in vision):.0f} Hz, "
                f"latency p50 median {lat[len(lat) // 2]:.1f} ms; stand-in truth samples {motive.truth_received}"
            )
        assert figures.max_m <= 0.15, figures.format()


def test_tracking_loss_during_the_insertion(px4_build: Path, tmp_path: Path) -> None:
    with mocap_px4(px4_build, tmp_path) as (px4, motive, cfg):
        run = start_mission(WALL, px4, tmp_path, "--mocap-config", str(cfg))
        try:
            run.wait_event("step_started", 600.0 / px4.speed, kind="insert")
            time.sleep(1.0 / px4.speed)  # wall clock on purpose: occluded a second (PX4 time) into the insert
            t_occluded = time.monotonic()
            motive.occlude()
            run.wait_event("failsafe_retract_done", 60.0 / px4.speed)
            # PX4's own reaction comes EKF2_NOAID_TOUT (5 s) after the loss: a blind descent. With no
            # height source left (EV was the only one: baro and range finder off) it reaches the
            # ground but never detects the landing (run on main: armed on the ground for 300 s), so
            # the tracking comes back once PX4 has reacted, and PX4 lands, detects it and disarms.
            time.sleep(max(0.0, t_occluded + 10.0 / px4.speed - time.monotonic()))
            motive.occlude(False)
            code = run.wait_exit(300.0 / px4.speed)
        finally:
            run.stop()
        assert code == EXIT_FAILSAFE, run.output()
        events = run.events()
        decisions = run.decisions()
        assert decisions[0].rule == "positioning_lost", decisions
        assert decisions[0].actions[0].value == "retract_arm"
        retracted = next(e for e in events if e.kind == "failsafe_retract_done")
        after = [e for e in events if e.t_s > decisions[0].t_s]
        commands = [e for e in after if e.kind == "vehicle_command"]
        assert all(c.t_s >= retracted.t_s for c in commands), commands
        assert "pilot_takeover" not in [d.rule for d in decisions]
        # PX4's own reaction, for docs/sitl.md
        print(
            f"tracking lost for 10 s, {time.monotonic() - t_occluded:.1f} s before the run ended; after the decision:"
        )
        for e in after:
            if e.kind in ("mode_changed", "mode_changed_by_vehicle", "mode_changed_externally", "vehicle_command",
                          "failsafe_retract_done", "position_lost", "status_text", "landed", "disarmed"):  # fmt: skip
                print(f"  t={e.t_s - decisions[0].t_s:+6.2f} s {e.kind}: {e.message}")
        print("decisions:", [(d.rule, [a.value for a in d.actions]) for d in decisions])
