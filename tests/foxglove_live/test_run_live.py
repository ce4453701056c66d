"""`run --foxglove`: a Foxglove-protocol client subscribes to every live channel of a simulator
run and checks that each message decodes to its advertised schema (protobuf: the SDK's
descriptor, parsed exactly; JSON: validated against the advertised JSON schema), that the frame
tree puts the tip where the kinematics put it for the measured configuration sent with it, and
that the scene holds the vehicle, the arm and the mission's target; the run's log passes audit."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "supervisor"))

from foxglove_helpers import decode, message_class
from supervisor_helpers import audit_log

from tiltx_mission.flightlog import foxglove as fx
from tiltx_mission.flightlog import read_typed
from tiltx_mission.foxglove_live.client import FoxgloveClient, LiveMessage
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.mission.plan import load_mission

ROOT = Path(__file__).resolve().parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"


def compose(transforms: list[dict], frm: str, to: str) -> np.ndarray:
    parent = {t["child_frame_id"]: t for t in transforms}
    out = np.eye(4)
    f = to
    while f != frm:
        t = parent[f]
        q, p = t["rotation"], t["translation"]
        m = np.eye(4)
        m[:3, :3] = fx.rotation_from_quaternion(np.array([[q["w"], q["x"], q["y"], q["z"]]]))[0]
        m[:3, 3] = [p["x"], p["y"], p["z"]]
        out = m @ out
        f = t["parent_frame_id"]
    return out


async def watch(url: str) -> list[LiveMessage]:
    got: list[LiveMessage] = []
    async with FoxgloveClient(url) as c:
        await c.subscribe()
        try:
            async for m in c.messages():
                got.append(m)
        except Exception:  # the run ended: the server closed the connection
            pass
    return got


@pytest.mark.slow
@pytest.mark.serial  # a whole mission at --time-scale 4 with a live client: a loaded machine can trip its tracking
def test_a_live_client_gets_every_channel_decodable_with_the_tip_where_the_kinematics_put_it(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    cmd = [sys.executable, "-m", "tiltx_mission", "run", str(WALL), "--auto-confirm", "--no-link"]
    cmd += ["--time-scale", "4", "--foxglove", "127.0.0.1:0", "--log", str(log)]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    try:
        assert proc.stdout is not None
        url = None
        for line in proc.stdout:
            m = re.match(r"Foxglove live: (ws://\S+)", line)
            if m:
                url = m.group(1)
                break
        assert url, proc.stderr.read() if proc.stderr else ""
        messages = asyncio.run(watch(url))
        proc.stdout.read()
        assert proc.wait(timeout=240) == 0
    finally:
        proc.kill()
        proc.wait()
    topics = {m.topic for m in messages}
    assert topics == {
        "/foxglove/frames",
        "/foxglove/scene",
        "/foxglove/log",
        "/vehicle/state",
        "/manipulator/state",
        "/servo/states",
        "/mission/progress",
        "/mission/events",
    }  # no safety decision in a clean run
    # every message decodes to its advertised schema
    validators = {}
    for m in messages:
        ch = m.channel
        if ch["encoding"] == "protobuf":
            descriptor = base64.b64decode(ch["schema"])
            assert descriptor == fx.schema_bytes(m.topic) and ch["schemaName"] == fx.SCHEMAS[m.topic]
            msg = message_class(ch["schemaName"], descriptor)()
            msg.ParseFromString(m.data)
            assert msg.ByteSize() == len(m.data)
        else:
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            v = validators.get(m.topic)
            if v is None:
                schema = json.loads(ch["schema"])
                v = validators[m.topic] = jsonschema.validators.validator_for(schema)(schema)
            v.validate(json.loads(m.data))
    # each state record's frames and scene arrive with its states (one scene per state sent)
    frames = [m for m in messages if m.topic == "/foxglove/frames"]
    states = {m.t_ns: json.loads(m.data) for m in messages if m.topic == "/manipulator/state"}
    vehicles = {m.t_ns: json.loads(m.data) for m in messages if m.topic == "/vehicle/state"}
    assert len(frames) > 200 and abs(len(frames) - len(states)) <= 2
    model = ArmModel(load_mission(WALL).profile)
    checked = 0
    for f in frames:
        ms, vs = states.get(f.t_ns), vehicles.get(f.t_ns)
        assert ms is not None and vs is not None
        tfs = decode(fx.SCHEMAS[f.topic], fx.schema_bytes(f.topic), f.data)["transforms"]
        np.testing.assert_allclose(compose(tfs, "ned", "U")[:3, 3], vs["position_ned_m"], atol=1e-9)
        if ms["measured"] is None:
            continue
        e = compose(tfs, "U", "E")
        c = ms["measured"]
        np.testing.assert_allclose(
            e, model.fk(c["tilt_rad"], c["extension_m"], c["kappa_per_m"], c["phi_rad"]), atol=1e-9
        )
        np.testing.assert_allclose(e[:3, 3], ms["tip_position_u_m"], atol=1e-6)
        checked += 1
    assert checked > 200
    # the scene: the first one a client gets carries every entity; the target is the mission's
    scenes = [
        decode(fx.SCHEMAS[m.topic], fx.schema_bytes(m.topic), m.data) for m in messages if m.topic == "/foxglove/scene"
    ]
    ids = [sorted(e["id"] for e in s["entities"]) for s in scenes]
    assert {"arm", "arm_commanded", "vehicle"} <= set(ids[0])
    target = next(e for s in scenes for e in s["entities"] if e["id"] == "target")
    p = target["spheres"][0]["pose"]["position"]
    conduit = load_mission(WALL).mission.targets["conduit"]
    np.testing.assert_allclose([p["x"], p["y"], p["z"]], conduit.point_ned_m, atol=1e-9)
    # the Log panel's records mirror the events the client got
    logs = [
        decode("foxglove.Log", fx.schema_bytes("/foxglove/log"), m.data) for m in messages if m.topic == "/foxglove/log"
    ]
    events = [json.loads(m.data) for m in messages if m.topic == "/mission/events"]
    assert [lg["message"] for lg in logs] == [e["message"] for e in events] and len(events) > 10
    # the flight log: the client's visit, and nothing the audit objects to
    audit_log(log)
    kinds = [r.msg.kind for r in read_typed(log, ["/mission/events"])]
    assert "foxglove_client_connected" in kinds
