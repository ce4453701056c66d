"""The arm in 3-D for Foxglove (tiltx_mission/flightlog/foxglove.py): every record of the
`/foxglove/*` channels of a real simulator run decoded with the protobuf schema foxglove-sdk
publishes (the descriptor the log carries, parsed by the `protobuf` package, nothing left over),
the frame tree against the arm model's forward kinematics and the vehicle's state, the closed
forms against the model's matrices, the writer's rate bound and failure handling, and a log of
the earlier JSON channels still read by every command."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "supervisor"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from foxglove_helpers import decode, foxglove_records, message_class
from supervisor_helpers import RunResult

from tiltx_mission.flightlog import FlightLogWriter, read_log, read_typed
from tiltx_mission.flightlog import foxglove as fx
from tiltx_mission.flightlog.writer import FOXGLOVE_MIN_INTERVAL_S
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.profile import default_profile

ROOT = Path(__file__).resolve().parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"


def exact_parse(topic: str, data: bytes) -> None:
    """``data`` parses as the topic's message with no byte left over or unknown."""
    msg = message_class(fx.SCHEMAS[topic], fx.schema_bytes(topic))()
    msg.ParseFromString(data)
    assert msg.ByteSize() == len(data), f"{topic}: {len(data) - msg.ByteSize()} bytes not in the schema"


def matrix(xyz: dict, q: dict) -> np.ndarray:
    w, x, y, z = q["w"], q["x"], q["y"], q["z"]
    t = np.eye(4)
    t[:3, :3] = fx.rotation_from_quaternion(np.array([[w, x, y, z]]))[0]
    t[:3, 3] = [xyz["x"], xyz["y"], xyz["z"]]
    return t


def compose(transforms: list[dict], frm: str, to: str) -> np.ndarray:
    """T_frm←to through the tree of one FrameTransforms message."""
    parent = {t["child_frame_id"]: t for t in transforms}
    out = np.eye(4)
    f = to
    while f != frm:
        t = parent[f]
        out = matrix(t["translation"], t["rotation"]) @ out
        f = t["parent_frame_id"]
    return out


@pytest.fixture
def sim_log(wall_inspection_run: RunResult) -> Path:
    """The session's one wall_inspection run on the simulators (tests/conftest.py): read only."""
    assert wall_inspection_run.log.exists(), wall_inspection_run.stderr
    return wall_inspection_run.log


@pytest.mark.slow
def test_every_foxglove_record_of_a_run_decodes_with_the_sdks_schemas(sim_log: Path) -> None:
    stream = read_log(sim_log)
    records = list(stream)
    assert stream.bad_records == 0  # the protobuf channels are not "unreadable" to our reader
    assert all(r.data == {} for r in records if r.topic in fx.SCHEMAS)
    fox = list(foxglove_records(sim_log))
    assert [r.topic for r in fox] == [r.topic for r in records if r.topic in fx.SCHEMAS]
    states = sum(1 for r in records if r.topic == "/vehicle/state")
    frames = [r for r in fox if r.topic == fx.FRAMES_TOPIC]
    scenes = [r for r in fox if r.topic == fx.SCENE_TOPIC]
    assert len(frames) == len(scenes) > 0 and states > len(frames)
    # at most one scene per FOXGLOVE_MIN_INTERVAL_S of wall time (states come at 40 Hz here, at --time-scale 4) ...
    gaps = np.diff([r.log_time_ns for r in frames]) / 1e9
    assert gaps.min() >= FOXGLOVE_MIN_INTERVAL_S - 1e-3
    # ... and about one per interval: the first state record after each interval gets one
    span = (frames[-1].log_time_ns - frames[0].log_time_ns) / 1e9
    assert len(frames) > 0.5 * span / FOXGLOVE_MIN_INTERVAL_S
    # every event and decision after the scene started is mirrored to the Log panel's channel
    logs = [r for r in fox if r.topic == fx.LOG_TOPIC]
    first = next(i for i, r in enumerate(records) if r.topic == fx.FRAMES_TOPIC)
    mirrored = [r for r in records[first:] if r.topic in ("/mission/events", "/safety/decisions")]
    assert len(logs) == len(mirrored) > 10
    for lg, ev in zip(logs, mirrored, strict=True):
        assert lg.data["message"] == ev.data["message"] and lg.data["name"] == f"{ev.data['source']}/{ev.data['kind']}"
        assert lg.data["level"] == fx.LOG_LEVELS[ev.data["level"]] and lg.log_time_ns == ev.log_time_ns
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    chans = {c.topic: c for c in stream.channels.values()}
    ids = {chans[t].id: t for t in fx.SCHEMAS}
    with open(sim_log, "rb") as f:
        raw = [
            (ids[m.channel_id], m.data)
            for m in StreamReader(f).records
            if isinstance(m, Message) and m.channel_id in ids
        ]
    assert len(raw) == len(fox)
    for topic, data in raw:
        exact_parse(topic, data)
    # the channels carry Foxglove's schema names and the SDK's protobuf descriptors themselves
    for topic, name in fx.SCHEMAS.items():
        c = chans[topic]
        schema = stream.schemas[c.schema_id]
        assert c.message_encoding == "protobuf" and schema.encoding == "protobuf" and schema.name == name
        assert schema.data == fx.schema_bytes(topic)
    # timestamps are the records' log times
    for r in frames[:50]:
        ts = r.data["transforms"][0]["timestamp"]
        assert ts["sec"] * 10**9 + ts["nsec"] == r.log_time_ns
    # the frame tree: world → ned → U → H → B → T → E
    last = frames[-1].data["transforms"]
    assert [(t["parent_frame_id"], t["child_frame_id"]) for t in last] == [
        ("world", "ned"),
        ("ned", "U"),
        ("U", "H"),
        ("H", "B"),
        ("B", "T"),
        ("T", "E"),
    ]


@pytest.mark.slow
def test_frames_put_the_vehicle_and_the_tip_where_the_state_says(sim_log: Path) -> None:
    """Each scene record is written just before its state group: the next /vehicle/state and
    /manipulator/state are the state it was made from."""
    fox = iter(foxglove_records(sim_log))
    recs = [r._replace(data=next(fox).data) if r.topic in fx.SCHEMAS else r for r in read_log(sim_log)]
    model = ArmModel(load_mission(WALL).profile)
    checked = 0
    for i, r in enumerate(recs[:-3]):
        if r.topic != fx.FRAMES_TOPIC:
            continue
        vs = next(x for x in recs[i + 1 :] if x.topic == "/vehicle/state").data
        ms = next(x for x in recs[i + 1 :] if x.topic == "/manipulator/state").data
        tfs = r.data["transforms"]
        u = compose(tfs, "ned", "U")
        np.testing.assert_allclose(u[:3, 3], vs["position_ned_m"], atol=2e-5)
        if ms.get("measured") is not None:
            e = compose(tfs, "U", "E")
            np.testing.assert_allclose(e[:3, 3], ms["tip_position_u_m"], atol=5e-5)
            m = ms["measured"]
            want = model.fk(m["tilt_rad"], m["extension_m"], m["kappa_per_m"], m["phi_rad"])
            np.testing.assert_allclose(e, want, atol=5e-5)
            # the tip in world: the scene's NED through world (z up) is −D
            w = compose(tfs, "world", "E")
            ned = compose(tfs, "ned", "E")
            assert w[2, 3] == pytest.approx(-ned[2, 3], abs=1e-9)
        checked += 1
    assert checked > 50
    # the scene: the backbone ends at the tip, the conduit is the mission's target
    scene = [r for r in recs if r.topic == fx.SCENE_TOPIC]
    arm = next(e for r in reversed(scene) for e in r.data["entities"] if e["id"] == "arm")
    assert arm["frame_id"] == "U" and len(arm["lines"][0]["points"]) == fx.BACKBONE_POINTS
    target = next(e for r in scene for e in r.data["entities"] if e["id"] == "target")
    conduit = load_mission(WALL).mission.targets["conduit"]
    mouth = target["spheres"][0]["pose"]["position"]
    np.testing.assert_allclose([mouth["x"], mouth["y"], mouth["z"]], conduit.point_ned_m, atol=1e-9)
    assert target["frame_id"] == "ned"
    # the vehicle (and the target) about once per KEYFRAME_PERIOD_S of wall time, not in every record
    keys = [r.log_time_ns for r in scene if any(e["id"] == "vehicle" for e in r.data["entities"])]
    span_s = (scene[-1].log_time_ns - scene[0].log_time_ns) / 1e9
    assert span_s / fx.FoxgloveScene.KEYFRAME_PERIOD_S - 2 <= len(keys) < len(scene) / 2
    assert np.diff(keys).max() / 1e9 < fx.FoxgloveScene.KEYFRAME_PERIOD_S + 2 * FOXGLOVE_MIN_INTERVAL_S + 0.5


@pytest.mark.parametrize("seed", range(3))
def test_closed_form_links_are_the_models_factors(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = ArmModel(default_profile())
    n = 50
    cfg = np.column_stack(
        [
            rng.uniform(0, math.pi / 2, n),
            rng.uniform(0, 0.1, n),
            rng.uniform(-8, 8, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )
    cfg[:5, 2] = 0.0  # straight sections
    xyz, q = fx.arm_links(model, cfg)
    factors = fx.arm_factors(model, cfg)
    for j, key in enumerate(("UH", "HB", "BT", "TE")):
        rot = fx.rotation_from_quaternion(q[j])
        np.testing.assert_allclose(rot, factors[key][:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(xyz[j], factors[key][:, :3, 3], atol=1e-12)
    # and the chain is the model's forward kinematics; the backbone ends at the tip
    chain = np.eye(4)
    for j in range(4):
        t = np.tile(np.eye(4), (n, 1, 1))
        t[:, :3, :3] = fx.rotation_from_quaternion(q[j])
        t[:, :3, 3] = xyz[j]
        chain = chain @ t
    np.testing.assert_allclose(chain, model.fk(*cfg.T), atol=1e-12)
    bb = model.backbone_points_u(*cfg.T, n=fx.BACKBONE_POINTS)
    np.testing.assert_allclose(bb[:, -1], model.tip_position_u(*cfg.T), atol=1e-12)


def test_vehicle_quaternion_is_the_matrix_form() -> None:
    rng = np.random.default_rng(4)
    n = 20
    q = rng.normal(size=(n, 4))
    q[:5] = math.nan  # no attitude: the yaw alone
    yaw = rng.uniform(-math.pi, math.pi, n)
    pos = rng.normal(size=(n, 3))
    t = fx.vehicle_poses_ned(pos, q, yaw)
    np.testing.assert_allclose(
        fx.rotation_from_quaternion(fx.quaternion_u_in_ned(pos, q, yaw)), t[:, :3, :3], atol=1e-12
    )
    # {U}'s z is up: in NED it points to −D for a level vehicle
    np.testing.assert_allclose(t[:5, :3, 2], np.tile([0.0, 0.0, -1.0], (5, 1)), atol=1e-12)


def test_writer_bounds_the_rate_and_survives_a_bad_state(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from tiltx_mission.flightlog.bench import sample
    from tiltx_mission.messages import VehicleState

    prof = default_profile()
    vs = VehicleState(t_s=1.0, position_ned_m=(1.0, 2.0, -3.0), yaw_rad=0.5)
    ms = sample()
    w = FlightLogWriter(tmp_path / "a.mcap")
    for _ in range(5):
        w.write_foxglove(vs, ms, prof)  # back to back: one scene, the rest within the interval
    w.foxglove_min_interval_s = 0.0
    w.write_foxglove(vs, ms, prof, {"target_ned_m": [2.0, 2.0, -3.0], "direction_ned": [1.0, 0.0, 0.0]})
    w.write_foxglove(vs, "not a state", prof)  # a bug upstream: logged, the scene stops, the log goes on
    w.write_foxglove(vs, ms, prof)
    w.write("/vehicle/state", vs)
    w.close(outcome="completed", exit_code=0)
    assert "Foxglove scene could not be made" in caplog.text
    recs = list(read_log(tmp_path / "a.mcap"))
    assert [r.topic for r in recs] == [
        fx.FRAMES_TOPIC,
        fx.SCENE_TOPIC,
        fx.FRAMES_TOPIC,
        fx.SCENE_TOPIC,
        "/vehicle/state",
    ]
    assert [r.topic for r in read_typed(tmp_path / "a.mcap")] == ["/vehicle/state"]  # our readers skip them
    scenes = [r.data for r in foxglove_records(tmp_path / "a.mcap") if r.topic == fx.SCENE_TOPIC]
    assert [sorted(e["id"] for e in sc["entities"]) for sc in scenes] == [
        ["arm", "arm_commanded", "vehicle"],
        ["arm", "arm_commanded", "target", "vehicle"],
    ]


def _fields(model: type, path: list[str]) -> bool:
    """Whether ``path`` (field names, list indices dropped) leads through ``model``'s fields."""
    import typing

    from pydantic import BaseModel

    tp: typing.Any = model
    for name in path:
        while True:  # Optional[...], list[...], tuple[...]: to the model inside
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                break
            if not args:
                return False
            tp = args[0]
        if name not in tp.model_fields:
            return False
        tp = tp.model_fields[name].annotation
    return True


@pytest.mark.slow
def test_the_layout_names_topics_and_fields_the_log_has(sim_log: Path) -> None:
    import re

    from tiltx_mission.messages import TOPICS

    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    assert {p.split("!")[0] for p in panels} == {"3D", "Plot", "RosOut"}
    topics = {r.topic for r in read_log(sim_log)}
    three_d = panels["3D!tiltx"]
    assert set(three_d["topics"]) <= topics and three_d["followTf"] in fx.ARM_FRAMES
    assert three_d["layers"]["grid"]["frameId"] == fx.WORLD
    assert panels["RosOut!events"]["topicToRender"] == fx.LOG_TOPIC in topics
    paths = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert len(paths) >= 10
    for value in paths:
        topic, _, rest = value.partition(".")
        assert topic in topics and topic in TOPICS, value
        fields = [re.sub(r"\[.*?\]|\{.*?\}", "", part) for part in rest.split(".")]
        assert _fields(TOPICS[topic], fields), value
    # every panel in the configuration is placed in the layout tree, and only those
    placed = re.findall(r'"((?:3D|Plot|RosOut)![a-z]+)"', json.dumps(layout["layout"]))
    assert sorted(placed) == sorted(panels)


OLD_LOG = Path(__file__).parent / "data" / "wall_inspection_json_foxglove_v0.mcap"
"""A wall_inspection run (--time-scale 20) written by commit 4cf4c8a, before the protobuf
channels: its /foxglove/* channels are JSON with Foxglove's JSON schemas."""


@pytest.mark.slow
def test_a_log_of_the_json_channels_is_still_read_by_every_command(tmp_path: Path) -> None:
    import subprocess

    fox = list(foxglove_records(OLD_LOG))
    assert {(r.topic, r.message_encoding, r.schema_encoding) for r in fox} == {
        (t, "json", "jsonschema") for t in fx.SCHEMAS
    }
    assert fox[0].data["transforms"][0]["parent_frame_id"] == fx.WORLD
    stream = read_log(OLD_LOG)
    assert sum(1 for r in stream if r.topic == fx.FRAMES_TOPIC) == 19 and stream.bad_records == 0
    exe = [sys.executable, "-m", "tiltx_mission"]
    for args, want in (
        (["log", "info", str(OLD_LOG)], "/foxglove/frames             19"),
        (["log", "audit", str(OLD_LOG)], ""),
        (["log", "report", str(OLD_LOG), "--out", str(tmp_path / "report")], ""),
        (["log", "export", str(OLD_LOG), "--csv", str(tmp_path / "csv")], ""),
    ):
        done = subprocess.run([*exe, *args], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, (args, done.stdout, done.stderr)
        assert want in done.stdout, (args, done.stdout)
    assert (tmp_path / "report" / "report.html").exists()
    assert (tmp_path / "csv" / "vehicle_state.csv").exists()


@pytest.mark.parametrize("seed", range(3))
def test_the_one_record_encoding_is_the_batched_one(seed: int) -> None:
    """FoxgloveScene.encode (scalar math for one record) against FoxgloveScene.messages (numpy,
    batched, itself tested against the model's matrices): the same frames and scene, to 1e-12."""
    from tiltx_mission.flightlog.bench import sample
    from tiltx_mission.messages import ArmConfig, VehicleState

    rng = np.random.default_rng(seed)
    prof = default_profile()
    base = sample()
    clock = [0.0]
    one, batch = fx.FoxgloveScene(prof, lambda: clock[0]), fx.FoxgloveScene(prof, lambda: clock[0])
    wall = {"target_ned_m": [2.0, 0.5, -2.0], "direction_ned": [1.0, 0.2, 0.0]}
    for i in range(40):
        q = rng.normal(size=4)
        vs = VehicleState(
            t_s=float(i),
            position_ned_m=None if i % 7 == 3 else tuple(rng.normal(size=3)),
            attitude_q=None if i % 3 == 0 else tuple(q),
            yaw_rad=None if i % 5 == 0 else float(rng.uniform(-3, 3)),
        )
        cfg = ArmConfig(
            tilt_rad=float(rng.uniform(0, 1.6)),
            extension_m=float(rng.uniform(0, 0.1)),
            kappa_per_m=0.0 if i % 4 == 0 else float(rng.uniform(-8, 8)),
            phi_rad=float(rng.uniform(-3, 3)),
        )
        ms = base.model_copy(update={"measured": None if i % 6 == 5 else cfg, "commanded": cfg})
        clock[0] += 0.35
        w = wall if i > 10 else None
        frames_1, scene_1 = one.encode(vs, ms, 10**18 + i, w)
        f, s = batch.messages([vs], [ms], [10**18 + i], [w])
        assert one.last_keyframe == batch.last_keyframe
        d1 = decode("foxglove.FrameTransforms", fx.schema_bytes(fx.FRAMES_TOPIC), frames_1)
        d2 = decode("foxglove.FrameTransforms", fx.schema_bytes(fx.FRAMES_TOPIC), f[0].encode())
        assert [(t["parent_frame_id"], t["child_frame_id"]) for t in d1["transforms"]] == [
            (t["parent_frame_id"], t["child_frame_id"]) for t in d2["transforms"]
        ]
        for a, b in zip(d1["transforms"], d2["transforms"], strict=True):
            for part in ("translation", "rotation"):
                np.testing.assert_allclose(list(a[part].values()), list(b[part].values()), atol=1e-12)
        assert scene_1 == s[0].encode()
