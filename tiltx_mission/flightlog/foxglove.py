"""The arm in 3-D for Foxglove: the flight log's state records as Foxglove's well-known schemas.

Three channels in Foxglove's own schemas, built with foxglove-sdk's typed messages
(:mod:`foxglove.messages`) and protobuf-encoded by it, with the schema it publishes (the
``FileDescriptorSet`` of each message, :func:`schema_bytes`), so that Foxglove's 3D and Log
panels recognise them. Logs of earlier versions carry the same messages JSON-encoded with
Foxglove's JSON schemas; they open in Foxglove as before and our readers skip both
(docs/flightlog.md, "The arm in 3-D"). Why protobuf and the SDK's types: docs/foxglove_live.md.

* ``/foxglove/frames`` — ``foxglove.FrameTransforms``: the frame tree
  ``world → ned → U → H → B → T → E``. ``world`` is x north, y west, z up (Foxglove draws its
  grid in the xy plane of the display frame, so a z-up root keeps the ground level); ``ned`` is
  PX4's local NED relative to home (a rotation of 180° about x of ``world``); ``U`` is the
  vehicle frame {U} (x forward, y left, z up) at the vehicle's position and attitude (PX4's
  FRD attitude, ``VehicleState.attitude_q``, times ``FRD_FROM_U``; the yaw alone when there
  is no attitude); ``H``, ``B``, ``T``, ``E`` are the paper's hinge, telescope base, telescope
  tip and section tip, each in its parent, from the *measured* configuration (the factors
  T_UH, T_HB, T_BT, T_TE of :func:`tiltx_mission.kinematics.forward.chain_transforms`).
* ``/foxglove/scene`` — ``foxglove.SceneUpdate``: the measured backbone (the telescope from the
  hinge, then the constant-curvature arc to the tip; cyan) and the commanded one (magenta) in
  ``U``, a schematic vehicle (body and the four propeller discs of the profile's airframe) in
  ``U``, and, once the approach step has planned it, the mission's target in ``ned``: the
  conduit (red: its mouth and its axis, 5 cm) and the wall through it (translucent grey).
* ``/foxglove/log`` — ``foxglove.Log``: every mission event and safety decision once the scene
  has started, for Foxglove's Log panel (the event log of ``docs/foxglove_layout.json``);
  ``name`` is ``source/kind`` (``safety/RULE`` for decisions).

Everything is computed by pure, batched numpy functions over arrays of states
(:func:`vehicle_poses_ned`, :func:`arm_factors`, :func:`arm_links`), then assembled into the
SDK's messages (:func:`frame_transforms`, :func:`scene_updates`); :class:`FoxgloveScene` keeps
the profile's arm model and encodes one state record (measured and commanded configurations in
one batch of two); :meth:`tiltx_mission.flightlog.writer.FlightLogWriter.write_foxglove` writes
it with the state group, and the live server (:mod:`tiltx_mission.foxglove_live`) sends the same
bytes. Times: each message's ``timestamp`` is the record's MCAP log time (Unix).

Cost: ``python -m tiltx_mission.flightlog.foxglove`` (docs/flightlog.md, "Foxglove").
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from foxglove import messages as fm
from numpy.typing import NDArray

from tiltx_mission.kinematics.forward import bend_terms, chain_transforms
from tiltx_mission.kinematics.frames import FRD_FROM_U, quaternion_from_matrix
from tiltx_mission.messages import ManipulatorState, VehicleState
from tiltx_mission.profile import HardwareProfile

F64 = NDArray[np.float64]
log = logging.getLogger(__name__)

FRAMES_TOPIC = "/foxglove/frames"
SCENE_TOPIC = "/foxglove/scene"
WORLD = "world"
NED = "ned"
ARM_FRAMES = ("U", "H", "B", "T", "E")
LOG_TOPIC = "/foxglove/log"
SCHEMAS = {FRAMES_TOPIC: "foxglove.FrameTransforms", SCENE_TOPIC: "foxglove.SceneUpdate", LOG_TOPIC: "foxglove.Log"}
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "critical": 5}
"""Our event levels → ``foxglove.LogLevel`` (DEBUG 1 … FATAL 5)."""
BACKBONE_POINTS = 16
CONDUIT_AXIS_M = 0.05
WALL_SIZE_M = (1.5, 1.5, 0.02)

WORLD_FROM_NED = np.diag([1.0, -1.0, -1.0])
"""NED → world (x north, y west, z up): 180° about x."""

MEASURED = {"r": 0.0, "g": 0.8, "b": 0.9, "a": 1.0}
COMMANDED = {"r": 0.9, "g": 0.0, "b": 0.9, "a": 0.6}
BODY = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.5}
PROPELLER = {"r": 0.3, "g": 0.3, "b": 0.3, "a": 0.25}
CONDUIT = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
WALL = {"r": 0.7, "g": 0.7, "b": 0.7, "a": 0.3}


MESSAGE_ENCODING = "protobuf"
SCHEMA_ENCODING = "protobuf"
_SCHEMA_TYPES: dict[str, Any] = {FRAMES_TOPIC: fm.FrameTransforms, SCENE_TOPIC: fm.SceneUpdate, LOG_TOPIC: fm.Log}


@cache
def schema_bytes(topic: str) -> bytes:
    """The schema of ``topic`` as foxglove-sdk publishes it: the serialised protobuf
    ``FileDescriptorSet`` of ``foxglove.FrameTransforms`` / ``SceneUpdate`` / ``Log``."""
    schema = _SCHEMA_TYPES[topic].get_schema()
    assert schema.name == SCHEMAS[topic] and schema.encoding == SCHEMA_ENCODING
    return bytes(schema.data)


# ---------------------------------------------------------------- batched geometry


def rotation_from_quaternion(q: F64) -> F64:
    """(..., 4) (w, x, y, z) → (..., 3, 3), normalised."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = (q[..., i] for i in range(4))
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def vehicle_poses_ned(position_ned: F64, attitude_q: F64, yaw_rad: F64) -> F64:
    """T_NED←U, (n, 4, 4): {U} at the vehicle's position; its rotation is PX4's attitude (FRD in
    NED, (w, x, y, z)) where it is finite, else the heading ``yaw_rad`` (level), then FRD_FROM_U."""
    n = len(position_ned)
    r_frd = np.empty((n, 3, 3))
    have_q = np.all(np.isfinite(attitude_q), axis=1)
    if np.any(have_q):
        r_frd[have_q] = rotation_from_quaternion(attitude_q[have_q])
    yaw = np.where(np.isfinite(yaw_rad), yaw_rad, 0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    r_yaw = np.zeros((n, 3, 3))
    r_yaw[:, 0, 0], r_yaw[:, 0, 1], r_yaw[:, 1, 0], r_yaw[:, 1, 1], r_yaw[:, 2, 2] = c, -s, s, c, 1.0
    r_frd[~have_q] = r_yaw[~have_q]
    t = np.zeros((n, 4, 4))
    t[:, :3, :3] = r_frd @ FRD_FROM_U
    t[:, :3, 3] = np.where(np.isfinite(position_ned), position_ned, 0.0)
    t[:, 3, 3] = 1.0
    return t


def quaternion_u_in_ned(position_ned: F64, attitude_q: F64, yaw_rad: F64) -> F64:
    """The rotation of :func:`vehicle_poses_ned` as quaternions (n, 4) (w, x, y, z), without
    matrices: q_FRD ⊗ q(FRD_FROM_U), FRD_FROM_U being 180° about x, i.e. (w, x, y, z) ⊗ (0, 1, 0, 0)
    = (−x, w, z, −y); from the yaw alone (0, 0, 0, 1)-style where there is no attitude."""
    n = len(position_ned)
    q = np.array(attitude_q, dtype=float, copy=True).reshape(n, 4)
    have = np.all(np.isfinite(q), axis=1)
    q[have] /= np.linalg.norm(q[have], axis=1, keepdims=True)
    half = 0.5 * np.where(np.isfinite(yaw_rad), yaw_rad, 0.0)
    q[~have] = np.column_stack([np.cos(half), 0 * half, 0 * half, np.sin(half)])[~have]
    w, x, y, z = q.T
    return np.column_stack([-x, w, z, -y])


def arm_factors(model: Any, config: F64) -> dict[str, F64]:
    """T_UH, T_HB, T_BT, T_TE, each (n, 4, 4), of configurations (n, 4) (tilt, extension, κ, φ):
    the model's own factors (:func:`~tiltx_mission.kinematics.forward.chain_transforms`)."""
    a, b, k, p = (np.ascontiguousarray(config[:, i]) for i in range(4))
    return chain_transforms(a, b, k, p, s=model.s, length=model.length, offset=model.hinge_offset)


def _qmul(a: F64, b: F64) -> F64:
    """Hamilton products of quaternions (n, 4) (w, x, y, z)."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.column_stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def arm_links(model: Any, config: F64) -> tuple[F64, F64]:
    """The poses of the links U→H, H→B, B→T, T→E of configurations (n, 4) in closed form:
    translations (4, n, 3) and quaternions (4, n, 4) (w, x, y, z). The same transforms as
    :func:`arm_factors` (tested against them): T_UH = T(H_x, H_y, −H_z); T_HB = R_y(−α);
    T_BT = T(0, 0, −(s + β)); T_TE has R = R_z(φ) R_y(−κℓ) R_x(π) and
    t = ((1 − cos κℓ)/κ cos φ, (1 − cos κℓ)/κ sin φ, −sin(κℓ)/κ) (eq TelToEE_homogeneous), with
    the model's κ → 0-safe terms (:func:`~tiltx_mission.kinematics.forward.bend_terms`)."""
    n = len(config)
    a, b, k, p = config.T
    _, _, u, w = bend_terms(k, model.length)
    t = np.zeros((4, n, 3))
    h = model.hinge_offset
    t[0] = (h[0], h[1], -h[2])
    t[2, :, 2] = -(model.s + b)
    t[3, :, 0] = u * np.cos(p)
    t[3, :, 1] = u * np.sin(p)
    t[3, :, 2] = -w
    q = np.zeros((4, n, 4))
    q[0, :, 0] = q[2, :, 0] = 1.0
    q[1, :, 0], q[1, :, 2] = np.cos(-a / 2), np.sin(-a / 2)
    # q_z(φ) ⊗ q_y(−κℓ) ⊗ (0, 1, 0, 0) multiplied out: (S s, C c, S c, −C s)
    cz, sz = np.cos(p / 2), np.sin(p / 2)
    cy, sy = np.cos(-k * model.length / 2), np.sin(-k * model.length / 2)
    q[3, :, 0] = sz * sy
    q[3, :, 1] = cz * cy
    q[3, :, 2] = sz * cy
    q[3, :, 3] = -cz * sy
    return t, q


def links_one(model: Any, tilt: float, ext: float, kappa: float, phi: float) -> list[tuple[list[float], list[float]]]:
    """:func:`arm_links` of one configuration with ``math`` instead of numpy (a state record's
    scene: numpy's per-call cost on arrays of one dominated it): the four links U→H, H→B, B→T,
    T→E as (translation, Foxglove quaternion (x, y, z, w)); tested equal to :func:`arm_links`."""
    h = kappa * model.length / 2
    sh, ch = math.sin(h), math.cos(h)
    sinc = sh / h if h != 0 else 1.0
    u, w = model.length * sh * sinc, model.length * sinc * ch
    off = model.hinge_offset
    cz, sz = math.cos(phi / 2), math.sin(phi / 2)
    cy, sy = math.cos(-h), math.sin(-h)
    return [
        ([off[0], off[1], -off[2]], [0.0, 0.0, 0.0, 1.0]),
        ([0.0, 0.0, 0.0], [0.0, math.sin(-tilt / 2), 0.0, math.cos(-tilt / 2)]),
        ([0.0, 0.0, -(model.s + ext)], [0.0, 0.0, 0.0, 1.0]),
        ([u * math.cos(phi), u * math.sin(phi), -w], [cz * cy, sz * cy, -cz * sy, sz * sy]),
    ]


def vehicle_quaternion_one(attitude_q: Sequence[float] | None, yaw_rad: float | None) -> list[float]:
    """:func:`quaternion_u_in_ned` of one state with ``math``, as a Foxglove quaternion (x, y, z, w)."""
    if attitude_q is not None and all(math.isfinite(v) for v in attitude_q):
        n = math.sqrt(sum(v * v for v in attitude_q))
        w, x, y, z = (v / n for v in attitude_q)
    else:
        half = 0.5 * (yaw_rad if yaw_rad is not None and math.isfinite(yaw_rad) else 0.0)
        w, x, y, z = math.cos(half), 0.0, 0.0, math.sin(half)
    return [w, z, -y, -x]  # (w', x', y', z') = (−x, w, z, −y), in (x, y, z, w) order


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def _v3(x: float, y: float, z: float) -> fm.Vector3:
    return fm.Vector3(x=x, y=y, z=z)


def _q(x: float, y: float, z: float, w: float) -> fm.Quaternion:
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _colour(c: Mapping[str, float]) -> fm.Color:
    return fm.Color(r=c["r"], g=c["g"], b=c["b"], a=c["a"])


def _pose(xyz: Sequence[float] = (0.0, 0.0, 0.0), q: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=_v3(*xyz), orientation=_q(*q))


def frame_transforms(
    t_ns: Sequence[int],
    vehicle_xyz: F64 | None,
    vehicle_q: F64 | None,
    link_xyz: F64 | None,
    link_q: F64 | None,
) -> list[fm.FrameTransforms]:
    """One ``foxglove.FrameTransforms`` per time: world → ned always; ned → U where the vehicle
    has a position (``vehicle_xyz`` (n, 3) in NED, ``vehicle_q`` (n, 4) (w, x, y, z) of
    :func:`quaternion_u_in_ned`); U → H → B → T → E where the links are finite (``link_xyz``
    (4, n, 3) and ``link_q`` (4, n, 4) of :func:`arm_links`; NaN where there is no measured
    configuration)."""
    links: list[tuple[str, str, list[list[float]], list[list[float]], list[bool]]] = []
    if vehicle_xyz is not None and vehicle_q is not None:
        ok = np.all(np.isfinite(vehicle_xyz), axis=1) & np.all(np.isfinite(vehicle_q), axis=1)
        links.append((NED, "U", vehicle_xyz.tolist(), vehicle_q[:, [1, 2, 3, 0]].tolist(), ok.tolist()))
    if link_xyz is not None and link_q is not None:
        ok = np.all(np.isfinite(link_xyz), axis=(0, 2)) & np.all(np.isfinite(link_q), axis=(0, 2))
        okl = ok.tolist()
        xyz = link_xyz.tolist()
        q = link_q[..., [1, 2, 3, 0]].tolist()
        for j, (parent, child) in enumerate(itertools.pairwise(ARM_FRAMES)):
            links.append((parent, child, xyz[j], q[j], okl))
    out = []
    for i, ns in enumerate(t_ns):
        stamp = _stamp(ns)
        tfs = [_tf(stamp, WORLD, NED, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]  # 180° about x
        tfs += [_tf(stamp, pa, ch, xyz_[i], q_[i]) for pa, ch, xyz_, q_, ok_ in links if ok_[i]]
        out.append(fm.FrameTransforms(transforms=tfs))
    return out


def _tf(stamp: fm.Timestamp, parent: str, child: str, xyz: Sequence[float], q: Sequence[float]) -> fm.FrameTransform:
    return fm.FrameTransform(
        timestamp=stamp, parent_frame_id=parent, child_frame_id=child, translation=_v3(*xyz), rotation=_q(*q)
    )


_FOREVER = fm.Duration(0, 0)


def _entity(stamp: fm.Timestamp, frame: str, id_: str, **primitives: Any) -> fm.SceneEntity:
    return fm.SceneEntity(timestamp=stamp, frame_id=frame, id=id_, lifetime=_FOREVER, frame_locked=True, **primitives)


def _line(points: Sequence[Sequence[float]], colour: fm.Color, thickness: float) -> fm.LinePrimitive:
    return fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip,
        pose=_pose(),
        thickness=thickness,
        points=[fm.Point3(x=p[0], y=p[1], z=p[2]) for p in points],
        color=colour,
    )


def _z_to(direction: F64) -> list[float]:
    """Foxglove quaternion (x, y, z, w) of a rotation that takes +z to ``direction``."""
    z = direction / np.linalg.norm(direction)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = quaternion_from_matrix(np.column_stack([x, y, z])[None])[0]
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def vehicle_entity(stamp: fm.Timestamp, profile: HardwareProfile) -> fm.SceneEntity:
    """The vehicle, schematic: a body box and the four propeller discs (X frame) of the airframe."""
    return _entity(stamp, "U", "vehicle", **_vehicle_primitives(profile))


_VEHICLE_CACHE: dict[int, tuple[HardwareProfile, dict[str, list[Any]]]] = {}


def _vehicle_primitives(profile: HardwareProfile) -> dict[str, list[Any]]:
    hit = _VEHICLE_CACHE.get(id(profile))
    if hit is not None and hit[0] is profile:
        return hit[1]
    af = profile.airframe
    r = af.wheelbase_radius_mm / 1000.0
    d = 2 * af.propeller_radius_mm / 1000.0
    arm = math.radians(af.motor_arm_angle_deg)
    props = [
        fm.CylinderPrimitive(
            pose=_pose((sx * r * math.cos(arm), sy * r * math.sin(arm), 0.05)),
            size=_v3(d, d, 0.005),
            bottom_scale=1.0,
            top_scale=1.0,
            color=_colour(PROPELLER),
        )
        for sx in (1, -1)
        for sy in (1, -1)
    ]
    body = fm.CubePrimitive(pose=_pose(), size=_v3(0.2, 0.2, 0.08), color=_colour(BODY))
    prims: dict[str, list[Any]] = {"cubes": [body], "cylinders": props}
    _VEHICLE_CACHE[id(profile)] = (profile, prims)
    return prims


def target_entity(stamp: fm.Timestamp, wall: Mapping[str, Any]) -> fm.SceneEntity | None:
    """The mission's target in ``ned``: the conduit (mouth and axis) and the wall through it; None
    when ``wall`` (``MissionProgress.wall``) has no target."""
    try:
        key = (tuple(float(x) for x in wall["target_ned_m"]), tuple(float(x) for x in wall["direction_ned"]))
    except (KeyError, TypeError, ValueError):
        return None
    prims = _target_primitives(key)
    return None if prims is None else _entity(stamp, NED, "target", **prims)


@cache
def _target_primitives(key: tuple[tuple[float, ...], tuple[float, ...]]) -> dict[str, list[Any]] | None:
    p = np.asarray(key[0], dtype=float)
    d = np.asarray(key[1], dtype=float)
    if p.shape != (3,) or d.shape != (3,):
        return None
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(d))) or np.linalg.norm(d) == 0:
        return None
    d = d / np.linalg.norm(d)
    q = _z_to(d)
    plate = p + d * (WALL_SIZE_M[2] / 2)
    conduit = _colour(CONDUIT)
    return dict(
        spheres=[fm.SpherePrimitive(pose=_pose(p.tolist()), size=_v3(0.02, 0.02, 0.02), color=conduit)],
        lines=[_line([p.tolist(), (p + CONDUIT_AXIS_M * d).tolist()], conduit, 0.01)],
        cubes=[fm.CubePrimitive(pose=_pose(plate.tolist(), q), size=_v3(*WALL_SIZE_M), color=_colour(WALL))],
    )


_ARM_STYLES = (("arm", MEASURED, 0.012), ("arm_commanded", COMMANDED, 0.006))


def scene_updates(
    t_ns: Sequence[int],
    measured_backbone: F64 | None,
    commanded_backbone: F64 | None,
    profile: HardwareProfile,
    walls: Sequence[Mapping[str, Any] | None] | None = None,
    keyframes: Sequence[bool] | None = None,
) -> list[fm.SceneUpdate]:
    """One ``foxglove.SceneUpdate`` per time: the backbones (n, k, 3) in ``U`` (rows of NaN: not
    drawn) and, in the *keyframes* (all of them when ``keyframes`` is None), the vehicle and the
    target of ``walls[i]`` when there is one. An entity stays in Foxglove's scene until one of
    the same id replaces it (lifetime 0), so the ones that do not move need not be in every
    update: :class:`FoxgloveScene` sends them once a second and when the target changes."""
    out = []
    meas = measured_backbone.tolist() if measured_backbone is not None else None
    cmd = commanded_backbone.tolist() if commanded_backbone is not None else None
    for i, ns in enumerate(t_ns):
        stamp = _stamp(ns)
        key = keyframes is None or keyframes[i]
        entities = [vehicle_entity(stamp, profile)] if key else []
        for pts, (name, colour, thick) in zip((meas, cmd), _ARM_STYLES, strict=True):
            if pts is not None and all(math.isfinite(v) for v in pts[i][0]):
                entities.append(_entity(stamp, "U", name, lines=[_line(pts[i], _colour(colour), thick)]))
        wall = walls[i] if walls is not None else None
        if wall and key:
            target = target_entity(stamp, wall)
            if target is not None:
                entities.append(target)
        out.append(fm.SceneUpdate(entities=entities))
    return out


_LOG_LEVEL_ENUM = (
    fm.LogLevel.Unknown,
    fm.LogLevel.Debug,
    fm.LogLevel.Info,
    fm.LogLevel.Warning,
    fm.LogLevel.Error,
    fm.LogLevel.Fatal,
)


def log_message(t_ns: int, level: str, name: str, message: str) -> fm.Log:
    """A ``foxglove.Log`` of one of our events or safety decisions."""
    return fm.Log(timestamp=_stamp(t_ns), level=_LOG_LEVEL_ENUM[LOG_LEVELS.get(level, 0)], message=message, name=name)


def log_record(topic: str, data: Mapping[str, Any], t_ns: int) -> bytes | None:
    """The ``/foxglove/log`` record (protobuf) mirroring a record of ``/mission/events`` or
    ``/safety/decisions`` (model dumps), or None for other topics."""
    if topic == "/mission/events":
        msg = log_message(
            t_ns,
            str(data.get("level", "info")),
            f"{data.get('source')}/{data.get('kind')}",
            str(data.get("message", "")),
        )
    elif topic == "/safety/decisions":
        acts = ", ".join(str(a) for a in data.get("actions") or []) or "no action"
        msg = log_message(t_ns, "critical", f"safety/{data.get('rule')}", f"{data.get('reason')} -> {acts}")
    else:
        return None
    return msg.encode()


# ---------------------------------------------------------------- one state record


def _cfg(c: Any) -> list[float]:
    if c is None:
        return [math.nan] * 4
    return [c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad]


class FoxgloveScene:
    """Encodes state records for the two Foxglove channels, with the profile's arm model."""

    KEYFRAME_PERIOD_S = 1.0
    """Wall seconds between two records that carry the vehicle and the target (and whenever the
    target changes)."""

    def __init__(self, profile: HardwareProfile, clock: Callable[[], float] = time.monotonic) -> None:
        from tiltx_mission.kinematics import ArmModel

        self.profile = profile
        self.model = ArmModel(profile)
        self._clock = clock
        self._last_key = -math.inf
        self._last_wall: Any = None
        self.last_keyframe = False
        """Whether the last record :meth:`messages` made carries the vehicle and the target."""

    def messages(
        self,
        vehicles: Sequence[VehicleState],
        arms: Sequence[ManipulatorState],
        t_ns: Sequence[int],
        walls: Sequence[Mapping[str, Any] | None] | None = None,
    ) -> tuple[list[fm.FrameTransforms], list[fm.SceneUpdate]]:
        """FrameTransforms and SceneUpdate messages of n records (batched over them)."""
        n = len(t_ns)
        pos = np.array([v.position_ned_m or (math.nan,) * 3 for v in vehicles], dtype=float).reshape(n, 3)
        att = np.array([v.attitude_q or (math.nan,) * 4 for v in vehicles], dtype=float).reshape(n, 4)
        yaw = np.array([math.nan if v.yaw_rad is None else v.yaw_rad for v in vehicles], dtype=float)
        q_u = quaternion_u_in_ned(pos, att, yaw)
        cfg = np.array([_cfg(m.measured) for m in arms] + [_cfg(m.commanded) for m in arms], dtype=float)
        ok = np.all(np.isfinite(cfg), axis=1)
        link_xyz, link_q = arm_links(self.model, cfg[:n])  # NaN rows stay NaN: no arm frames then
        safe = np.where(ok[:, None], cfg, 0.0)
        bb = self.model.backbone_points_u(safe[:, 0], safe[:, 1], safe[:, 2], safe[:, 3], n=BACKBONE_POINTS)
        bb[~ok] = math.nan
        frames = frame_transforms(t_ns, pos, q_u, link_xyz, link_q)
        keys = []
        now = self._clock()
        for i in range(n):
            wall = walls[i] if walls is not None else None
            key = now - self._last_key >= self.KEYFRAME_PERIOD_S - 1e-3 or wall != self._last_wall
            if key:
                self._last_key = now
            keys.append(key)
            self._last_wall = wall
        self.last_keyframe = bool(keys[-1]) if keys else False
        scene = scene_updates(t_ns, bb[:n], bb[n:], self.profile, walls, keys)
        return frames, scene

    def force_keyframe(self) -> None:
        """The next record carries the vehicle and the target."""
        self._last_key = -math.inf

    def encode(
        self, vehicle: VehicleState, arm: ManipulatorState, t_ns: int, wall: Mapping[str, Any] | None = None
    ) -> tuple[bytes, bytes]:
        """The two records of one state (protobuf bytes): frames, scene — what :meth:`messages`
        makes of one record, with the scalar forms (:func:`links_one`, :func:`vehicle_quaternion_one`)
        where numpy's per-call cost on one record dominated."""
        stamp = _stamp(t_ns)
        tfs = [_tf(stamp, WORLD, NED, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]
        pos = vehicle.position_ned_m
        if pos is not None and all(math.isfinite(v) for v in pos):
            q = vehicle_quaternion_one(vehicle.attitude_q, vehicle.yaw_rad)
            tfs.append(_tf(stamp, NED, "U", pos, q))
        cfgs = [_cfg(arm.measured), _cfg(arm.commanded)]
        ok = [all(math.isfinite(v) for v in c) for c in cfgs]
        if ok[0]:
            for (parent, child), (xyz, q) in zip(
                itertools.pairwise(ARM_FRAMES), links_one(self.model, *cfgs[0]), strict=True
            ):
                tfs.append(_tf(stamp, parent, child, xyz, q))
        safe = np.array([c if good else [0.0] * 4 for c, good in zip(cfgs, ok, strict=True)])
        bb = self.model.backbone_points_u(safe[:, 0], safe[:, 1], safe[:, 2], safe[:, 3], n=BACKBONE_POINTS)
        bb[[not good for good in ok]] = math.nan
        now = self._clock()
        key = now - self._last_key >= self.KEYFRAME_PERIOD_S - 1e-3 or wall != self._last_wall
        if key:
            self._last_key = now
        self._last_wall = wall
        self.last_keyframe = key
        scene = scene_updates([t_ns], bb[:1], bb[1:], self.profile, [wall], [key])[0]
        return fm.FrameTransforms(transforms=tfs).encode(), scene.encode()


@dataclass(frozen=True)
class EncodedScene:
    """One state's two records, made at ``t_ns`` (Unix ns): for the flight log and the live server."""

    t_ns: int
    frames: bytes
    scene: bytes
    keyframe: bool
    """The scene carries the vehicle and the target (a live client that joins gets it first)."""


class SceneEncoder:
    """:class:`FoxgloveScene` for one consumer or several sharing each encoding (the flight log
    and the live server): never raises for a bad state; a failure is logged once and the scene is
    left out from then on (:attr:`failed`), whatever else goes on."""

    def __init__(self, profile: HardwareProfile, clock: Callable[[], float] = time.monotonic) -> None:
        self.profile = profile
        self._clock = clock
        self._scene: FoxgloveScene | None = None
        self.failed = False

    def encode(
        self,
        vehicle: Any,
        manipulator: Any,
        wall: Mapping[str, Any] | None = None,
        profile: Any = None,
        *,
        keyframe: bool = False,
    ) -> EncodedScene | None:
        """The scene of a state now (its time: when it was handed over, before encoding), or None;
        ``keyframe``: with the vehicle and the target whatever the period."""
        if self.failed:
            return None
        now_ns = time.time_ns()
        try:
            if profile is not None and profile is not self.profile:
                self.profile, self._scene = profile, None
            if self._scene is None:
                self._scene = FoxgloveScene(self.profile, self._clock)
            if keyframe:
                self._scene.force_keyframe()
            frames, scene = self._scene.encode(vehicle, manipulator, now_ns, wall)
        except Exception:
            self.failed = True
            log.exception("the Foxglove scene could not be made; the flight log goes on without it")
            return None
        return EncodedScene(now_ns, frames, scene, self._scene.last_keyframe)


def bench(n: int = 2000) -> dict[str, float]:
    """CPU µs per state record (this thread's CPU time, not wall time: the machine may be shared):
    the state group as the supervisor writes it (vehicle, manipulator, servos), and the same
    with the Foxglove records, in the same run (the group alone twice, before and after; the
    smaller counts)."""
    import tempfile

    from tiltx_mission.flightlog.bench import sample
    from tiltx_mission.flightlog.writer import FlightLogWriter
    from tiltx_mission.messages import ServoStates
    from tiltx_mission.profile import default_profile

    prof = default_profile()
    ms = sample()
    vs = VehicleState(
        t_s=1.0, connected=True, position_ned_m=(3.5, 0.1, -2.0), attitude_q=(0.99, 0.01, 0.02, 0.1), yaw_rad=0.2
    )
    servos = ServoStates(t_s=1.0, servos=ms.servos)
    wall = {"target_ned_m": [4.0, 0.0, -2.0], "direction_ned": [1.0, 0.0, 0.0], "hover_ned_m": [3.6, 0.0, -2.04]}
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        for label, fox in (("state group", False), ("state group + foxglove", True), ("state group", False)):
            w = FlightLogWriter(Path(d) / f"{label}-{fox}.mcap")
            w.foxglove_min_interval_s = 0.0  # one scene per state record, as at --time-scale 1
            t0 = time.thread_time()  # CPU time of this thread: the machine may be shared
            for _ in range(n):
                if fox:
                    w.write_foxglove(vs, ms, prof, wall)
                w.write("/vehicle/state", vs, flush=False)
                w.write("/manipulator/state", ms, flush=False)
                w.write("/servo/states", servos)
            out[label] = min(out.get(label, math.inf), (time.thread_time() - t0) / n * 1e6)
            w.close()
    out["foxglove"] = out["state group + foxglove"] - out["state group"]
    return out


if __name__ == "__main__":
    r = bench()
    for k, v in r.items():
        print(f"{k:<24} {v:8.1f} µs of CPU per state record")
    print(f"at the 10 Hz state rate the Foxglove records cost {r['foxglove'] * 10 / 1e4:.3f} % of a core")
