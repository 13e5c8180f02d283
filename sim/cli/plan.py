"""``rlpf-dock plan``: solve the docking OCP and export the steer profile (CSV + JSON sidecar).

The pallet pose ``--pallet X,Y,YAW`` is X_RP (m, m, rad): the pallet frame P (front-face centre
at floor level, x into the pockets, y left) in the plan's frame R. By default R is the vehicle
frame V at the start (origin at the rear-wheel centre, x forward, y left) and the truck starts
at rest there; ``--from X,Y,PSI,U`` places the start pose (m, m, rad) and speed (m/s) in R.
Negative numbers work in both spellings, ``--pallet=-2,0,0`` and ``--pallet -2,0,0``.
Exit status: 0 planned; 2 bad input or no safe plan (the typed status and the reason are
printed, nothing is written).
"""

from __future__ import annotations

import argparse
import re

import numpy as np

from models.errors import RlpfDockError

# a dash then a digit (or ".digit"): a value such as "-2,0,0" or "-1.5e-1,0,0,0", not an option.
# argparse's own test knows single numbers only and takes "-2,0,0" for an unknown option; no
# option of this command starts with a digit, so the wider test is unambiguous here
NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.,eE+-]*$")


class PlanArgumentError(RlpfDockError, ValueError):
    """A malformed ``rlpf-dock plan`` argument."""


class NoSafePlanError(RlpfDockError):
    """The OCP gave no plan that may be executed (typed ``status``: a PlanStatus)."""

    def __init__(self, status, reason: str):
        super().__init__(f"no safe plan ({status.value}): {reason}")
        self.status = status


def _numbers(text: str, n: int, what: str) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError as e:
        raise PlanArgumentError(f"{what} must be {n} comma-separated numbers, got {text!r}") from e
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise PlanArgumentError(f"{what} must be {n} finite comma-separated numbers, got {text!r}")
    return vals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p._negative_number_matcher = NEGATIVE_VALUE  # "--pallet -2,0,0" (see NEGATIVE_VALUE)
    p.add_argument("--pallet", required=True, metavar="X,Y,YAW",
                   help="pallet pose X_RP: x, y (m), yaw (rad) of the front-face centre")
    p.add_argument("--from", dest="start", default="0,0,0,0", metavar="X,Y,PSI,U",
                   help="start pose x, y (m), psi (rad) and speed u (m/s) in R (default at rest "
                        "at the origin)")
    p.add_argument("--weights", default=None, metavar="wT,wS",
                   help="cost weights of time (1/s) and distance (1/m); default 0.2,0.2")
    p.add_argument("--out", required=True, help="steer profile CSV (sidecar: same name .json)")
    p.add_argument("--png", default=None, help="also plot the manoeuvre (Figure 13 style)")
    p.add_argument("--solver", choices=("default", "ipm", "ipopt_exact", "snopt", "ipopt"),
                   default="default",
                   help="default: the measured fastest cold path, IPOPT with exact Hessians "
                        "(docs/vehicle_model.md); ipm: the "
                        "hand-written interior point; ipopt_exact: IPOPT with exact Hessians "
                        "(both with SNOPT as the fallback); snopt / ipopt: Drake's NLP solver "
                        "alone")
    p.add_argument("--knots", type=int, default=40, help="collocation segments N (default 40)")
    p.add_argument("--entry-speed", type=float, default=0.3, help="speed at engagement (m/s)")
    p.add_argument("--standoff", type=float, default=0.0,
                   help="stop with the fork tips this far before the face (m)")
    p.add_argument("--dt", type=float, default=0.02, help="time step of the CSV (s)")
    p.add_argument("--vehicle", default="reference-forklift", help="vehicle model name or YAML")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the open-loop Simulator check of the profile")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def _settings(args: argparse.Namespace):
    """OcpSettings of the command line: knots, entry speed, standoff, the solver path."""
    from dataclasses import replace

    from docking.ocp import MEASURED_COLD_METHOD, OcpSettings

    settings = OcpSettings(knots=args.knots, entry_speed=args.entry_speed,
                           standoff=args.standoff, cold_method=MEASURED_COLD_METHOD)
    if args.solver in ("snopt", "ipopt"):
        return replace(settings, solver=args.solver, cold_method="nlp")
    if args.solver != "default":
        return replace(settings, cold_method=args.solver)
    return settings


def _simulator_check(plan, params) -> dict:
    """The profile integrated open loop by Drake's Simulator; NoSafePlanError if it misses
    the engagement pose by more than 1 cm / 0.2 deg."""
    from docking.ocp import PlanStatus
    from docking.verify import simulate_plan

    chk = simulate_plan(plan, params)
    if chk.position_error > 0.01 or chk.heading_error > np.radians(0.2):
        raise NoSafePlanError(PlanStatus.INACCURATE, (
            f"the open-loop simulation of the profile misses the engagement pose by "
            f"{chk.position_error:.3f} m / {np.degrees(chk.heading_error):.2f} deg"))
    return {"position_error_m": chk.position_error, "heading_error_rad": chk.heading_error,
            "lateral_error_m": chk.lateral_error}


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from docking.ocp import DockingOcp, OcpWeights
    from docking.profile import check_writable, sidecar_path, write_profile
    from models.frames import Pose2
    from models.vehicle import load_vehicle

    pallet = Pose2.from_array(_numbers(args.pallet, 3, "--pallet"))
    start = _numbers(args.start, 4, "--from")
    weights = OcpWeights()
    if args.weights is not None:
        wt, ws = _numbers(args.weights, 2, "--weights")
        weights = OcpWeights(w_time=float(wt), w_dist=float(ws))
    if not args.dt > 0:
        raise PlanArgumentError(f"--dt must be > 0, got {args.dt}")
    if args.standoff < 0:
        raise PlanArgumentError("--standoff must be >= 0")
    out = Path(args.out)
    outputs = [out, sidecar_path(out)] + ([Path(args.png)] if args.png else [])
    check_writable(outputs, args.force)  # refuse before spending time on the solve
    spec = load_vehicle(args.vehicle)
    ocp = DockingOcp(spec, _settings(args), weights=weights)
    plan = ocp.solve(start, pallet)
    if not plan.success:
        raise NoSafePlanError(plan.status, plan.reason)
    extra = {} if args.no_verify else {"simulator_check": _simulator_check(plan, ocp.params)}
    csv_path, meta_path = write_profile(plan, spec, ocp.params, out, dt=args.dt,
                                        force=args.force, extra=extra)
    msg = (f"planned: T = {plan.T:.2f} s, s = {plan.distance:.2f} m, J = {plan.cost['J']:.4f} "
           f"(solver {plan.solver}, {plan.solve_time * 1e3:.0f} ms)")
    if "simulator_check" in extra:
        sc = extra["simulator_check"]
        msg += (f"; simulated end error {sc['position_error_m'] * 1e3:.2f} mm, "
                f"{np.degrees(sc['heading_error_rad']):.3f} deg")
    print(msg)
    print(f"wrote {csv_path} and {meta_path}")
    if args.png:
        from docking.plot import plot_plans

        png = plot_plans([plan], spec, ocp.params, args.png)
        print(f"wrote {png}")
    return 0
