"""`tiltx-mission kinematics fk|ik|grid|workspace`: the arm's kinematics from the command line.

Human units at this edge (deg, mm), SI inside. Positions are in the vehicle frame {U}
(x forward, y left, z up) unless said otherwise; FRD = PX4 body frame.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tiltx_mission.kinematics import ArmModel


def _model(args: argparse.Namespace) -> ArmModel:
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.profile import load_profile

    return ArmModel(load_profile(args.profile))


def _finite(name: str, value: float) -> float:
    from tiltx_mission.errors import UserError

    if not math.isfinite(value):
        raise UserError(f"{name} must be a finite number (got {value})")
    return value


def _config_dict(model: ArmModel, a: float, b: float, k: float, p: float) -> dict[str, Any]:
    import numpy as np

    from tiltx_mission.kinematics import quaternion_from_matrix, u_to_frd
    from tiltx_mission.profile import SERVO_ROLES

    t = model.fk(a, b, k, p)
    tip = t[:3, 3]
    q = model.config_to_motors(a, b, k, p)
    return {
        "tilt_deg": math.degrees(a),
        "extension_mm": b * 1e3,
        "kappa_per_m": k,
        "phi_deg": math.degrees(p),
        "bend_angle_deg": math.degrees(k * model.length),
        "tip_u_mm": (tip * 1e3).tolist(),
        "tip_frd_mm": (u_to_frd(tip) * 1e3).tolist(),
        "tip_q_u": quaternion_from_matrix(t[:3, :3]).tolist(),
        "tip_tangent_u": t[:3, 2].tolist(),
        "tendon_deltas_mm": (model.tendon_deltas(a, b, k, p) * 1e3).tolist(),
        "servo_angles_deg": {role: float(np.degrees(v)) for role, v in zip(SERVO_ROLES, q, strict=True)},
    }


def _vec(v: list[float], digits: int = 1) -> str:
    return "(" + ", ".join(f"{x:.{digits}f}" for x in v) + ")"


def _print_config(d: dict[str, Any]) -> None:
    print(
        f"configuration: tilt {d['tilt_deg']:.2f} deg, extension {d['extension_mm']:.2f} mm, "
        f"kappa {d['kappa_per_m']:.4f} 1/m (bend {d['bend_angle_deg']:.1f} deg), phi {d['phi_deg']:.2f} deg"
    )
    print(f"tip in {{U}} (x fwd, y left, z up): {_vec(d['tip_u_mm'], 2)} mm")
    print(f"tip in body FRD:                  {_vec(d['tip_frd_mm'], 2)} mm")
    print(f"tip orientation q_U (w, x, y, z): {_vec(d['tip_q_u'], 4)}; tangent {_vec(d['tip_tangent_u'], 3)}")
    print(f"tendon deltas (+ = paid out): {_vec(d['tendon_deltas_mm'], 3)} mm")
    print("servo angles: " + ", ".join(f"{r} {v:.2f} deg" for r, v in d["servo_angles_deg"].items()))


def run_fk(args: argparse.Namespace) -> int:
    model = _model(args)
    a = math.radians(_finite("--tilt-deg", args.tilt_deg))
    b = _finite("--extension-mm", args.extension_mm) / 1e3
    k = _finite("--kappa-per-m", args.kappa_per_m)
    p = math.radians(_finite("--phi-deg", args.phi_deg))
    model.check_limits(a, b, k, p)
    d = _config_dict(model, a, b, k, p)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        _print_config(d)
    return 0


def run_ik(args: argparse.Namespace) -> int:
    import numpy as np

    model = _model(args)
    target = np.array([_finite("--target-mm", v) for v in args.target_mm]) / 1e3
    tilt = None if args.tilt_deg is None else math.radians(_finite("--tilt-deg", args.tilt_deg))
    ext = None if args.extension_mm is None else _finite("--extension-mm", args.extension_mm) / 1e3
    approach = None if args.approach is None else [_finite("--approach", v) for v in args.approach]
    sol = model.ik(target, frame=args.frame, tilt_rad=tilt, extension_m=ext, approach=approach)
    a, b, k, p = (float(v) for v in sol.config())
    d = _config_dict(model, a, b, k, p)
    d["target_mm"] = (target * 1e3).tolist()
    d["frame"] = args.frame
    d["error_mm"] = float(sol.error_m) * 1e3
    if sol.approach_error_rad is not None:
        d["approach_error_deg"] = math.degrees(float(sol.approach_error_rad))
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(f"target {_vec(d['target_mm'])} mm in {{{args.frame}}}: reached, error {d['error_mm']:.2e} mm")
        if "approach_error_deg" in d:
            print(f"tip tangent {d['approach_error_deg']:.1f} deg from the requested approach direction")
        _print_config(d)
    return 0


def run_grid(args: argparse.Namespace) -> int:
    from tiltx_mission.kinematics import sample_grid

    model = _model(args)
    a = math.radians(_finite("--tilt-deg", args.tilt_deg))
    b = _finite("--extension-mm", args.extension_mm) / 1e3
    slices = args.slice or None
    grid = sample_grid(model, a, b, slices=slices, include_straight=args.include_straight)
    if args.json:
        print(json.dumps([g.to_dict() for g in grid], indent=2))
        return 0
    print(f"sample grid at tilt {args.tilt_deg:g} deg, extension {args.extension_mm:g} mm ({len(grid)} points)")
    print("point slice  phi_deg  kappa_1/m  offset_mm  tip_u_mm (x, y, z)           tendon_deltas_mm")
    for g in grid:
        tip = _vec((g.tip_position_u * 1e3).tolist())
        dl = _vec((g.tendon_deltas_m * 1e3).tolist(), 2)
        print(
            f"{g.point_id:<5} {g.slice:>5}  {math.degrees(g.phi_rad):7.1f}  {g.kappa_per_m:9.3f}  "
            f"{g.offset_m * 1e3:9.1f}  {tip:<28} {dl}"
        )
    return 0


def run_workspace(args: argparse.Namespace) -> int:
    from tiltx_mission.kinematics.workspace import plot_workspace, reach_report, sample_workspace

    model = _model(args)
    pts, _ = sample_workspace(model)
    report = reach_report(model, pts)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print("\n".join(report.lines()))
    if args.plot:
        path = plot_workspace(model, args.plot, pts)
        if not args.json:
            print(f"wrote {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "kinematics",
        help="forward/inverse kinematics, the sample grid and the workspace of the arm",
        description="Tilt-X kinematics (the paper's model). Frame {U}: x forward, y left, z up; "
        "tilt 0 deg = arm straight down, 90 deg = straight ahead.",
    )
    ksub = p.add_subparsers(dest="kin_command", metavar="SUBCOMMAND", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--profile", metavar="FILE", help="hardware profile YAML (default: the paper's build)")
        sp.add_argument("--json", action="store_true", help="print JSON instead of text")

    fk = ksub.add_parser("fk", help="configuration -> tip pose, tendon deltas and servo angles")
    fk.add_argument("--tilt-deg", type=float, default=0.0, help="tilt alpha (default 0 = down)")
    fk.add_argument("--extension-mm", type=float, default=0.0, help="telescope extension beta (default 0)")
    fk.add_argument("--kappa-per-m", type=float, default=0.0, help="section curvature (default 0 = straight)")
    fk.add_argument("--phi-deg", type=float, default=0.0, help="bend-plane angle (0 = towards cable 1, {T} +x)")
    common(fk)
    fk.set_defaults(func=run_fk)

    ik = ksub.add_parser(
        "ik",
        help="tip target -> configuration and servo angles",
        description="Inverse kinematics. With tilt and extension free the least-bending solution is chosen.",
    )
    ik.add_argument("--target-mm", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="tip target")
    ik.add_argument(
        "--frame", choices=("U", "H"), default="U", help="frame of the target: U vehicle (default), H hinge"
    )
    ik.add_argument("--tilt-deg", type=float, help="fix the tilt")
    ik.add_argument("--extension-mm", type=float, help="fix the extension")
    ik.add_argument(
        "--approach",
        type=float,
        nargs=3,
        metavar=("DX", "DY", "DZ"),
        help="preferred tip direction (in --frame); with tilt and extension free, picks the solution nearest it",
    )
    common(ik)
    ik.set_defaults(func=run_ik)

    gr = ksub.add_parser("grid", help="the paper's sample grid (slices P13..P60) at a tilt and extension")
    gr.add_argument("--tilt-deg", type=float, default=0.0)
    gr.add_argument("--extension-mm", type=float, default=0.0)
    gr.add_argument("--slice", type=int, action="append", help="only this slice (1..4; repeatable)")
    gr.add_argument("--include-straight", action="store_true", help="also the straight reference P1..P12")
    common(gr)
    gr.set_defaults(func=run_grid)

    ws = ksub.add_parser("workspace", help="reach figures and the four workspace views")
    ws.add_argument("--plot", metavar="FILE.png", help="write the four views to this PNG")
    common(ws)
    ws.set_defaults(func=run_workspace)
