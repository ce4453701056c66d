"""The physical arm model against an independent rod simulator (#29): PyElastica (PyPI
``pyelastica``, GazzolaLab; ``pip install -e '.[crosscheck]'``), a Cosserat rod written by no one
here, set up as the shipped profile's section with its nominal geometry (L 200 mm, d 7 mm, three
frictionless tendons at 0/120/240°, EI 2000 N mm², the section's 40 g and the tip's 15 g,
gravity as in {U} at each tilt).

    nice .venv/bin/python benchmarks/bench_rod_crosscheck.py [--quick]

At tilts 0°, 30° and 90° (extension 0): 12 bending planes × 4 tension levels (a 0.2 N pretension
in every cable plus 0.5-2 N spread over the cables by cos(φ − θ_i) > 0): 48 cases per tilt.
PyElastica is run to rest (dynamic relaxation: explicit position Verlet with damping) for the
cases' base tensions; its cable lengths and tensions are mapped onto the motor angles that hold
them in the physical model (``PhysicalArm.motors_for``), and the model is solved for those angles.

Prints, per tilt:
- the tip difference physical model − PyElastica (mean, max) for the shipped model (no twist),
  and for the model with its optional twist (``Mechanics(poisson=0.33)``, PyElastica's ν);
- the held-out tip error after calibrating the physical model on PyElastica's tips
  (``calibration.fit``, every parameter free, within the profile's tolerances; trained on the
  even bending planes, tested on the odd ones) beside constant curvature's on the same holds;
- PyElastica's own error: a pure bending case against the exact arc at 40 and 80 elements
  (discretisation), and its rest (largest node speed, tip motion over the last 0.05 s).

Goals: ≤ 1 mm model difference at tilt 0°; held-out ≤ 1/5 of constant curvature at every tilt.
Skipped, with its reason, when PyElastica is not installed. Run time on the shared 2-core
machine: printed at the end.

PyElastica set-up (its modelling choices, and what they cost; docs/analysis.md has the figures):
- 40 elements; the rod starts half an element below the base (s = −dx/2) so that its clamp (the
  first element's node and director, ``OneEndFixedBC``'s choice) bends from s = 0 as the
  model's does (a clamp at the first node alone leaves the first half element straight: 2.5 mm
  at the tip of the arc below);
- a 1 mm rod radius (E = EI / I): PyElastica's rod stretches and shears; at EA = 8 kN the
  tendons' compression shortens it by < 0.1 mm;
- the tendons through eyelets at the element centres (discs every 5 mm), each eyelet pulled
  towards its two neighbours by the tension, the termination at the tip node;
- the weight at the nodes as the model lumps it (none on the clamped half element, the tip mass
  at the tip node); rotational inertia ×30 and a damping force −γ m v (mass scaling: the rest
  does not depend on either, the time to reach it does).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from tiltx_mission.kinematics.physical import D_TS, PhysicalArm, chain, solve_section
from tiltx_mission.profile import HardwareProfile, default_profile

try:
    import elastica as ea
    from numba import njit
except ImportError as exc:  # the optional extra
    ea = None
    MISSING = f"{exc.name or 'pyelastica'} is not installed"
else:
    MISSING = ""

N_ELEMENTS = 40
RADIUS_M = 1e-3
NU = 0.33
J_SCALE = 30.0
TILTS_DEG = (0.0, 30.0, 90.0)
PLANES = 12
LEVELS_N = (0.5, 1.0, 1.5, 2.0)
PRETENSION_N = 0.2


def nominal_profile() -> HardwareProfile:
    """The shipped profile with the nominal geometry (no tolerances) and frictionless tendons."""
    p = default_profile()
    zero = {
        "section_length_error_mm": 0.0,
        "cable_offset_error_mm": 0.0,
        "spool_radius_error_mm": (0.0, 0.0, 0.0),
        "cable_length_error_mm": (0.0, 0.0, 0.0),
        "tilt_offset_deg": 0.0,
        "telescope_offset_mm": 0.0,
        "hinge_offset_error_mm": (0.0, 0.0, 0.0),
        "friction_coefficient": 0.0,
    }
    return p.model_copy(update={"sim_arm": p.sim_arm.model_copy(update=zero)})


def cases(arm: PhysicalArm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base tensions (C, 3), bending plane φ (C,) and level (C,) of the sweep."""
    th = np.arctan2(-arm.cables[:, 1], arm.cables[:, 0])  # θ_i: r_i = d (cos θ, −sin θ)
    out, phis, levels = [], [], []
    for k in range(PLANES):
        phi = 2 * math.pi * k / PLANES
        for lv in LEVELS_N:
            out.append(PRETENSION_N + lv * np.maximum(0.0, np.cos(phi - th)))
            phis.append(phi)
            levels.append(lv)
    return np.array(out), np.array(phis), np.array(levels)


def gravity_s(arm: PhysicalArm, tilt_rad: float) -> np.ndarray:
    """Gravity in the section's base frame {S} at a tilt (as PhysicalArm.problem)."""
    g_u = np.array(arm.mech.gravity_u)
    ca, sa = math.cos(tilt_rad), math.sin(tilt_rad)
    g_t = np.array([ca * g_u[0] + sa * g_u[2], g_u[1], -sa * g_u[0] + ca * g_u[2]])
    out: np.ndarray = g_t @ D_TS
    return out


def reduced_force_control(arm: PhysicalArm, tensions: np.ndarray, g_s: np.ndarray) -> np.ndarray:
    """The reduced model's curvatures (C, N, nc) under given base tensions (force control)."""
    from tiltx_mission.kinematics.physical import SectionProblem

    c = len(tensions)
    prob = SectionProblem(
        length=arm.length,
        links=arm.mech.links,
        cables=arm.cables,
        ei=arm.mech.ei,
        disc_masses=arm.disc_masses,
        gravity_s=np.repeat(g_s[None], c, axis=0),
        friction=0.0,
        friction_sign=np.ones((c, 3)),
        tendon_ea=arm.mech.tendon_ea,
        route=np.full(c, arm.mech.route_length + arm.s),
        tension=tensions,
        gj=None if arm.mech.poisson is None else arm.mech.ei / (1.0 + arm.mech.poisson),
    )
    u0 = np.zeros((c, arm.mech.links, arm.components))
    u, info = solve_section(prob, u0)
    if not info.converged.all():
        raise RuntimeError("the reduced model did not converge under force control")
    return u


# ---------------------------------------------------------------------------- PyElastica
if ea is not None:

    @njit(cache=True)  # type: ignore[misc]
    def _loads(pos, dirs, vel, omega, mass, jdiag, fext, text, ns, es, n, cables, tensions, weights, g, gamma):  # type: ignore[no-untyped-def]
        """Tendons, weight and damping of every rod of the block (one call per step)."""
        for r in range(len(ns)):
            a0 = ns[r]
            e0 = es[r]
            for k in range(n + 1):
                for c in range(3):
                    fext[c, a0 + k] += weights[k] * g[r, c] - gamma * mass[a0 + k] * vel[c, a0 + k]
            for j in range(n):
                for c in range(3):
                    text[c, e0 + j] -= gamma * jdiag[c, e0 + j] * omega[c, e0 + j]
            for i in range(cables.shape[0]):
                t_i = tensions[r, i]
                e = np.empty((3, n + 1))
                for j in range(n + 1):
                    jj = j if j < n else n - 1
                    for c in range(3):
                        base = 0.5 * (pos[c, a0 + j] + pos[c, a0 + j + 1]) if j < n else pos[c, a0 + n]
                        e[c, j] = base + dirs[0, c, e0 + jj] * cables[i, 0] + dirs[1, c, e0 + jj] * cables[i, 1]
                tv = np.empty((3, n))
                for j in range(n):
                    d0 = e[0, j + 1] - e[0, j]
                    d1 = e[1, j + 1] - e[1, j]
                    d2 = e[2, j + 1] - e[2, j]
                    ln = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                    tv[0, j] = d0 / ln
                    tv[1, j] = d1 / ln
                    tv[2, j] = d2 / ln
                f = np.empty(3)
                for j in range(n + 1):
                    for c in range(3):
                        if j == 0:
                            f[c] = t_i * tv[c, 0]
                        elif j < n:
                            f[c] = t_i * (tv[c, j] - tv[c, j - 1])
                        else:
                            f[c] = -t_i * tv[c, n - 1]
                    jj = j if j < n else n - 1
                    fl2 = dirs[2, 0, e0 + jj] * f[0] + dirs[2, 1, e0 + jj] * f[1] + dirs[2, 2, e0 + jj] * f[2]
                    fl1 = dirs[1, 0, e0 + jj] * f[0] + dirs[1, 1, e0 + jj] * f[1] + dirs[1, 2, e0 + jj] * f[2]
                    fl0 = dirs[0, 0, e0 + jj] * f[0] + dirs[0, 1, e0 + jj] * f[1] + dirs[0, 2, e0 + jj] * f[2]
                    r0 = cables[i, 0]
                    r1 = cables[i, 1]
                    text[0, e0 + jj] += r1 * fl2
                    text[1, e0 + jj] += -r0 * fl2
                    text[2, e0 + jj] += r0 * fl1 - r1 * fl0
                    if j < n:
                        for c in range(3):
                            fext[c, a0 + j] += 0.5 * f[c]
                            fext[c, a0 + j + 1] += 0.5 * f[c]
                    else:
                        for c in range(3):
                            fext[c, a0 + n] += f[c]

    @njit(cache=True)  # type: ignore[misc]
    def _clamp_values(pos, dirs, ns, es, start):  # type: ignore[no-untyped-def]
        for r in range(len(ns)):
            for c in range(3):
                pos[c, ns[r]] = start[c]
                for d in range(3):
                    dirs[c, d, es[r]] = 1.0 if c == d else 0.0

    @njit(cache=True)  # type: ignore[misc]
    def _clamp_rates(vel, omega, ns, es):  # type: ignore[no-untyped-def]
        for r in range(len(ns)):
            for c in range(3):
                vel[c, ns[r]] = 0.0
                omega[c, es[r]] = 0.0

    class _Block:
        """The memory block's arrays and each rod's first node and element, after finalize."""

        def __init__(self) -> None:
            self.ready = False

        def bind(self, block: object, n: int) -> None:
            b = block
            self.pos = b.position_collection  # type: ignore[attr-defined]
            self.dirs = b.director_collection  # type: ignore[attr-defined]
            self.vel = b.velocity_collection  # type: ignore[attr-defined]
            self.omega = b.omega_collection  # type: ignore[attr-defined]
            self.mass = b.mass  # type: ignore[attr-defined]
            self.jdiag = np.ascontiguousarray(np.diagonal(b.mass_second_moment_of_inertia).T)  # type: ignore[attr-defined]
            self.fext = b.external_forces  # type: ignore[attr-defined]
            self.text = b.external_torques  # type: ignore[attr-defined]
            self.ns = np.asarray(b.start_idx_in_rod_nodes, dtype=np.int64)  # type: ignore[attr-defined]
            self.es = np.asarray(b.start_idx_in_rod_elems, dtype=np.int64)  # type: ignore[attr-defined]
            self.n = n
            self.ready = True

    class _BlockLoads(ea.NoForces):  # type: ignore[misc]
        def __init__(self, block: _Block, setup: dict[str, np.ndarray]) -> None:
            super().__init__()
            self.block = block
            self.s = setup

        def apply_forces(self, system: object, time: float = 0.0) -> None:
            b = self.block
            if not b.ready:
                return
            s = self.s
            _loads(b.pos, b.dirs, b.vel, b.omega, b.mass, b.jdiag, b.fext, b.text, b.ns, b.es, b.n,
                   s["cables"], s["tensions"], s["weights"], s["g"], float(s["gamma"][0]))  # fmt: skip

        def apply_torques(self, system: object, time: float = 0.0) -> None:
            pass

    class _BlockClamp(ea.ConstraintBase):  # type: ignore[misc]
        def __init__(self, *args: object, block: _Block, start: np.ndarray, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)
            self.block = block
            self.start = start

        def constrain_values(self, system: object, time: float) -> None:
            b = self.block
            if not b.ready:  # finalize calls it once before the block is bound: the rods start clamped
                return
            _clamp_values(b.pos, b.dirs, b.ns, b.es, self.start)

        def constrain_rates(self, system: object, time: float) -> None:
            b = self.block
            if not b.ready:
                return
            _clamp_rates(b.vel, b.omega, b.ns, b.es)

    class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing):  # type: ignore[misc]
        pass


@dataclass
class RodResult:
    tip_s: np.ndarray  # (C, 3) tip in {S}
    lengths: np.ndarray  # (C, 3) the cables' lengths in the section (eyelet to tip eyelet, from s = 0)
    speed: float  # largest node speed at the end [m/s]
    drift_m: float  # largest tip motion over the last 0.05 s [m]
    sim_s: float
    steps: int
    wall_s: float


def elastica_rods(
    arm: PhysicalArm,
    tensions: np.ndarray,
    g_s: np.ndarray,
    *,
    n: int = N_ELEMENTS,
    guess_u: np.ndarray | None = None,
    t_max: float = 1.5,
    rest_m: float = 10e-6,
) -> RodResult:
    """PyElastica rods at rest, one per case (tensions (C, 3), gravity g_s (3,) or (C, 3) in {S}),
    all in one simulator. ``guess_u``: the reduced model's curvatures (C, N, nc) to start from."""
    assert ea is not None, MISSING
    length = arm.length
    dx = length / (n - 0.5)
    ei = arm.mech.ei
    area = math.pi * RADIUS_M**2
    inertia = math.pi * RADIUS_M**4 / 4.0
    e_mod = ei / inertia
    g_mod = e_mod / (2.0 * (1.0 + NU))
    m_sec, m_tip = arm.mech.section_mass, arm.mech.tip_mass + arm.mech.payload
    rho = m_sec / (area * length)
    weights = np.full(n + 1, m_sec / length * dx)
    weights[0] = 0.0
    weights[1] = m_sec / length * dx  # node 1 at s = dx/2 carries [0, dx]
    weights[-1] = m_sec / length * dx / 2.0 + m_tip
    weights *= (m_sec + m_tip) / weights.sum()
    c_count = len(tensions)
    gs = np.broadcast_to(np.asarray(g_s, dtype=float), (c_count, 3)).copy()
    sim = _Sim()
    block = _Block()
    start = np.array([0.0, 0.0, -dx / 2.0])
    rods = []
    for c in range(c_count):
        kw = {}
        if guess_u is not None:
            pos, dirs = _initial_shape(arm, guess_u[c], n, dx)
            kw = {"position": pos, "directors": dirs}
        rod = ea.CosseratRod.straight_rod(
            n, start, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), dx * n, RADIUS_M, rho,
            youngs_modulus=e_mod, shear_modulus=g_mod, **kw,
        )  # fmt: skip
        rod.mass_second_moment_of_inertia[:] *= J_SCALE
        rod.inv_mass_second_moment_of_inertia[:] /= J_SCALE
        sim.append(rod)
        rods.append(rod)
    c_wave = math.sqrt(e_mod / rho)
    dt = 0.5 * dx / c_wave
    # the slowest mode, the cantilever's first bending mode with its tip mass: critically damped
    omega1 = math.sqrt(3.0 * ei / (length**3 * (m_tip + 0.24 * m_sec)))
    setup = {
        "cables": np.ascontiguousarray(arm.cables),
        "tensions": np.ascontiguousarray(tensions, dtype=float),
        "weights": weights,
        "g": gs,
        "gamma": np.array([2.0 * omega1]),
    }
    sim.add_forcing_to(rods[0]).using(_BlockLoads, block=block, setup=setup)
    sim.constrain(rods[0]).using(_BlockClamp, block=block, start=start)
    sim.finalize()
    blocks = list(sim.final_systems())
    assert len(blocks) == 1, "expected one memory block"
    block.bind(blocks[0], n)
    stepper = ea.PositionVerlet()
    t = 0.0
    t0 = time.perf_counter()
    check = max(1, int(0.05 / dt))
    steps = 0
    prev = None
    drift = math.inf
    speed = math.inf
    while t < t_max:
        for _ in range(check):
            t = stepper.step(sim, t, dt)
        steps += check
        tips = np.array([r.position_collection[:, -1] for r in rods])
        speed = float(max(np.abs(r.velocity_collection).max() for r in rods))
        if prev is not None:
            drift = float(np.abs(tips - prev).max())
            if drift < rest_m:
                break
        prev = tips
    wall = time.perf_counter() - t0
    tip_s = np.array([r.position_collection[:, -1] for r in rods])
    lengths = np.array([_cable_lengths(r, arm.cables) for r in rods])
    return RodResult(tip_s, lengths, speed, drift, t, steps, wall)


def _initial_shape(arm: PhysicalArm, u: np.ndarray, n: int, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Node positions (3, n+1) and directors (3, 3, n) of a rod that follows the reduced model's
    curvatures u (N, nc): element 0 straight below the base, the others bent as the segment of
    the reduced model their centre lies in."""
    s_mid = (np.arange(n) + 0.5) * dx - dx / 2.0
    seg = np.clip((s_mid / arm.length * arm.mech.links).astype(int), 0, arm.mech.links - 1)
    ue = u[seg].copy()
    ue[0] = 0.0
    p, _, _, rm = chain(ue[None], dx)
    pts = p[0] + np.array([0.0, 0.0, -dx / 2.0])
    d3 = np.diff(pts, axis=0)
    d3 /= np.linalg.norm(d3, axis=1, keepdims=True)  # PyElastica wants d3 along the chord
    d1 = rm[0][:, :, 0]
    d1 = d1 - (d1 * d3).sum(axis=1, keepdims=True) * d3
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = np.cross(d3, d1)
    dirs = np.stack([d1, d2, d3], axis=1)  # (n, 3 rows d1 d2 d3, 3 lab)
    return np.ascontiguousarray(pts.T), np.ascontiguousarray(np.transpose(dirs, (1, 2, 0)))


def _cable_lengths(rod: object, cables: np.ndarray) -> np.ndarray:
    """Each cable's length from its eyelet at s = 0 (element 0's centre) to its tip eyelet."""
    pos = rod.position_collection  # type: ignore[attr-defined]
    dirs = rod.director_collection  # type: ignore[attr-defined]
    n = dirs.shape[2]
    out = np.zeros(len(cables))
    for i, (r0, r1) in enumerate(cables):
        mids = 0.5 * (pos[:, :-1] + pos[:, 1:]) + dirs[0] * r0 + dirs[1] * r1
        tip = pos[:, -1] + dirs[0, :, n - 1] * r0 + dirs[1, :, n - 1] * r1
        pts = np.concatenate([mids, tip[:, None]], axis=1)
        out[i] = np.linalg.norm(np.diff(pts, axis=1), axis=0).sum()
    return out


# ---------------------------------------------------------------------------- the checks
def arc_check(arm: PhysicalArm, n: int) -> float:
    """PyElastica (no gravity, 2 N in cable 1) against the exact arc κ = T d / EI: tip distance [m]."""
    t = 2.0
    res = elastica_rods(arm, np.array([[t, 0.0, 0.0]]), np.zeros(3), n=n, t_max=3.0, rest_m=2e-6)
    k = t * arm.d / arm.mech.ei
    lk = arm.length * k
    # cable 1 at +x of {S}: its pull bends the section towards +x
    arc = np.array([(1.0 - math.cos(lk)) / k, 0.0, math.sin(lk) / k])
    return float(np.linalg.norm(res.tip_s[0] - arc))


def calibrate(profile: HardwareProfile, data: object, train: np.ndarray, test: np.ndarray) -> dict[str, object]:
    """Fit every parameter on ``train`` (within the tolerances); if some are not identified, fit
    again with the fewest to fix fixed. Held-out tip errors of both fits on ``test`` [m]."""
    from tiltx_mission.analysis.calibration import DEFAULT_FREE, BenchData, fit

    assert isinstance(data, BenchData)
    out: dict[str, object] = {}
    t0 = time.perf_counter()
    res = fit(data.take(np.flatnonzero(train)), profile, check=False)
    out["all"] = res
    out["all_held"] = np.linalg.norm(res.model.predict(res.z, data.q[test])[0] - data.measured_u[test], axis=1)
    if res.fix:
        free = [n for n in DEFAULT_FREE if n not in res.fix]
        res2 = fit(data.take(np.flatnonzero(train)), profile, free, check=False)
        out["fixed"] = res2
        out["fixed_held"] = np.linalg.norm(res2.model.predict(res2.z, data.q[test])[0] - data.measured_u[test], axis=1)
    out["seconds"] = time.perf_counter() - t0
    return out


def _fit_line(res: object) -> str:
    from tiltx_mission.analysis.calibration import AT_BOUND, NOT_IDENTIFIED, FitResult

    assert isinstance(res, FitResult)
    bound = [n for n, s in res.status.items() if s == AT_BOUND]
    noid = [n for n, s in res.status.items() if s == NOT_IDENTIFIED]
    return (
        f"{len(res.free)} free, {res.iterations} iterations, {'converged' if res.converged else 'NOT converged'}, "
        f"rms {res.rms_m * 1e3:.3f} mm; at bound: {', '.join(bound) or 'none'}; not identified: "
        f"{', '.join(noid) or 'none'}" + (f"; fewest to fix: {', '.join(res.fix)}" if res.fix else "")
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 bending planes and 2 levels (a smoke run)")
    ap.add_argument("--arc80", action="store_true", help="the arc check at 80 elements too (+4-7 min)")
    args = ap.parse_args()
    if MISSING:
        print(f"skipped: {MISSING} (the [crosscheck] extra: pip install -e '.[crosscheck]')")
        return 0
    from tiltx_mission.analysis.calibration import BenchData
    from tiltx_mission.kinematics.model import ArmModel

    t_start = time.perf_counter()
    profile = nominal_profile()
    profile_tw = profile.model_copy(update={"sim_arm": profile.sim_arm.model_copy(update={"poisson_ratio": NU})})
    arm = PhysicalArm(profile)
    twist = PhysicalArm(profile_tw)
    model = ArmModel(profile)
    tens, phis, levels = cases(arm)
    if args.quick:
        keep = np.isin(np.round(np.degrees(phis)), [0.0, 120.0, 210.0]) & np.isin(levels, [1.0, 2.0])
        tens, phis, levels = tens[keep], phis[keep], levels[keep]
    version = getattr(ea, "__version__", "")
    print(f"PyElastica {version}: {N_ELEMENTS} elements (and {N_ELEMENTS // 2} for the extrapolation), radius "
          f"{RADIUS_M * 1e3:g} mm, nu {NU}; {len(tens)} cases per tilt", flush=True)  # fmt: skip
    t = time.perf_counter()
    sizes = (N_ELEMENTS // 2, N_ELEMENTS, 2 * N_ELEMENTS) if args.arc80 else (N_ELEMENTS // 2, N_ELEMENTS)
    errs = {n: arc_check(arm, n) for n in sizes}
    # the order of the 20/40 pair: the one the sweeps below are extrapolated with
    order = math.log2(errs[N_ELEMENTS // 2] / errs[N_ELEMENTS])
    print("PyElastica against the exact arc (2 N in cable 1, no gravity): "
          + ", ".join(f"{e * 1e3:.3f} mm at {n} elements" for n, e in errs.items())
          + f"; order {order:.2f} ({time.perf_counter() - t:.0f} s)", flush=True)  # fmt: skip
    rows = []
    for tilt in TILTS_DEG:
        a = math.radians(tilt)
        g_s = gravity_s(twist, a)
        u_guess = reduced_force_control(twist, tens, g_s)
        rod = elastica_rods(twist, tens, g_s, guess_u=u_guess)
        coarse = elastica_rods(twist, tens, g_s, guess_u=u_guess, n=N_ELEMENTS // 2)
        alpha = np.full(len(tens), a)
        beta = np.zeros(len(tens))
        rot = np.repeat(np.eye(3)[None], len(tens), axis=0)
        # Richardson: the rod's tips and cable lengths extrapolated to infinitely many elements
        w = 1.0 / (2.0**order - 1.0)
        tip_x_s = rod.tip_s + w * (rod.tip_s - coarse.tip_s)
        len_x = rod.lengths + w * (rod.lengths - coarse.lengths)
        out = {}
        for name, tip_s, lengths in (("40", rod.tip_s, rod.lengths), ("x", tip_x_s, len_x)):
            q = arm.motors_for(alpha, beta, lengths, tens)
            tip_rod_u, _ = arm.to_u(tip_s, rot, alpha, beta)
            out[name] = (q, tip_rod_u)
        q, tip_rod_u = out["40"]
        d = {}
        for name, (qq, tip) in out.items():
            d[f"ship{name}"] = np.linalg.norm(arm.solve(qq).tip_u - tip, axis=1)
            d[f"tw{name}"] = np.linalg.norm(twist.solve(qq).tip_u - tip, axis=1)
        cfg = model.motors_to_config(q)
        cc = model.fk(*cfg)[..., :3, 3]
        d_cc = np.linalg.norm(cc - tip_rod_u, axis=1)
        plane = np.round(phis / (2 * math.pi / PLANES)).astype(int)
        train = plane % 2 == 0
        test = ~train
        nc = len(q)
        data = BenchData(
            q, tip_rod_u, cc, np.ones(nc, dtype=int), [f"P{k}" for k in range(nc)],
            np.full(nc, tilt), np.zeros(nc), np.ones(nc, dtype=int),
        )  # fmt: skip
        cal = calibrate(profile, data, train, test)
        cal_tw = calibrate(profile_tw, data, train, test)
        rows.append(dict(tilt=tilt, d=d, cc=d_cc[test], cal=cal, cal_tw=cal_tw, rod=rod, coarse=coarse))
        print(f"tilt {tilt:g}: PyElastica {rod.steps} steps ({rod.sim_s:.2f} s simulated) in {rod.wall_s:.0f} s "
              f"(and {coarse.wall_s:.0f} s at {N_ELEMENTS // 2} elements), at rest: largest node speed "
              f"{rod.speed * 1e3:.3f} mm/s, tip moved {rod.drift_m * 1e6:.2f} um in the last 0.05 s; calibration "
              f"{cal['seconds'] + cal_tw['seconds']:.0f} s", flush=True)  # fmt: skip
    print()
    print(
        "Tip difference physical model - PyElastica (mean / max, mm), PyElastica at 40 elements and "
        "extrapolated to infinitely many:"
    )
    print(
        "| tilt | shipped model (no twist), 40 el. | extrapolated | with the twist (nu 0.33), 40 el. | extrapolated |"
    )
    print("| ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        d = r["d"]
        cells = " | ".join(
            f"{d[k].mean() * 1e3:.2f} / {d[k].max() * 1e3:.2f}" for k in ("ship40", "shipx", "tw40", "twx")
        )
        print(f"| {r['tilt']:g} | {cells} |")
    print()
    print(
        "Held-out tip error after calibrating on PyElastica's tips (trained on the even bending planes, "
        "tested on the odd ones), mean (max), mm:"
    )
    print(
        "| tilt | constant curvature | shipped model, all free | shipped, fewest fixed | twist model, all free "
        "| twist, fewest fixed | ratio (best shipped / CC) |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        cc = r["cc"]
        cells = []
        best = math.inf
        for cal, key in ((r["cal"], "all_held"), (r["cal"], "fixed_held"), (r["cal_tw"], "all_held"),
                         (r["cal_tw"], "fixed_held")):  # fmt: skip
            h = cal.get(key)
            if h is None:
                cells.append("(all identified)")
                continue
            assert isinstance(h, np.ndarray)
            cells.append(f"{h.mean() * 1e3:.2f} ({h.max() * 1e3:.2f})")
            if cal is r["cal"]:
                best = min(best, float(h.mean()))
        r["ratio"] = best / float(cc.mean())
        print(f"| {r['tilt']:g} | {cc.mean() * 1e3:.2f} ({cc.max() * 1e3:.2f}) | " + " | ".join(cells)
              + f" | {r['ratio']:.4f} |")  # fmt: skip
    print()
    for r in rows:
        for label, cal in (("shipped", r["cal"]), ("twist", r["cal_tw"])):
            print(f"tilt {r['tilt']:g}, {label} model, all free: {_fit_line(cal['all'])}")
            if "fixed" in cal:
                print(f"tilt {r['tilt']:g}, {label} model, fewest fixed: {_fit_line(cal['fixed'])}")
    print()
    d0 = rows[0]["d"]["ship40"].max()
    print(f"goal: model difference <= 1 mm at tilt 0 (max, against PyElastica at 40 elements): "
          f"{'met' if d0 <= 1e-3 else 'NOT met'} ({d0 * 1e3:.2f} mm; extrapolated {rows[0]['d']['shipx'].max() * 1e3:.2f} mm)")  # fmt: skip
    for r in rows:
        print(f"goal: held-out <= 1/5 of constant curvature at tilt {r['tilt']:g}: "
              f"{'met' if r['ratio'] <= 0.2 else 'NOT met'} (ratio {r['ratio']:.4f})")  # fmt: skip
    print(f"run time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
