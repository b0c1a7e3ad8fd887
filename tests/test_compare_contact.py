"""ZMP-method wrenches against their NCM re-partition (seed ch. 9) on a coarse standing aim."""

import copy
import json
from dataclasses import replace

import numpy as np
import pytest
from helpers import pinocchio_torques

from predyn.envs.contact import (
    friction_constraint,
    ncm_constraint,
    repartition,
    shift_wrench,
    torsion_constraint,
)
from predyn.envs.human.model import HumanModel
from predyn.optim.compare_contact import (
    NotZMPMethod,
    compare_contact,
    compare_task,
    torque_excess,
    torque_map,
    with_wrenches,
    write_comparison,
)
from predyn.optim.dynamics import N_BASE, euler_rate_matrix
from predyn.optim.export import mujoco_velocities, world_areas

COARSE = {"n_nodes": 5, "n_control": 4, "max_iter": 1500}  # as tests/test_solver.py


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def compared(human, tmp_path_factory):
    from predyn.optim.problem import SolverConfig

    out = tmp_path_factory.mktemp("compare_contact")
    comparison = compare_task(
        "aim", human, out=out, progress=lambda _: None, config=SolverConfig(**COARSE)
    )
    problem, solution = comparison.segments[0]
    return comparison, problem, solution, out


def _on_ground_nodes(comparison):
    return [k for k in range(len(comparison.times)) if comparison.on_ground[k].any()]


@pytest.mark.slow
def test_zmp_wrenches_and_torques_are_the_solutions(compared):
    comparison, problem, solution, _ = compared
    assert solution.success and problem.config.contact == "zmp"
    on = comparison.on_ground
    np.testing.assert_array_equal(on, solution.active)
    np.testing.assert_allclose(comparison.zmp_wrenches[on], solution.wrenches[on], atol=1e-9)
    assert np.all(np.isnan(comparison.zmp_wrenches[~on]))
    _, scaled = problem.unpack(solution.x)
    local = scaled.T.reshape(len(solution.times), -1, 6) * problem.wrench_scale
    np.testing.assert_allclose(comparison.zmp_local[on], local[on], atol=1e-6)
    np.testing.assert_allclose(comparison.tau_before, solution.tau, atol=1e-9)
    assert comparison.effort_before == pytest.approx(solution.effort, rel=1e-12)


@pytest.mark.slow
def test_zmp_wrenches_break_ncm_and_the_checks_say_so(compared):
    """Corollary 8.1: the uniform partition puts every NCM point at the ZMP, so at most one
    foot's areas can be NCM-feasible; the recorded distances are those of ncm_constraint."""
    comparison, problem, solution, _ = compared
    checks = comparison.zmp_checks
    for k in _on_ground_nodes(comparison):
        areas = world_areas(problem, solution.qpos[k])
        for a in np.flatnonzero(comparison.on_ground[k]):
            ncm = ncm_constraint(areas[a], solution.wrenches[k, a])
            assert checks.ncm_distance_m[k, a] == pytest.approx(ncm.signed_distance, abs=1e-9)
            assert checks.ncm_outside_m[k, a] == pytest.approx(max(0.0, -ncm.signed_distance))
            assert checks.ncm[k, a] == (ncm.signed_distance >= -1e-6)
            assert checks.marked[k, a, 3:5].any() != checks.ncm[k, a]
        assert not (checks.ncm[k, :2].any() and checks.ncm[k, 2:].any())  # left, right foot
    assert np.sum(comparison.on_ground & ~checks.ncm) > 0


@pytest.mark.slow
def test_repartition_keeps_the_total_ground_reaction(compared):
    comparison, problem, solution, _ = compared
    assert comparison.feasible.any()
    for k in _on_ground_nodes(comparison):
        if not comparison.feasible[k]:
            continue
        areas = world_areas(problem, solution.qpos[k])
        on = np.flatnonzero(comparison.on_ground[k])
        about = np.zeros(3)  # a common point other than the CoM the comparison uses
        before = sum(
            shift_wrench(comparison.zmp_wrenches[k, a], areas[a].center, about) for a in on
        )
        after = sum(
            shift_wrench(comparison.repartitioned_wrenches[k, a], areas[a].center, about)
            for a in on
        )
        scale = np.linalg.norm(before[:3])
        np.testing.assert_allclose(after[:3], before[:3], rtol=0, atol=1e-6 * scale)
        lever = 1.0  # m: moments relative to the force scale times a 1 m lever
        np.testing.assert_allclose(after[3:], before[3:], rtol=0, atol=1e-6 * scale * lever)
        np.testing.assert_allclose(
            comparison.ige_wrench[k],
            -shift_wrench(before, about, comparison.com[k]),
            atol=1e-9 * scale,
        )


@pytest.mark.slow
def test_feasible_repartitions_meet_ncm_friction_and_linear_torsion(compared):
    """Checked with the envs.contact functions on MuJoCo-placed areas, not the QP's flag."""
    comparison, problem, solution, _ = compared
    for k in _on_ground_nodes(comparison):
        if not comparison.feasible[k]:
            continue
        areas = world_areas(problem, solution.qpos[k])
        for a in np.flatnonzero(comparison.on_ground[k]):
            w = comparison.repartitioned_wrenches[k, a]
            assert ncm_constraint(areas[a], w, tol=1e-7).satisfied, (k, a)
            friction = friction_constraint(areas[a], w, tol=1e-6)
            assert friction.cone_satisfied and friction.pyramid_satisfied, (k, a)
            assert friction.ratio <= problem.config.mu + 1e-9
            assert torsion_constraint(areas[a], w, tol=1e-6).linear_satisfied, (k, a)
    checks = comparison.repartitioned_checks
    on = comparison.on_ground & comparison.feasible[:, None]
    assert np.all(checks.ncm[on] & checks.friction[on] & checks.torsion_linear[on])


def _written_back(problem, solution, comparison):
    """The solution's decision vector with the re-partitioned wrenches, scaled local."""
    control, scaled = problem.unpack(solution.x)
    scaled = np.zeros_like(scaled)
    for k in range(len(solution.times)):
        areas = world_areas(problem, solution.qpos[k])
        for a in np.flatnonzero(comparison.on_ground[k]):
            local = areas[a].to_local(comparison.repartitioned_wrenches[k, a])
            scaled[6 * a : 6 * a + 6, k] = local / problem.wrench_scale
    return problem.pack(control, scaled)  # support weights reset: torques do not use them


@pytest.mark.slow
def test_after_torques_are_the_problems_dynamics(compared):
    comparison, problem, solution, _ = compared
    x_new = _written_back(problem, solution, comparison)
    tau = np.asarray(problem.tau_fn(x_new)).T
    scale = np.abs(comparison.tau_before).max()
    np.testing.assert_allclose(comparison.tau_after, tau, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(
        np.asarray(problem.tau_fn(comparison.x_after[0])).T, tau, rtol=0, atol=1e-9 * scale
    )
    world = np.asarray(problem.wrench_fn(x_new)).T.reshape(comparison.zmp_wrenches.shape)
    on = comparison.on_ground
    np.testing.assert_allclose(
        world[on], comparison.repartitioned_wrenches[on], atol=1e-9 * problem.weight
    )
    # Same total wrench: the base stays balanced (as balanced as the ZMP solve left it).
    feasible = comparison.feasible
    assert np.max(np.abs(comparison.tau_after[feasible, :N_BASE])) < 1e-5 * problem.weight
    assert comparison.sum_sq_after == pytest.approx(np.sum(tau[:, N_BASE:] ** 2, axis=1))


@pytest.mark.slow
def test_after_torques_match_pinocchio(human, compared):
    """Pinocchio's rnea with the re-partitioned wrenches as external forces, at one node."""
    comparison, problem, solution, _ = compared
    k = _on_ground_nodes(comparison)[len(_on_ground_nodes(comparison)) // 2]
    q, qd, qdd, qpos = solution.q[k], solution.qd[k], solution.qdd[k], solution.qpos[k]
    qvel, qacc = mujoco_velocities(q, qd, qdd)
    on = comparison.on_ground[k]
    wrenches = comparison.repartitioned_wrenches[k]
    tau_mj = pinocchio_torques(human, problem, qpos, qvel, qacc, on, wrenches)
    tau = tau_mj.copy()
    tau[3:6] = euler_rate_matrix(q[3:6]).T @ tau_mj[3:6]  # onto the Euler-rate coordinates
    scale = np.abs(tau).max()
    np.testing.assert_allclose(comparison.tau_after[k], tau, rtol=0, atol=1e-8 * scale)


@pytest.mark.slow
def test_effort_objective_beats_another_feasible_partition(compared):
    """At each feasible node the re-partition minimises the sum of squared joint torques:
    the wrench-norm re-partition of the same total is feasible too and costs no less."""
    comparison, problem, solution, _ = compared
    tau_free, derivative = torque_map(problem, solution.x)
    for k in _on_ground_nodes(comparison):
        if not comparison.feasible[k]:
            continue
        areas = world_areas(problem, solution.qpos[k])
        on = np.flatnonzero(comparison.on_ground[k])
        other = repartition(
            comparison.ige_wrench[k], comparison.com[k], [areas[a] for a in on], "wrench_norm"
        )
        assert other.feasible
        tau = tau_free[k].copy()
        for i, a in enumerate(on):
            scaled = areas[a].to_local(other.wrenches[i]) / problem.wrench_scale
            tau += derivative[k, a] @ scaled
        assert np.max(np.abs(tau[:N_BASE])) < 1e-5 * problem.weight  # balanced as well
        alternative = np.sum(tau[N_BASE:] ** 2)
        assert comparison.sum_sq_after[k] <= alternative * (1 + 1e-6) + 1e-9
    assert comparison.effort_ratio == pytest.approx(
        comparison.effort_before / comparison.effort_after
    )
    assert comparison.effort_after == pytest.approx(comparison.weights @ comparison.sum_sq_after)


@pytest.mark.slow
def test_torque_map_is_the_affine_torque(compared):
    _, problem, solution, _ = compared
    tau_free, derivative = torque_map(problem, solution.x)
    _, scaled = problem.unpack(solution.x)
    n_areas = len(problem.area_names)
    rebuilt = tau_free + np.einsum(
        "kanj,kaj->kn", derivative, scaled.T.reshape(len(solution.times), n_areas, 6)
    )
    np.testing.assert_allclose(
        rebuilt, solution.tau, rtol=0, atol=1e-8 * np.abs(solution.tau).max()
    )
    zero = with_wrenches(problem, solution.x, np.zeros_like(scaled))
    np.testing.assert_allclose(np.asarray(problem.tau_fn(zero)).T, tau_free)


@pytest.mark.slow
def test_nodes_without_a_feasible_repartition_are_flagged(compared, tmp_path):
    """With the right toe alone on the ground at one node, its ZMP-method wrench (NCM point
    at the ZMP, far outside the toe) is the whole reaction: no feasible re-partition exists;
    the node is flagged with the least-violating wrench, which still meets the toe's own
    constraints and misses the balance by the reported violation."""
    _, problem, solution, _ = compared
    lone = copy.copy(problem)
    lone.active = problem.active.copy()
    toe = problem.area_names.index("right_toe")
    lone.active[2] = False
    lone.active[2, toe] = True
    comparison = compare_contact([(lone, solution)])
    assert not comparison.feasible[2] and comparison.feasible[[0, 1, 3, 4]].all()
    assert comparison.violation_n[2] > 1.0 and np.all(comparison.violation_n[[0, 1, 3, 4]] == 0)
    assert not comparison.zmp_checks.ncm[2, toe]
    area = world_areas(problem, solution.qpos[2])[toe]
    w = comparison.repartitioned_wrenches[2, toe]
    assert ncm_constraint(area, w, tol=1e-7).satisfied
    assert friction_constraint(area, w, tol=1e-6).pyramid_satisfied
    # Repartition.violation: sqrt(|dF|^2 + |dM_com / L|^2) of w + ige (ige = minus the ZMP
    # wrench), L = 0.1 m for one area.
    residual = shift_wrench(w - comparison.zmp_wrenches[2, toe], area.center, comparison.com[2])
    expected = np.hypot(np.linalg.norm(residual[:3]), np.linalg.norm(residual[3:]) / 0.1)
    assert comparison.violation_n[2] == pytest.approx(expected, rel=1e-6)
    paths = write_comparison(comparison, tmp_path)
    data = json.loads(paths["comparison"].read_text())
    assert data["infeasible_nodes"] == [2]
    assert "No feasible re-partition exists at 1 node" in paths["report"].read_text()


@pytest.mark.slow
def test_segments_follow_each_other(compared):
    comparison, problem, solution, _ = compared
    twice = compare_contact([(problem, solution), (problem, solution)])
    n = len(solution.times)
    np.testing.assert_allclose(twice.times[n:], solution.times + problem.grid.duration)
    np.testing.assert_array_equal(twice.segment, np.repeat([0, 1], n))
    assert twice.effort_before == pytest.approx(2 * comparison.effort_before)
    assert twice.effort_ratio == pytest.approx(comparison.effort_ratio, rel=1e-9)
    np.testing.assert_allclose(twice.tau_after[n:], comparison.tau_after, atol=1e-9)


@pytest.mark.slow
def test_written_files(compared):
    comparison, _, _, out = compared
    for name in (
        "comparison.json",
        "comparison.md",
        "contact_comparison_areas.png",
        "contact_comparison_torques.png",
    ):
        assert (out / name).stat().st_size > 500, name
    assert (out / "zmp" / "report.json").exists()  # the solve's own outputs
    data = json.loads((out / "comparison.json").read_text())
    for key in (
        "segments",
        "area_names",
        "times",
        "on_ground",
        "ige_wrench",
        "zmp",
        "repartitioned",
        "infeasible_nodes",
        "tau_before",
        "tau_after",
        "sum_sq_torque_before",
        "sum_sq_torque_after",
        "effort_before",
        "effort_after",
        "effort_ratio",
    ):
        assert key in data, key
    for method in ("zmp", "repartitioned"):
        assert {"wrenches", "local", "checks", "violations"} <= set(data[method])
        assert {"ncm", "ncm_outside_m", "friction", "torsion", "marked"} <= set(
            data[method]["checks"]
        )
    assert data["effort_ratio"] == pytest.approx(comparison.effort_ratio)
    assert data["zmp"]["violations"]["ncm"] == int(
        np.sum(comparison.on_ground & ~comparison.zmp_checks.ncm)
    )
    np.testing.assert_allclose(
        np.array(data["repartitioned"]["wrenches"], dtype=float)[comparison.on_ground],
        comparison.repartitioned_wrenches[comparison.on_ground],
    )
    report = (out / "comparison.md").read_text()
    assert "tables 9.4-9.5" in report and "tables 9.9-9.10" in report
    assert f"{comparison.effort_ratio:.3g}" in report and "**" in report


@pytest.mark.slow
def test_the_zmp_solve_has_no_torque_limits_and_the_torques_beyond_them_are_counted(compared):
    comparison, problem, _, out = compared
    assert not problem.config.torque_limits
    labels = [c.label for c in problem.constraints]
    assert not any(label.startswith("torque limits") for label in labels)
    assert any(label.startswith("base equilibrium") for label in labels)
    lower, upper = problem.human.mj_model.actuator_ctrlrange.T
    # Torques five times larger break some limits: counted as one by one.
    scaled = comparison._replace(tau_before=5.0 * comparison.tau_before)
    for c, after in ((comparison, False), (comparison, True), (scaled, False)):
        tau = (c.tau_after if after else c.tau_before)[:, N_BASE:]
        beyond = [
            (k, j, max(tau[k, j] - upper[j], lower[j] - tau[k, j]))
            for k in range(tau.shape[0])
            for j in range(tau.shape[1])
            if tau[k, j] > upper[j] + 1e-6 or tau[k, j] < lower[j] - 1e-6
        ]
        excess = torque_excess(c, after)
        assert excess["pairs"] == len(beyond)
        assert excess["nodes"] == len({k for k, _, _ in beyond})
        if beyond:
            assert excess["largest_nm"] == pytest.approx(max(e for _, _, e in beyond))
    assert torque_excess(scaled, after=False)["pairs"] > 0
    data = json.loads((out / "comparison.json").read_text())
    assert data["torques_beyond_limits"]["after"] == torque_excess(comparison, after=True)
    assert "beyond the model's limits" in (out / "comparison.md").read_text()


@pytest.mark.slow
def test_ncm_method_solutions_are_refused(compared):
    _, problem, solution, _ = compared
    ncm = copy.copy(problem)
    ncm.config = replace(problem.config, contact="ncm")
    with pytest.raises(NotZMPMethod, match="contact='ncm'"):
        compare_contact([(ncm, solution)])
    with pytest.raises(ValueError, match="at least one"):
        compare_contact([])
