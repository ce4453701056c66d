"""Whose link PX4 watches (issue 15, item 8), on PX4 SITL.

Our MAVSDK presents itself as the companion computer it is (system 1, component 195, heartbeats
of type MAV_TYPE_ONBOARD_CONTROLLER), not as a ground station. PX4 (Commander.cpp, data link
checks) then counts only QGC's heartbeats (MAV_TYPE_GCS) for its data-link-loss failsafe
(``NAV_DLL_ACT`` after ``COM_DL_LOSS_T``), and ours as the onboard controller's, whose loss after
``COM_OBC_LOSS_T`` it only reports ("Connection to mission computer lost"). So:

* our link lost while QGC's lives: PX4 keeps holding (Hold is our strategy for exactly that);
* QGC's link lost while ours lives: PX4's data-link-loss failsafe (here RTL), which our Vehicle
  reports as PX4's own failsafe mode change, not as a pilot's takeover.

(PX4 counts the onboard controller only from its own system: our system id 1 is PX4's on a
real vehicle and on SITL instance 0.)
"""

from __future__ import annotations

import asyncio
import sys
import time
from pathlib import Path

import pytest
from px4sitl import SitlRig

sys.path.insert(0, str(Path(__file__).parents[1] / "vehicle"))
from vehicle_testlib import EventLog, take_off

from tiltx_mission.messages import FlightMode

pytestmark = pytest.mark.sitl


def told_lost(texts: list[str]) -> bool:
    return any("mission computer lost" in t.lower() for t in list(texts))


async def test_px4_watches_qgcs_link_not_ours(sitl_rig: SitlRig) -> None:
    v, faults, px4 = sitl_rig.vehicle, sitl_rig.faults, sitl_rig.px4
    qgc = faults.gcs  # a heartbeating ground station on PX4's GCS port, as QGC
    assert qgc.param_set("NAV_DLL_ACT", 2) == 2  # data link lost: return
    assert qgc.param_set("COM_DL_LOSS_T", 5) == 5
    obc_loss_s = qgc.param_value("COM_OBC_LOSS_T")
    log = EventLog(v)
    await take_off(v, 3.0)
    await v.hold()
    speed = px4.speed

    # 1. our link lost for longer than both timeouts, QGC's alive: PX4 keeps holding
    # PX4 reports the loss COM_OBC_LOSS_T after the last telemetry_status (1 Hz) that still
    # counted our heartbeat (for HEARTBEAT_TIMEOUT_US, 2.5 s, after it; Commander.cpp), so up to
    # COM_OBC_LOSS_T + 3.5 s of PX4 time after the cut: the cut lasts until QGC has the text (or
    # 6 s more), and at least 4 s past both timeouts
    t_cut = time.monotonic()
    faults.relay.cut()
    await asyncio.sleep((max(5.0, obc_loss_s) + 4.0) / speed)
    deadline = t_cut + (obc_loss_s + 3.5 + 6.0) / speed
    while px4.ports.system_id == 1 and not told_lost(qgc.status_texts) and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
    modes = qgc.modes_since(t_cut)
    texts = list(qgc.status_texts)
    faults.relay.restore()
    assert modes in ([], [FlightMode.hold]), modes
    if px4.ports.system_id == 1:  # PX4 counts our heartbeats as its onboard controller's
        assert told_lost(texts), texts
    await v.wait_for(lambda s: s.connected and s.flight_mode == FlightMode.hold, 20.0, "our link back")

    # 2. QGC's link lost (its heartbeats stop), ours alive: PX4's data-link-loss failsafe
    n = len(log.events)
    t_qgc = time.monotonic()
    qgc.heartbeat = False
    ev = await log.wait("mode_changed_by_vehicle", after=n, timeout_s=(5.0 + 15.0) / speed)
    assert ev.data["reason"] == "failsafe" and ev.data["to"] in ("RETURN_TO_LAUNCH", "LAND"), ev.data
    assert time.monotonic() - t_qgc >= 4.0 / speed  # not before COM_DL_LOSS_T
    assert "mode_changed_externally" not in [e.kind for e in log.events], [e.message for e in log.events]
    await v.wait_for(lambda s: not s.armed, 120.0 / speed, "PX4's return landed and disarmed")
