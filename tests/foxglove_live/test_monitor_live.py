"""`monitor --foxglove` on the ground station: the live channels made from the link's messages
(TeeSource → LiveFeed), over real sockets: the supervisor's link, the ground station's link
client and Foxglove server, a Foxglove-protocol client; and the CLI's argument checks."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dashboard"))

from dash_helpers import full_state, log_items
from foxglove_helpers import decode

from tiltx_mission.cli import main
from tiltx_mission.dashboard.sources import TeeSource
from tiltx_mission.flightlog import foxglove as fx
from tiltx_mission.foxglove_live import FoxgloveLiveServer, LiveFeed
from tiltx_mission.foxglove_live.client import FoxgloveClient
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.link import LinkClient, LinkServer
from tiltx_mission.messages import StateMsg
from tiltx_mission.profile import default_profile


async def test_the_ground_station_makes_the_scene_from_the_link() -> None:
    profile = default_profile()
    state = full_state(10.0)
    assert state.manipulator is not None and state.manipulator.measured is not None
    async with LinkServer() as link, FoxgloveLiveServer("127.0.0.1", 0) as fox:
        feed = LiveFeed(fox, profile)
        source = TeeSource(LinkClient(link.url), feed.link_item)

        async def pump() -> None:
            async for _ in source:
                pass

        pumping = asyncio.create_task(pump())
        try:
            async with FoxgloveClient(fox.url) as c:
                await c.subscribe()
                async with asyncio.timeout(10):
                    while not fox.wants(feed.ids["/foxglove/scene"]):
                        await asyncio.sleep(0.01)
                got: dict[str, list] = {}
                async with asyncio.timeout(20):
                    while not {"/foxglove/frames", "/mission/events", "/safety/decisions"} <= set(got):
                        link.publish(state)
                        for item in log_items():
                            link.publish(item)
                        await asyncio.sleep(0.06)
                        while True:
                            try:
                                m = await asyncio.wait_for(anext(aiter(c.messages())), 0.05)
                            except TimeoutError:
                                break
                            got.setdefault(m.topic, []).append(m)
        finally:
            pumping.cancel()
            await source.close()
    frames = decode("foxglove.FrameTransforms", fx.schema_bytes(fx.FRAMES_TOPIC), got["/foxglove/frames"][-1].data)
    parent = {t["child_frame_id"]: t for t in frames["transforms"]}
    chain, f = np.eye(4), "E"
    while f != "U":
        t = parent[f]
        m = np.eye(4)
        q, p = t["rotation"], t["translation"]
        m[:3, :3] = fx.rotation_from_quaternion(np.array([[q["w"], q["x"], q["y"], q["z"]]]))[0]
        m[:3, 3] = [p["x"], p["y"], p["z"]]
        chain, f = m @ chain, t["parent_frame_id"]
    c = state.manipulator.measured
    np.testing.assert_allclose(
        chain, ArmModel(profile).fk(c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad), atol=1e-9
    )
    scene = decode("foxglove.SceneUpdate", fx.schema_bytes(fx.SCENE_TOPIC), got["/foxglove/scene"][0].data)
    assert {"arm", "vehicle"} <= {e["id"] for e in scene["entities"]}  # the first scene a client gets is full
    assert json.loads(got["/safety/decisions"][0].data)["rule"] == "servo_overheat"
    vs = json.loads(got["/vehicle/state"][-1].data)
    assert state.vehicle is not None and vs["position_ned_m"] == list(state.vehicle.position_ned_m or ())
    assert isinstance(state, StateMsg)


def test_monitor_options_are_checked(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["monitor", "--foxglove", "nope"]) == 2
    assert "--foxglove 'nope': expected [HOST:]PORT" in capsys.readouterr().err
    assert main(["monitor", "--web", "0.0.0.0:8080"]) == 2
    assert "without a token" in capsys.readouterr().err
    assert main(["monitor", "--foxglove", "0.0.0.0:8766"]) == 2
    assert "without a token" in capsys.readouterr().err
    assert main(["monitor", "--observer-token-file", "x"]) == 2
    assert "is for --web and --foxglove" in capsys.readouterr().err
    assert main(["run", "missions/wall_inspection.yaml", "--foxglove", "0.0.0.0:1"]) == 2
    assert "without a token" in capsys.readouterr().err
