"""The predictive-dynamics solver on the standing aim task, on a coarse grid (slow)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from predyn.envs.human.model import HumanModel
from predyn.envs.reference import load_reference
from predyn.envs.tasks import AIM
from predyn.optim.dynamics import N_BASE
from predyn.optim.predict import (
    InvalidGuess,
    UnreachableTarget,
    check_target,
    load_guesses,
    predict,
)
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.solve import (
    constraint_violation,
    largest_violations,
    load_solution,
    solver_inputs,
)

COARSE = {"n_nodes": 5, "n_control": 4, "max_iter": 1500}


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def aim(human, tmp_path_factory):
    out = tmp_path_factory.mktemp("aim")
    return predict("aim", human, None, SolverConfig(**COARSE), out)


@pytest.mark.slow
def test_aim_solves_and_meets_every_constraint(aim):
    sol, fig, report = aim.solution, aim.figures, aim.report
    assert sol.success, sol.status
    weight = aim.problem.weight
    assert np.max(np.abs(sol.tau[:, :N_BASE])) < 1e-5 * weight  # contacts balance the IGE wrench
    assert fig.ncm_violation_max < 1e-6 * weight  # NCM, friction pyramid, linear torsion
    assert fig.max_friction_ratio <= 0.8 + 1e-6
    assert fig.min_ncm_margin_m >= -1e-7  # every NCM point inside its area
    lo, hi = aim.problem.human.mj_model.actuator_ctrlrange.T
    assert np.all(sol.tau[:, N_BASE:] >= lo - 1e-6) and np.all(sol.tau[:, N_BASE:] <= hi + 1e-6)
    assert report["aim_error_deg"] < 0.05
    assert np.all(np.isfinite(fig.margins)) and np.all(fig.margins > 0)  # stable stance


@pytest.mark.slow
def test_outputs_are_written(aim):
    for label in (
        "reference",
        "report",
        "joints plot",
        "wrenches plot",
        "contact plot",
        "recording",
        "solution",
    ):
        assert aim.paths[label].exists() and aim.paths[label].stat().st_size > 500, label
    report = json.loads(aim.paths["report"].read_text())
    for key in (
        "task",
        "avatar",
        "target",
        "npoa_angle_deg",
        "effort",
        "discomfort",
        "peak_torque",
        "min_ncm_margin",
        "max_friction_ratio",
        "ncm_violation_max",
        "solver_status",
        "iterations",
        "solve_seconds",
        "largest_violations",
    ):
        assert key in report, key
    assert max(report["largest_violations"].values(), default=0.0) <= aim.solution.max_violation
    back = load_solution(aim.paths["solution"])
    np.testing.assert_array_equal(back.x, aim.solution.x)
    np.testing.assert_array_equal(back.lam_g, aim.solution.lam_g)
    assert back.area_names == aim.solution.area_names and back.status == aim.solution.status
    ref = load_reference(aim.paths["reference"])
    assert ref.task == "aim" and ref.qpos.shape == (len(ref.times), 56)
    assert len(ref.times) > 100 * aim.problem.grid.duration  # 100 Hz and the nodes
    at = np.searchsorted(ref.times, aim.solution.times)
    np.testing.assert_allclose(ref.wrenches[at], aim.solution.wrenches, atol=1e-9)


@pytest.mark.slow
def test_largest_violations_are_the_rows_a_perturbed_motion_breaks(aim):
    """Each block's violation against every row checked one by one at a perturbed point."""
    import casadi as ca

    problem = aim.problem
    x = aim.solution.x + np.random.default_rng(3).normal(0.0, 0.02, aim.solution.x.shape)
    g = np.asarray(ca.Function("g", [problem.x, problem.p], [problem.g])(x, problem.target))
    row_violation = np.maximum(problem.lbg - g.ravel(), g.ravel() - problem.ubg).clip(0.0)
    blocks = constraint_violation(problem, x)
    assert len(blocks) == len({c.label for c in problem.constraints})  # every label kept
    start = 0
    for c in problem.constraints:
        rows = row_violation[start : start + c.lb.shape[0]]
        start += c.lb.shape[0]
        assert blocks[c.label] >= float(np.max(rows, initial=0.0)) - 1e-12, c.label
    assert start == g.size
    worst = largest_violations(problem, x, count=3)
    assert list(worst.values()) == sorted(worst.values(), reverse=True)
    assert next(iter(worst.values())) == pytest.approx(float(row_violation.max()), abs=1e-12)
    # The node-labelled dynamics rows break under the perturbation and are named as such.
    assert any(label.startswith("base equilibrium, node") for label in blocks if blocks[label] > 0)


@pytest.mark.slow
def test_warm_start_from_a_neighbouring_target(human, aim):
    near = np.array(AIM.default_target) + np.array([0.0, 0.5, 0.1])
    warm = predict("aim", human, near, SolverConfig(**COARSE), warm=aim)
    assert warm.solution.success
    assert warm.solution.iterations < aim.solution.iterations
    assert warm.report["aim_error_deg"] < 0.05


@pytest.mark.slow
def test_a_warm_start_with_other_rows_keeps_its_motion_not_its_multipliers(human, aim):
    """A solution of the same variables with other rows (one row fewer here) warm-starts from
    its motion: its row multipliers, of another length, are not passed to IPOPT."""
    problem = aim.problem
    other = aim.solution._replace(lam_g=aim.solution.lam_g[:-1])
    inputs = solver_inputs(problem, aim.solution.x, other)
    assert "lam_g0" not in inputs
    np.testing.assert_array_equal(inputs["lam_x0"], aim.solution.lam_x)
    assert solver_inputs(problem, aim.solution.x, aim.solution)["lam_g0"] is aim.solution.lam_g


def test_an_earlier_solve_starts_one_with_other_options(human, aim, tmp_path):
    """``predyn solve --guess``: the nodes-only solve's files start one with interval points,
    which then needs fewer iterations than from the inverse-kinematics guess."""
    config = SolverConfig(**COARSE, interval_points=1)
    guesses = load_guesses("aim", aim.paths["solution"].parent)
    lines: list[str] = []
    started = predict("aim", human, None, config, progress=lines.append, guesses=guesses)
    cold = predict("aim", human, None, config)
    assert started.solution.success and cold.solution.success
    assert any("earlier solve" in line for line in lines)
    assert started.solution.iterations < cold.solution.iterations
    assert started.report["aim_error_deg"] < 0.05
    # Another grid does not fit, and says so; so does a folder without a solve.
    with pytest.raises(InvalidGuess, match="variables"):
        predict("aim", human, None, SolverConfig(n_nodes=6, n_control=4), guesses=guesses)
    with pytest.raises(InvalidGuess, match="does not exist"):
        load_guesses("aim", tmp_path)
    with pytest.raises(InvalidGuess, match="going_prone_1"):
        load_guesses("prone", tmp_path)


@pytest.mark.slow
def test_a_solver_kept_from_one_target_solves_another_as_a_fresh_one(human, aim):
    """The target is the built solver's parameter: kept for a second target (as datasets do),
    it gives exactly what a solver built for that target gives."""
    solvers: dict[tuple[str, ...], object] = {}
    base = np.array(AIM.default_target)
    predict("aim", human, base + [0.0, 0.5, 0.1], SolverConfig(**COARSE), warm=aim, solvers=solvers)
    assert len(solvers) == 1
    lines: list[str] = []
    other = base + [0.0, -0.6, -0.1]
    kept = predict(
        "aim",
        human,
        other,
        SolverConfig(**COARSE),
        progress=lines.append,
        warm=aim,
        solvers=solvers,
    )
    assert len(solvers) == 1 and any("serves this one" in line for line in lines)
    fresh = predict("aim", human, other, SolverConfig(**COARSE), warm=aim)
    assert kept.solution.success and kept.solution.iterations == fresh.solution.iterations
    np.testing.assert_allclose(kept.solution.x, fresh.solution.x, rtol=0, atol=1e-10)
    # Another configuration is another solver.
    predict("aim", human, other, SolverConfig(**COARSE, tol=1e-7), warm=aim, solvers=solvers)
    assert len(solvers) == 2


@pytest.mark.slow
def test_the_reference_samples_the_solved_motion_between_the_nodes(human, aim):
    """The reference file holds the solver's spline at 100 Hz: the nodes as solved, between
    them velocities and accelerations that are the positions' rates, and torques that are
    Pinocchio's inverse dynamics with the interpolated wrenches."""
    from helpers import pinocchio_torques, solution_at

    from predyn.optim.export import contact_figures, dense_motion, mujoco_velocities, to_reference

    problem = aim.problem
    # The solved aim holds still; its middle control points moved make a motion to sample.
    control, wrench = (v.copy() for v in problem.unpack(aim.solution.x))  # views of x
    control[1:3, N_BASE:] += np.random.default_rng(0).uniform(-0.3, 0.3, (2, problem.nv - N_BASE))
    x = problem.pack(control, wrench)
    sol = solution_at(problem, x)
    figures = contact_figures(problem, sol)
    ref = to_reference(problem, sol, figures)
    assert len(ref.times) >= 100 * problem.grid.duration
    at = [int(np.argmin(np.abs(ref.times - t))) for t in sol.times]
    np.testing.assert_allclose(ref.times[at], sol.times, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.qpos[at], sol.qpos, rtol=0, atol=1e-12)
    scale = float(np.abs(sol.tau).max())
    np.testing.assert_allclose(ref.tau[at], sol.tau, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(ref.wrenches[at], sol.wrenches, rtol=0, atol=1e-9 * scale)
    np.testing.assert_array_equal(ref.active[at], sol.active)
    np.testing.assert_array_equal(ref.margins[at], figures.margins)
    # Between the nodes: the joints' velocities and accelerations are the rates of the
    # positions and velocities (central differences on the 10 ms samples).
    inner = [i for i in range(1, len(ref.times) - 1) if not {i - 1, i, i + 1} & set(at)]
    t = ref.times
    for value, rate in ((ref.qpos[:, 7:], ref.qvel[:, 6:]), (ref.qvel[:, 6:], ref.qacc[:, 6:])):
        diff = np.array([(value[i + 1] - value[i - 1]) / (t[i + 1] - t[i - 1]) for i in inner])
        assert np.abs(diff - rate[inner]).max() < 1e-3 * (1.0 + np.abs(rate).max())
    # ... and the torques between two nodes are the inverse dynamics there.
    dense, _ = dense_motion(problem, sol, figures)
    i = inner[len(inner) // 2]
    qpos, q, qd, qdd = dense.qpos[i], dense.q[i], dense.qd[i], dense.qdd[i]
    qvel, qacc = mujoco_velocities(q, qd, qdd, problem.base)
    np.testing.assert_allclose(ref.qvel[i], qvel, rtol=0, atol=1e-12)
    tau_mj = pinocchio_torques(human, problem, qpos, qvel, qacc, dense.active[i], dense.wrenches[i])
    np.testing.assert_allclose(ref.tau[i, N_BASE:], tau_mj[N_BASE:], rtol=0, atol=1e-8 * scale)
    # A line through the nodes would not do: it misses the spline between them.
    line = np.array([np.interp(t, sol.times, sol.qpos[:, j]) for j in range(7, 56)]).T
    assert np.abs(line - ref.qpos[:, 7:]).max() > np.radians(1.0)


@pytest.mark.slow
def test_fixing_the_azimuth_away_from_the_optimum_costs_more(human, aim):
    """Seed figs. 5.7-5.8: forcing the left foot off its natural angle raises the objective."""
    free = aim.report["npoa_angle_deg"]
    forced = predict("aim", human, None, SolverConfig(**COARSE, azimuth_deg=free + 40.0))
    assert forced.solution.success
    assert abs(forced.report["npoa_angle_deg"] - (free + 40.0)) < 0.1
    assert forced.solution.objective > aim.solution.objective


@pytest.mark.parametrize(
    "target, words",
    [
        ((0.5, 0.2, 1.4), "at least"),
        ((10.0, 0.0, -1.0), "below the ground"),
        ((3.0, 0.0, 30.0), "elevation"),
    ],
)
def test_unreachable_targets_are_refused(target, words):
    with pytest.raises(UnreachableTarget, match=words):
        check_target(AIM, np.array(target))


def test_cli_unreachable_target_exits_with_a_message(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "predyn",
            "solve",
            "aim",
            "--target",
            "0.3",
            "0",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2
    assert "error" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_posture_follows_the_target(human, aim):
    """Seed figs. 5.15-5.16: a target on the left turns the body; a high one lifts the rifle."""
    yaw = aim.solution.q[-1, 3]
    left = predict("aim", human, np.array([8.0, 5.0, 1.45]), SolverConfig(**COARSE), warm=aim)
    assert left.solution.success
    assert left.solution.q[-1, 3] > yaw + np.radians(15)  # heading turned toward +y
    high = predict("aim", human, np.array([10.0, 0.0, 5.0]), SolverConfig(**COARSE), warm=aim)
    assert high.solution.success

    def bore_pitch(prediction):
        import mujoco

        model = human.mj_model
        data = mujoco.MjData(model)
        data.qpos[:] = prediction.solution.qpos[-1]
        mujoco.mj_kinematics(model, data)
        bore = data.site("rifle_front_sight").xpos - data.site("rifle_rear_sight").xpos
        return np.degrees(np.arcsin(bore[2] / np.linalg.norm(bore)))

    assert bore_pitch(high) > bore_pitch(aim) + 15


@pytest.mark.slow
def test_zmp_method_is_the_uniform_partition_and_breaks_ncm(human, aim):
    """The ZMP option (sec. 4.6): at every node the ZMP lies in the support polygon and the
    solver's wrenches equal the legacy partition of `envs.contact.zmp_partition` of the same
    IGE wrench; every NCM point sits at the ZMP (Theorem 8.2), so the two feet are never both
    NCM-feasible (Corollary 8.1)."""
    from predyn.envs.contact import (
        ncm_constraint,
        ncm_point,
        shift_wrench,
        zmp_constraint,
        zmp_partition,
    )
    from predyn.optim.export import world_areas

    zmp = predict("aim", human, None, SolverConfig(**COARSE, contact="zmp"))
    sol = zmp.solution
    assert sol.success, sol.status
    assert np.max(np.abs(sol.tau[:, :N_BASE])) < 1e-5 * zmp.problem.weight
    for k in range(len(sol.times)):
        areas = world_areas(zmp.problem, sol.qpos[k])
        about = np.zeros(3)
        pairs = list(zip(areas, sol.wrenches[k], strict=True))
        ige = -sum(shift_wrench(w, a.center, about) for a, w in pairs)
        check = zmp_constraint(ige, about, areas)
        assert check.satisfied and check.signed_distance > -1e-6
        legacy = zmp_partition(ige, about, areas)
        np.testing.assert_allclose(sol.wrenches[k], legacy.wrenches, atol=1e-4 * zmp.problem.weight)
        for area, w in pairs:
            np.testing.assert_allclose(ncm_point(area, w), check.point, atol=1e-5)
        feasible = [ncm_constraint(a, w).satisfied for a, w in pairs]
        assert not (any(feasible[:2]) and any(feasible[2:]))  # left foot areas, right foot areas
    assert zmp.figures.ncm_violation_max > 1e-3 * zmp.problem.weight  # NCM method: 0
    assert aim.figures.ncm_violation_max < 1e-6 * aim.problem.weight


@pytest.mark.slow
def test_an_ncm_motion_with_the_zmp_partition_meets_the_zmp_rows(human, aim):
    """The ZMP method's start from an NCM solve: the same motion, the uniform partition of its
    ground reaction and weights placing its ZMP meet the ZMP problem's own rows (the NCM
    wrenches' ZMP lies in the support polygon, so such a point exists)."""
    from predyn.optim.export import zmp_guess
    from predyn.optim.solve import constraint_violation

    zmp = PredictiveProblem(human, AIM, aim.problem.target, SolverConfig(**COARSE, contact="zmp"))
    plain = zmp.pack(*aim.problem.unpack(aim.solution.x))
    guess = zmp_guess(zmp, plain)
    before, after = constraint_violation(zmp, plain), constraint_violation(zmp, guess)
    zmp_rows = [
        k for k in after if k.startswith(("ZMP in", "uniform partition", "ground reaction"))
    ]
    assert len(zmp_rows) == 3 * len(aim.solution.times)
    assert max(before[k] for k in zmp_rows) > 1e-2  # NCM wrenches, uniform weights
    assert max(after[k] for k in zmp_rows) < 1e-7  # IPOPT's tolerance: 1e-6
    # The motion and its total reaction are kept: base equilibrium holds as before.
    assert max(v for k, v in after.items() if k.startswith("base equilibrium")) < 1e-7
    np.testing.assert_array_equal(zmp.unpack(guess)[0], zmp.unpack(plain)[0])


@pytest.mark.slow
def test_solved_motion_keeps_the_collision_groups_apart(human, aim):
    """Clearances of the task's groups at every node, from MuJoCo's kinematics (not the
    solver's symbolic ones), are non-negative; the solve has rows for all of them."""
    import casadi as ca
    import mujoco

    pairs = aim.problem.collisions
    assert len(pairs.pairs) > 50 and "left_leg-right_leg" in pairs.labels
    model = human.mj_model
    data = mujoco.MjData(model)
    for qpos in aim.solution.qpos:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        world = {
            (b, p): ca.DM(data.body(b).xpos + data.body(b).xmat.reshape(3, 3) @ np.array(p))
            for b, p in pairs.body_points()
        }
        assert np.min(np.asarray(pairs.clearances(world))) > -1e-6


@pytest.mark.slow
def test_left_palm_up_and_head_forward_at_every_node(human, aim):
    """Table 5.5's rows that hold throughout the motion, checked with MuJoCo's kinematics."""
    import mujoco

    model = human.mj_model
    data = mujoco.MjData(model)
    for qpos in aim.solution.qpos:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        palm = data.site("left_palm_area").xmat.reshape(3, 3)
        head = data.site("cyclopean_eye").xmat.reshape(3, 3)
        bore = data.site("rifle_front_sight").xpos - data.site("rifle_rear_sight").xpos
        hand = data.site("left_grasp").xmat.reshape(3, 3)
        assert -palm[2, 2] >= 0.5 - 1e-6  # palm faces up
        assert abs(hand[:, 2] @ bore / np.linalg.norm(bore)) <= 0.35 + 1e-6  # across the rifle
        assert head[2, 2] >= 0.7 - 1e-6 and abs(head[2, 0]) <= 0.7 + 1e-6  # upright, forward


def test_ground_rows_of_sites_on_a_flat_area_down_are_left_out(human):
    """With the soles and toes flat on the ground, the heel and toe points lie on it: their
    ground-penetration rows would be active and combinations of the contact rows (height and
    normal), the Jacobian rank-deficient and IPOPT's multipliers unbounded. Standing still at
    every node (interpolating grid: node values independent), the active contact and ground
    rows have full row rank, and every site left out is on the ground (MuJoCo kinematics)."""
    import casadi as ca
    import mujoco

    from predyn.envs.human.contact_areas import GROUND_SITES
    from predyn.optim.dynamics import coordinates_from_qpos
    from predyn.optim.problem import PredictiveProblem

    grid = SolverConfig(n_nodes=5, n_control=5)
    problem = PredictiveProblem(human, AIM, np.array(AIM.default_target), grid)
    held = problem.ground_site_areas()
    feet = {s for s in GROUND_SITES if "heel" in s or "toe" in s}
    assert {s for s, areas in held.items() if areas} == feet  # the aim's areas are the feet
    standing = human.standing_qpos()
    data = mujoco.MjData(human.mj_model)
    data.qpos[:] = standing
    mujoco.mj_kinematics(human.mj_model, data)
    for site in feet:
        assert abs(data.site(site).xpos[2]) < 1e-9, site
    blocks = [
        c
        for c in problem.constraints
        if c.label == "no ground penetration" or " on the ground, node " in c.label
    ]
    lb = np.concatenate([c.lb for c in blocks])
    ub = np.concatenate([c.ub for c in blocks])
    g = ca.vertcat(*[c.g for c in blocks])
    rows_fn = ca.Function("rows", [problem.x, problem.p], [g, ca.jacobian(g, problem.x)])
    q = coordinates_from_qpos(standing, problem.base)
    control = np.repeat(q[None, :], problem.grid.n_control, axis=0)
    x = problem.pack(control, np.zeros((6 * len(problem.area_names), problem.grid.n_nodes)))
    value, jac = rows_fn(x, problem.target)
    value = np.asarray(value).ravel()
    active = (np.abs(value - lb) < 1e-9) | (np.abs(value - ub) < 1e-9)
    singular = np.linalg.svd(np.asarray(ca.DM(jac))[active], compute_uv=False)
    assert singular[-1] > 1e-4 * singular[0], singular[-5:]


def test_a_toe_on_its_sole_is_held_by_a_row_that_moves_with_the_toe_joint(human):
    """A toe area whose sole is down has one row left, for the toe joint. Its height would do,
    but moves only by the toe area's depth below the joint (3.6 cm per radian): nearly a
    combination of the sole's rows, with multipliers of 3e4 at a stalled kneel solve. The row
    kept is zero standing (toe flat, on the ground) and moves about one per radian."""
    import casadi as ca

    from predyn.optim.dynamics import coordinates_from_qpos
    from predyn.optim.problem import PredictiveProblem

    grid = SolverConfig(n_nodes=5, n_control=5)
    problem = PredictiveProblem(human, AIM, np.array(AIM.default_target), grid)
    model = human.mj_model
    q = coordinates_from_qpos(human.standing_qpos(), problem.base)
    n_areas = len(problem.area_names)
    for side in ("left", "right"):
        rows = [c for c in problem.constraints if c.label.startswith(f"{side}_toe on the ground")]
        assert rows and all(c.g.shape[0] == 1 for c in rows)
        g_fn = ca.Function("g", [problem.x, problem.p], [ca.vertcat(*[c.g for c in rows])])
        dof = int(model.jnt_dofadr[model.joint(f"{side}_toe_flexion").id])

        def rows_at(flexion: float, dof: int = dof, g_fn=g_fn) -> np.ndarray:
            control = np.repeat(q[None, :], problem.grid.n_control, axis=0)
            control[:, dof] += flexion
            x = problem.pack(control, np.zeros((6 * n_areas, problem.grid.n_nodes)))
            return np.asarray(g_fn(x, problem.target)).ravel()

        np.testing.assert_allclose(rows_at(0.0), 0.0, atol=1e-12)
        rate = (rows_at(1e-4) - rows_at(-1e-4)) / 2e-4
        assert np.all(np.abs(rate) > 0.5), rate


def test_a_start_on_joint_limits_leaves_the_active_rows_independent(human):
    """The standing knees and elbows sit on their joint limits (0). The static start and the
    start posture fix the first control points of those joints; bounds on them too would be
    dependent active constraints (multipliers growing without bound: the kneel solve
    stalled so). At rest in the standing posture on the task's grid, the start rows, the static
    end rows and the active box bounds together have full row rank."""
    import casadi as ca

    from predyn.envs.tasks import get_task
    from predyn.optim.dynamics import coordinates_from_qpos
    from predyn.optim.problem import PredictiveProblem

    kneel = get_task("kneel")
    problem = PredictiveProblem(human, kneel, np.array(kneel.default_target), SolverConfig())
    q = coordinates_from_qpos(human.standing_qpos(), problem.base)
    nc = problem.grid.n_control
    joint_lo = problem.lbx[nc - 1 : nc * len(q) : nc]  # the last control points keep bounds
    assert np.count_nonzero(np.isclose(q, joint_lo)) >= 4  # knees and elbows at least
    control = np.repeat(q[None, :], nc, axis=0)
    n_wrench = 6 * len(problem.area_names) * problem.grid.n_nodes
    x = problem.pack(control, np.zeros((6 * len(problem.area_names), problem.grid.n_nodes)))
    labels = ("start posture", "static start", "static end")
    g = ca.vertcat(*[c.g for c in problem.constraints if c.label in labels])
    jac_fn = ca.Function("j", [problem.x, problem.p], [ca.jacobian(g, problem.x)])
    jac = np.asarray(ca.DM(jac_fn(x, problem.target)))
    at_bound = np.flatnonzero((np.abs(x - problem.lbx) < 1e-12) | (np.abs(x - problem.ubx) < 1e-12))
    at_bound = at_bound[at_bound < len(x) - n_wrench]  # control points (wrench rows aside)
    assert len(at_bound) > 0
    active = np.vstack([jac, np.eye(len(x))[at_bound]])
    singular = np.linalg.svd(active, compute_uv=False)
    assert singular[-1] > 1e-8 * singular[0], (len(at_bound), singular[-3:])


@pytest.mark.parametrize(
    "task, parts, words",
    [("aim", 2, "not a chain"), ("prone", 4, "has 3 parts"), ("prone", 0, ">= 1")],
)
def test_cli_parts_outside_the_chain_exit_with_a_message(tmp_path, capsys, task, parts, words):
    from predyn.cli import main

    argv = ["solve", task, "--parts", str(parts), "--out", str(tmp_path)]
    if parts < 1:  # argparse refuses it before any solve
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 2
    else:
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())  # nothing was solved or written
