"""The docking OCP (docking/ocp.py): plans, correctness by simulation, typed failures, export."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from docking.dynamics import DELTA, NX, PSI, VDELTA, U, X, Y
from docking.ocp import (
    DockingInputError,
    DockingOcp,
    OcpSettings,
    OcpWeights,
    PlanStatus,
)
from docking.profile import COLUMNS, OutputExistsError, read_profile, write_profile
from docking.verify import simulate_plan
from models.errors import RlpfDockError
from models.frames import Pose2

START = np.array([0.0, 0.0, 0.15, 0.5])
PALLET = Pose2(6.8, 0.4, -0.1)


@pytest.fixture(scope="module")
def ocp(spec):
    return DockingOcp(spec, OcpSettings(knots=30))


@pytest.fixture(scope="module")
def plan(ocp):
    p = ocp.solve(START, PALLET, warm_start=False)
    assert p.success, p.reason
    return p


def test_plan_meets_boundary_conditions(plan, spec):
    z0, zN = plan.z[0], plan.z[-1]
    np.testing.assert_allclose(z0[:4], START, atol=1e-9)
    tgt = PALLET @ Pose2(-spec.forks.tip_x, 0.0, 0.0)
    assert zN[X] == pytest.approx(tgt.x, abs=1e-6)
    assert zN[Y] == pytest.approx(tgt.y, abs=1e-6)
    assert zN[PSI] == pytest.approx(tgt.yaw, abs=1e-6)
    assert zN[U] == pytest.approx(0.3, abs=1e-6)
    assert abs(zN[DELTA]) < 1e-9 and abs(zN[VDELTA]) < 1e-9
    # fork tips at the face centre, aligned with the pocket axis
    tip = Pose2(zN[X], zN[Y], zN[PSI]) @ np.array([spec.forks.tip_x, 0.0])
    np.testing.assert_allclose(tip, [PALLET.x, PALLET.y], atol=1e-6)
    assert plan.T > 0 and plan.distance > 0
    parts = plan.cost
    assert parts["J"] == pytest.approx(
        parts["time"] + parts["distance"] + parts["steer"] + parts["drive"], rel=1e-6)


def test_simulated_profile_reaches_engagement_pose(plan, ocp):
    chk = simulate_plan(plan, ocp.params)
    assert chk.position_error < 0.01
    assert np.degrees(chk.heading_error) < 0.2


def test_limits_hold_at_and_between_knots(plan, ocp, spec):
    viol, msg = ocp.check_limits(plan)
    assert msg == "" and viol <= 1e-3
    chk = simulate_plan(plan, ocp.params, samples=601)
    zs = chk.states
    assert np.max(np.abs(zs[:, DELTA])) <= spec.delta_max + 1e-3
    assert np.max(np.abs(zs[:, VDELTA])) <= spec.steer_rate_max + 1e-6
    assert np.min(zs[:, U]) >= -1e-3
    assert np.max(zs[:, U]) <= spec.docking_speed_max + 1e-3
    w = plan.w
    assert np.all(np.abs(w[:, 0]) <= spec.steer_rate_max + 1e-9)
    assert np.all(w[:, 1] <= spec.traction_force_max + 1e-6)
    assert np.all(w[:, 1] >= -spec.brake_force_max - 1e-6)


def test_analytic_jacobian_matches_autodiff_finite_difference(ocp):
    b = ocp.defect_bindings[0]
    n = b.variables().size
    x = np.random.default_rng(1).normal(0.0, 0.3, n)
    x[-1] = 0.7
    J = ExtractGradient(b.evaluator().Eval(InitializeAutoDiff(x)))
    Jfd = np.zeros_like(J)
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1e-6
        Jfd[:, i] = (b.evaluator().Eval(x + e) - b.evaluator().Eval(x - e)) / 2e-6
    np.testing.assert_allclose(J, Jfd, atol=1e-6 * max(1.0, np.max(np.abs(J))))


def test_scaled_and_unscaled_programs_agree(plan, spec):
    """The unscaled transcription (variables and defects in SI units), started at the scaled
    optimum, accepts it: same T, cost and trajectory."""
    raw = DockingOcp(spec, OcpSettings(knots=30, scaled=False))
    p2 = raw.solve(START, PALLET, guess=(plan.z, plan.w, plan.T))
    assert p2.success, p2.reason
    assert p2.T == pytest.approx(plan.T, rel=2e-3)
    assert p2.cost["J"] == pytest.approx(plan.cost["J"], rel=2e-3)
    assert np.max(np.hypot(*(p2.z[:, :2] - plan.z[:, :2]).T)) < 0.01


@pytest.mark.parametrize("method", ["ipm", "nlp"])
def test_warm_resolve_updates_in_place(spec, method):
    ocp = DockingOcp(spec, OcpSettings(knots=30, warm_method=method))
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success
    prog = ocp.prog
    nvars, ncons = prog.num_vars(), len(prog.GetAllConstraints())
    z1 = plan.state_trajectory(ocp.params).value(0.1).ravel()[:NX]
    pal = Pose2(PALLET.x + 0.03, PALLET.y - 0.02, PALLET.yaw + np.radians(0.3))
    p2 = ocp.solve(z1, pal, warm_start=True)
    assert p2.success and p2.warm
    assert p2.solver == ("ipm" if method == "ipm" else "snopt")
    chk = simulate_plan(p2, ocp.params)
    assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2
    assert ocp.prog is prog and prog.num_vars() == nvars
    assert len(prog.GetAllConstraints()) == ncons
    cold = ocp.solve(z1, pal, warm_start=False)
    assert cold.success
    assert p2.cost["J"] == pytest.approx(cold.cost["J"], rel=5e-3)
    assert p2.T == pytest.approx(plan.T - 0.1, abs=0.3)


def test_soft_terminal_warm_resolve_reaches_or_reports_the_miss(spec):
    """Receding-horizon settings: the warm re-solve with the engagement pose as a penalty
    ends on it (within a mm) when it is reachable; a target that jumped out of reach of a
    short remaining horizon is TARGET_MISSED with the miss in the reason, never a success."""
    ocp = DockingOcp(spec, OcpSettings(knots=30, terminal="soft_warm"))
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success and not plan.soft_terminal and plan.end_miss == (0.0, 0.0)
    z1 = plan.state_trajectory(ocp.params).value(0.1).ravel()[:NX]
    pal = Pose2(PALLET.x + 0.03, PALLET.y - 0.02, PALLET.yaw + np.radians(0.3))
    p2 = ocp.solve(z1, pal, warm_start=True)
    assert p2.success and p2.warm and p2.soft_terminal
    assert p2.end_miss[0] < 1e-3 and p2.end_miss[1] < np.radians(0.05)
    assert "terminal" in p2.cost and p2.cost["terminal"] < 1e-2
    chk = simulate_plan(p2, ocp.params)
    assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2
    # 1 s before the end the pallet estimate jumps 0.4 m sideways: out of reach
    z_late = p2.state_trajectory(ocp.params).value(p2.T - 1.0).ravel()[:NX]
    far = Pose2(pal.x, pal.y + 0.4, pal.yaw)
    p3 = ocp.solve(z_late, far, warm_start=True)
    assert p3.status is PlanStatus.TARGET_MISSED and not p3.success
    assert p3.end_miss[0] > 0.1 and "cm" in p3.reason


def test_unmeasured_start_states_from_the_last_plan(spec):
    """start_unmeasured='plan': a warm re-solve takes v and the tire forces at its start
    from the last plan, not from the (noisy) state passed in; x, y, psi, u, r, delta stay."""
    from docking.dynamics import FYFL, FYR, R, V

    ocp = DockingOcp(spec, OcpSettings(knots=30, start_unmeasured="plan"))
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success
    z1 = plan.state_trajectory(ocp.params).value(0.5).ravel()[:NX]
    noisy = z1.copy()
    noisy[FYR:FYFL + 1] += np.array([600.0, -300.0, 250.0])
    noisy[V] += 0.05
    p2 = ocp.solve(noisy, PALLET, warm_start=True)
    assert p2.success
    np.testing.assert_allclose(p2.z[0, FYR:FYFL + 1], z1[FYR:FYFL + 1], atol=60.0)
    assert abs(p2.z[0, V] - z1[V]) < 0.01
    for i in (X, Y, PSI, U, R, DELTA):
        assert p2.z[0, i] == pytest.approx(noisy[i], abs=1e-9)
    given = DockingOcp(spec, OcpSettings(knots=30))
    given.solve(START, PALLET, warm_start=False)
    p3 = given.solve(noisy, PALLET, warm_start=True)
    if p3.success:
        assert p3.z[0, FYR] == pytest.approx(noisy[FYR], abs=1e-6)
    with pytest.raises(DockingInputError):
        DockingOcp(spec, OcpSettings(start_unmeasured="guess"))
    with pytest.raises(DockingInputError):
        DockingOcp(spec, OcpSettings(terminal="loose"))


@pytest.mark.parametrize(("start", "pallet", "status"), [
    ([0, 0, 0, 0.5], Pose2(-3.0, 0.0, 0.0), PlanStatus.PALLET_BEHIND),
    ([0, 0, 0, 0.5], Pose2(2.5, 0.0, 0.0), PlanStatus.PALLET_BEHIND),  # tips past the face
    ([0, 0, 0, 0.5], Pose2(6.0, 0.0, np.pi), PlanStatus.BAD_APPROACH_ANGLE),
    ([0, 0, 0, 0.5], Pose2(3.3, 1.5, 0.0), PlanStatus.TOO_CLOSE),
])
def test_unreachable_targets_have_typed_reasons(ocp, start, pallet, status):
    p = ocp.solve(start, pallet)
    assert p.status is status and not p.success
    assert p.reason


def test_solver_failures_are_not_success(spec):
    for method in ("ipm", "nlp"):
        tight = DockingOcp(spec, OcpSettings(knots=20, t_max=1.0, cold_method=method))
        p = tight.solve([0, 0, 0, 0.5], Pose2(7.0, 0.3, 0.0))  # 4 m in 1 s: over the limits
        assert not p.success
        assert p.status in (PlanStatus.INFEASIBLE, PlanStatus.ITERATION_LIMIT,
                            PlanStatus.SOLVER_FAILED)
        tight.nlp_fallback = False  # the interior point's own verdict
        p = tight.solve([0, 0, 0, 0.5], Pose2(7.0, 0.3, 0.0))
        assert not p.success and p.reason
    short = DockingOcp(spec, OcpSettings(knots=20, cold_method="nlp"),
                       solver_options={"Major iterations limit": 2})
    p = short.solve([0, 0, 0.2, 0.5], Pose2(7.0, 0.5, 0.1))
    assert p.status is PlanStatus.ITERATION_LIMIT and "iteration" in p.reason


def test_invalid_arguments_raise(spec, ocp):
    with pytest.raises(DockingInputError):
        ocp.solve([0, 0, np.nan, 0.5], PALLET)
    with pytest.raises(DockingInputError):
        ocp.solve([0, 0, 0], PALLET)
    with pytest.raises(DockingInputError):
        ocp.solve(START, (1.0, np.inf, 0.0))
    with pytest.raises(DockingInputError):
        OcpWeights(w_time=-1.0).validate()
    with pytest.raises(DockingInputError):
        DockingOcp(spec, OcpSettings(knots=2))
    with pytest.raises(DockingInputError):
        DockingOcp(spec, OcpSettings(solver="cplex"))
    assert issubclass(DockingInputError, RlpfDockError)


def test_ipopt_is_selectable(spec):
    o = DockingOcp(spec, OcpSettings(knots=12, solver="ipopt", cold_method="nlp"))
    p = o.solve(START, PALLET)
    assert p.success, p.reason
    assert p.solver == "ipopt"
    # interior point, IPOPT fallback
    o2 = DockingOcp(spec, OcpSettings(knots=12, solver="ipopt", cold_method="ipm"))
    o2.ipm_time_limit = 0.0  # forces the fallback
    p2 = o2.solve(START, PALLET)
    assert p2.success and p2.solver == "ipm+ipopt"
    assert "time limit" in p2.reason


def test_csv_json_round_trip(plan, ocp, spec, tmp_path):
    out = tmp_path / "profile.csv"
    csv_path, meta_path = write_profile(plan, spec, ocp.params, out, dt=0.05)
    cols, meta = read_profile(csv_path)
    assert list(cols) == [n for n, _ in COLUMNS]
    header = csv_path.read_text().splitlines()[0]
    assert header.startswith("t[s],delta[rad],v_delta[rad/s]")
    t = cols["t"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(plan.T)
    np.testing.assert_allclose(np.diff(t)[:-1], 0.05, atol=1e-12)
    zt = plan.state_trajectory(ocp.params)
    for i in (0, len(t) // 2, len(t) - 1):
        z = zt.value(t[i]).ravel()
        assert cols["delta"][i] == z[DELTA]  # exact: floats written with repr
        assert cols["u"][i] == z[U]
    assert meta["plan"]["status"] == "success"
    assert meta["plan"]["T"] == plan.T
    assert meta["plan"]["pallet"] == PALLET.as_dict()
    assert meta["vehicle"]["name"] == spec.name
    assert json.loads(meta_path.read_text()) == meta
    with pytest.raises(OutputExistsError):
        write_profile(plan, spec, ocp.params, out)
    write_profile(plan, spec, ocp.params, out, force=True)


def test_cli_plan(tmp_path, capsys):
    from sim.cli import main

    out = tmp_path / "p.csv"
    argv = ["plan", "--pallet", "6.8,0.4,-0.1", "--from", "0,0,0.15,0.5", "--knots", "20",
            "--out", str(out), "--png", str(tmp_path / "p.png")]
    assert main(argv) == 0
    assert out.is_file() and out.with_suffix(".json").is_file()
    assert (tmp_path / "p.png").stat().st_size > 1000
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["simulator_check"]["position_error_m"] < 0.01
    assert main(argv) == 2  # refuses to overwrite
    assert "--force" in capsys.readouterr().err
    assert main(argv + ["--force"]) == 0
    assert main(["plan", "--pallet", "1,2", "--out", str(tmp_path / "x.csv")]) == 2
    assert main(["plan", "--pallet=-3,0,0", "--out", str(tmp_path / "y.csv")]) == 2
    assert not (tmp_path / "y.csv").exists()


def test_a_guess_on_other_knots_is_resampled(spec):
    """A guess from a plan on another number of segments (a refined plan, 2N, handed to the
    keep-out program as its guess: held-out bench seed 2083 raised 'shape mismatch (61, 12)
    into (31, 12)') is re-sampled on the program's knots and solved from."""
    from docking.ocp import resample_knots

    fine = DockingOcp(spec, OcpSettings(knots=24))
    p = fine.solve([0.0, 0.0, 0.0, 0.0], Pose2(6.0, 0.4, 0.1), warm_start=False)
    assert p.success and len(p.z) == 25
    coarse = DockingOcp(spec, OcpSettings(knots=12))
    q = coarse.solve([0.0, 0.0, 0.0, 0.0], Pose2(6.0, 0.4, 0.1), warm_start=False,
                     guess=(p.z, p.w, p.T))
    assert q.success and len(q.z) == 13
    r = resample_knots(p.z, 12)
    np.testing.assert_array_equal(r, p.z[::2])  # every other knot: the same rows
    assert resample_knots(p.z, 24) is not p.z
