"""Synthetic bench logs with errors known by construction (helper for tests/analysis and tests/mocap).

Every hold has four measurements at t_start + 1, 2, 3, 4 s (its window is [t_start, t_start + 5]).
Propellers-off holds: position offsets +v, −v, +w, −w from the model with |v| = A, |w| = B, and
rotations about ±axis by θ1, θ1, θ2, θ2 — so the propellers-off mean of each point is the model
exactly, the position errors are A, A, B, B (mean (A+B)/2, population σ |A−B|/2) and the
orientation errors θ1, θ1, θ2, θ2. Propellers-on holds: offsets of C, D, C, D from the model (= the
baseline mean) in random directions and rotations of φ1, φ2, φ1, φ2. Between holds, the tip sits
far off (1 m error) to catch any measurement taken outside a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.messages import ArmConfig, BenchSample, ManipulatorState

A, B = 0.002, 0.004  # m
C, D = 0.001, 0.005  # m
TH1, TH2 = math.radians(1.0), math.radians(3.0)
PH1, PH2 = math.radians(0.5), math.radians(2.5)
HOLD_S = 5.0
MOVE_S = 1.0


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


@dataclass
class Synth:
    samples: list[BenchSample] = field(default_factory=list)
    states: list[ManipulatorState] = field(default_factory=list)
    track_t: list[float] = field(default_factory=list)
    track_p: list[np.ndarray] = field(default_factory=list)
    track_q: list[np.ndarray] = field(default_factory=list)


def model_pose(slice_: int, k: int, tilt_deg: float, ext_mm: float) -> tuple[np.ndarray, np.ndarray]:
    phi = math.radians(30.0 * k)
    r = 0.02 * slice_
    p = np.array([r * math.cos(phi) + 0.1 * math.sin(math.radians(tilt_deg)), r * math.sin(phi), -0.2 - ext_mm * 1e-3])
    q = qt.canonical(qt.from_axis_angle([math.cos(phi), math.sin(phi), 0.3], 0.1 * slice_ + 0.01))
    return p, q


CASES_EXP1 = [(0.0, 75.0), (90.0, 0.0)]
CASES_DOWNWASH = [("free", 0.0, 75.0), ("wall", 90.0, 0.0)]
POINTS_PER_SLICE = 3


def build(seed: int = 1, repeats: int = 2, slices: tuple[int, ...] = (1, 2), flip_signs: bool = True) -> Synth:
    rng = np.random.default_rng(seed)
    s = Synth()
    t = 0.0
    pid_of = {}
    n = 0
    for sl in slices:
        for k in range(POINTS_PER_SLICE):
            n += 1
            pid_of[(sl, k)] = f"P{n}"

    def hold(exp: str, cond: str, tilt: float, ext: float, thr: float, sl: int, k: int, rep: int) -> None:
        nonlocal t
        mp, mq = model_pose(sl, k, tilt, ext)
        # moving to the point: far away (must never be used)
        for dt in (0.25, 0.5, 0.75):
            s.track_t.append(t + dt)
            s.track_p.append(mp + np.array([1.0, 0.0, 0.0]))
            s.track_q.append(qt.multiply(mq, qt.from_axis_angle([0, 0, 1], 1.0)))
        t += MOVE_S
        t0 = t
        if cond == "propellers_off":
            v, w = A * unit(rng), B * unit(rng)
            offs = [v, -v, w, -w]
            ax1, ax2 = unit(rng), unit(rng)
            rots = [(ax1, TH1), (-ax1, TH1), (ax2, TH2), (-ax2, TH2)]
        else:
            offs = [C * unit(rng), D * unit(rng), C * unit(rng), D * unit(rng)]
            rots = [(unit(rng), PH1), (unit(rng), PH2), (unit(rng), PH1), (unit(rng), PH2)]
        for i in range(4):
            q = qt.multiply(mq, qt.from_axis_angle(rots[i][0], rots[i][1]))
            if flip_signs and i % 2 == 1:
                q = -q
            s.track_t.append(t0 + 1.0 + i)
            s.track_p.append(mp + offs[i])
            s.track_q.append(q)
        t = t0 + HOLD_S
        s.samples.append(
            BenchSample(
                t_start_s=t0,
                t_end_s=t,
                experiment=exp,
                condition=cond,
                slice=sl,
                point_id=pid_of[(sl, k)],
                repeat=rep,
                tilt_deg=tilt,
                extension_mm=ext,
                throttle=thr,
                commanded=ArmConfig(tilt_rad=math.radians(tilt), extension_m=ext * 1e-3, kappa_per_m=1.0, phi_rad=0.0),
                model_tip_position_u_m=tuple(float(x) for x in mp),  # type: ignore[arg-type]
                model_tip_q_u=tuple(float(x) for x in mq),  # type: ignore[arg-type]
            )
        )

    for rep in range(1, repeats + 1):
        for tilt, ext in CASES_EXP1:
            for sl in slices:
                for k in range(POINTS_PER_SLICE):
                    hold("exp1", "propellers_off", tilt, ext, 0.0, sl, k, rep)
    for cond, tilt, ext in CASES_DOWNWASH:
        for rep in range(1, repeats + 1):
            for k in range(POINTS_PER_SLICE):
                hold("exp2" if cond == "free" else "exp3", cond, tilt, ext, 1.0, slices[0], k, rep)
    for tt, p, q in zip(s.track_t, s.track_p, s.track_q, strict=True):
        s.states.append(
            ManipulatorState(
                t_s=tt,
                tip_position_u_m=(float(p[0]), float(p[1]), float(p[2])),
                tip_q_u=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            )
        )
    return s


def write_log(path, synth: Synth, *, states: bool = True, mocap=None) -> None:  # type: ignore[no-untyped-def]
    """An MCAP flight log written with the ``mcap`` Writer directly (json / jsonschema, one
    channel per topic), independent of the project's writers."""
    import json

    from mcap.writer import Writer

    from tiltx_mission.messages import TOPICS

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        chans: dict[str, int] = {}

        def put(topic: str, msg, t_s: float) -> None:  # type: ignore[no-untyped-def]
            if topic not in chans:
                sid = w.register_schema(topic, "jsonschema", json.dumps(TOPICS[topic].model_json_schema()).encode())
                chans[topic] = w.register_channel(topic, "json", sid)
            ns = round(t_s * 1e9)
            w.add_message(chans[topic], log_time=ns, data=msg.model_dump_json().encode(), publish_time=ns)

        items = []
        if states:
            items += [("/manipulator/state", m, m.t_s) for m in synth.states]
        items += [("/bench/samples", m, m.t_end_s) for m in synth.samples]
        if mocap:
            items += [("/mocap/poses", m, m.t_s) for m in mocap]
        for topic, m, ts in sorted(items, key=lambda x: x[2]):
            put(topic, m, ts)
        w.finish()
