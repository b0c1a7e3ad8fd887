import importlib

import numpy as np
import pytest
from contact_brute import seeds
from hypothesis import given, settings

from predyn.envs.contact import (
    ContactArea,
    clear_cache,
    friction_constraint,
    ncm_constraint,
    repartition,
    shift_wrench,
)
from predyn.envs.contact.ncm import linear_constraints_satisfied

G = 9.81


def _stance(n=4):
    """Feet, a knee and a hand on the ground, as in kneeling."""
    return [
        ContactArea.rectangle((0.0, 0.12, 0.0), (0.25, 0.1), mu=0.8, name="left_foot"),
        ContactArea.rectangle((0.45, -0.12, 0.0), (0.25, 0.1), mu=0.8, name="right_foot"),
        ContactArea.rectangle((0.25, -0.15, 0.0), (0.12, 0.1), mu=0.6, name="knee"),
        ContactArea.rectangle((0.55, 0.25, 0.0), (0.1, 0.08), mu=0.7, name="hand"),
    ][:n]


def _total(areas, wrenches, about):
    return sum(shift_wrench(w, a.center, about) for a, w in zip(areas, wrenches, strict=True))


@pytest.mark.parametrize("objective", ["wrench_norm", "com_aligned"])
def test_repartition_balances_and_satisfies_every_area(objective):
    areas = _stance()
    com = np.array([0.3, 0.0, 0.8])
    ige = np.array([15.0, -10.0, -80 * G, 12.0, -20.0, 3.0])
    res = repartition(ige, com, areas, objective, com=com)
    assert res.feasible and res.violation == 0.0
    np.testing.assert_allclose(_total(areas, res.wrenches, com), -ige, atol=1e-2)
    np.testing.assert_allclose(res.residual, 0.0, atol=1e-2)
    for area, w in zip(areas, res.wrenches, strict=True):
        assert ncm_constraint(area, w, tol=5e-5).satisfied
        assert friction_constraint(area, w, tol=1e-3).cone_satisfied
        assert linear_constraints_satisfied(area, w, tol=1e-5)


def test_infeasible_input_reports_least_violation():
    areas = _stance(2)
    com = np.array([0.2, 0.0, 1.0])
    ige = np.array([0.0, 0.0, -700.0, 0.0, 900.0, 0.0])  # CoP 1.3 m behind: impossible
    res = repartition(ige, com, areas)
    assert not res.feasible
    assert res.violation > 1.0
    assert np.all(np.isfinite(res.wrenches))
    for area, w in zip(areas, res.wrenches, strict=True):
        assert linear_constraints_satisfied(area, w, tol=1e-5)
    # The least-violating solution is no worse than the trivial all-zero partition.
    zero_violation = np.sqrt(700.0**2 + (900.0 / res.length_scale) ** 2)
    assert res.violation < zero_violation
    # Lifting the feet (pulling) is infeasible too: F3 must stay >= 0.
    pull = repartition(np.array([0, 0, 100.0, 0, 0, 0]), com, areas)
    assert not pull.feasible and pull.violation > 50.0


def test_infeasible_violation_is_minimal_against_random_feasible_sets():
    areas = _stance(2)
    com = np.array([0.2, 0.0, 1.0])
    ige = np.array([300.0, 0.0, -700.0, 0.0, 300.0, 0.0])
    res = repartition(ige, com, areas)
    assert not res.feasible
    rng = np.random.default_rng(0)
    for _ in range(200):
        trial = []
        for area in areas:
            lam = rng.dirichlet(np.ones(4))
            v = lam @ area.vertices
            f3 = rng.uniform(0, 700)
            t = rng.uniform(-1, 1, 2) * 0.7 * f3
            trial.append(area.to_world([t[0], t[1], f3, v[1] * f3, -v[0] * f3, 0.0]))
        r = _total(areas, trial, com) + ige
        viol = np.sqrt(r[:3] @ r[:3] + (r[3:] @ r[3:]) / res.length_scale**2)
        assert res.violation <= viol + 1e-6


@settings(max_examples=20, deadline=None)
@given(seeds)
def test_warm_start_gives_the_cold_answer(seed):
    rng = np.random.default_rng(seed)
    areas = _stance()
    com = np.array([0.3, 0.0, 0.8])
    base = np.array([15.0, -10.0, -80 * G, 12.0, -20.0, 3.0])
    steps = [base + rng.normal(size=6) * [20, 20, 40, 15, 15, 3] for _ in range(8)]
    warm = [repartition(s, com, areas) for s in steps]
    cold = []
    for s in steps:
        clear_cache()
        cold.append(repartition(s, com, areas))
    for w, c in zip(warm, cold, strict=True):
        assert w.feasible == c.feasible
        np.testing.assert_allclose(w.wrenches, c.wrenches, atol=2e-2 * max(1.0, w.violation))


def test_warm_start_follows_moving_areas():
    com = np.array([0.3, 0.0, 0.8])
    ige = np.array([15.0, -10.0, -80 * G, 12.0, -20.0, 3.0])
    for shift in np.linspace(0, 0.1, 5):
        areas = [
            ContactArea.rectangle((shift, 0.12, 0.0), (0.25, 0.1)),
            ContactArea.rectangle((0.45 + shift, -0.12, 0.0), (0.25, 0.1)),
        ]
        res = repartition(ige, com + [shift, 0, 0], areas)
        clear_cache()
        cold = repartition(ige, com + [shift, 0, 0], areas)
        np.testing.assert_allclose(res.wrenches, cold.wrenches, atol=2e-2)
        np.testing.assert_allclose(
            _total(areas, res.wrenches, com + [shift, 0, 0]), -ige, atol=1e-2
        )


def _effort(tau_free, jacobians, wrenches):
    tau = tau_free - sum(j.T @ w for j, w in zip(jacobians, wrenches, strict=True))
    return float(tau @ tau)


def test_effort_sign_convention_recovers_the_generating_wrenches():
    """tau = tau_free - sum J_i^T w_i: if tau_free = sum J_i^T w*_i with w* feasible and the
    Jacobians have full column rank, minimal effort (zero) is reached only at w*."""
    rng = np.random.default_rng(3)
    areas = _stance(2)
    com = np.array([0.2, 0.0, 0.9])
    target = np.array(
        [
            areas[0].to_world([10.0, 5.0, 300.0, 300 * 0.02, -300 * 0.03, 0.5]),
            areas[1].to_world([-5.0, 8.0, 400.0, -400 * 0.01, 400 * 0.05, -0.3]),
        ]
    )
    ige = -_total(areas, target, com)
    nv = 14
    jacobians = rng.normal(size=(2, 6, nv))
    tau_free = sum(j.T @ w for j, w in zip(jacobians, target, strict=True))
    res = repartition(ige, com, areas, tau_free=tau_free, jacobians=jacobians)
    assert res.objective == "effort" and res.feasible
    np.testing.assert_allclose(res.wrenches, target, atol=0.05)


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_each_objective_minimises_its_own_cost(seed):
    rng = np.random.default_rng(seed)
    areas = _stance(3)
    com = np.array([0.3, 0.0, 0.8])
    ige = np.array([15.0, -10.0, -80 * G, 12.0, -20.0, 3.0]) + rng.normal(size=6) * 10
    nv = 10
    jac = rng.normal(size=(3, 6, nv)) * 0.3
    tau_free = rng.normal(size=nv) * 50
    eff = repartition(ige, com, areas, "effort", tau_free=tau_free, jacobians=jac)
    wn = repartition(ige, com, areas, "wrench_norm")
    ca = repartition(ige, com, areas, "com_aligned", com=com)
    assert eff.feasible and wn.feasible and ca.feasible
    assert (
        _effort(tau_free, jac, eff.wrenches)
        <= _effort(tau_free, jac, wn.wrenches) * (1 + 1e-4) + 1e-6
    )
    assert (
        _effort(tau_free, jac, eff.wrenches)
        <= _effort(tau_free, jac, ca.wrenches) * (1 + 1e-4) + 1e-6
    )

    def norm_cost(ws):
        return sum(
            w[:3] @ w[:3] + (w[3:] @ w[3:]) / a.gyration_radius**2
            for a, w in zip(areas, ws, strict=True)
        )

    assert norm_cost(wn.wrenches) <= norm_cost(eff.wrenches) * (1 + 1e-4)
    assert norm_cost(wn.wrenches) <= norm_cost(ca.wrenches) * (1 + 1e-4)


def test_com_aligned_forces_point_at_the_com_when_possible():
    areas = [
        ContactArea.rectangle((-0.2, 0.1, 0.0), (0.25, 0.1)),
        ContactArea.rectangle((0.3, -0.15, 0.0), (0.25, 0.1)),
    ]
    com = np.array([0.0, 0.0, 1.0])  # its projection is on the line through the centres
    res = repartition([0, 0, -700.0, 0, 0, 0], com, areas, "com_aligned", com=com)
    assert res.feasible
    for area, w in zip(areas, res.wrenches, strict=True):
        d = (com - area.center) / np.linalg.norm(com - area.center)
        perp = w[:3] - (w[:3] @ d) * d
        assert np.linalg.norm(perp) < 1e-2 * np.linalg.norm(w[:3])
        assert w[:3] @ d > 0


def test_bad_arguments():
    areas = _stance(2)
    with pytest.raises(ValueError, match="objective"):
        repartition(np.zeros(6), np.zeros(3), areas, "nope")
    with pytest.raises(ValueError, match="com"):
        repartition(np.zeros(6), np.zeros(3), areas, "com_aligned")
    with pytest.raises(ValueError, match="tau_free"):
        repartition(np.zeros(6), np.zeros(3), areas, "effort")
    with pytest.raises(ValueError, match="shape"):
        repartition(
            np.zeros(6), np.zeros(3), areas, tau_free=np.zeros(5), jacobians=np.zeros((1, 6, 5))
        )
    with pytest.raises(ValueError, match="at least one"):
        repartition(np.zeros(6), np.zeros(3), [])


def test_active_set_shortcut_agrees_with_osqp_along_a_trajectory(monkeypatch):
    rp = importlib.import_module("predyn.envs.contact.repartition")  # the module, not the function

    areas = _stance()
    com = np.array([0.3, 0.0, 0.8])
    t = np.linspace(0, 1, 60)
    traj = np.column_stack(
        [20 * np.sin(3 * t), 10 * np.cos(2 * t), -785 - 50 * np.sin(5 * t)]
        + [30 * np.sin(4 * t), 40 * np.cos(3 * t), 5 * np.sin(t)]
    )
    fast = [repartition(w, com, areas) for w in traj]
    assert sum(r.status == "ACTIVE_SET" for r in fast) > len(traj) // 2
    monkeypatch.setattr(rp, "ACTIVE_SET_SHORTCUT", False)
    clear_cache()
    plain = [repartition(w, com, areas) for w in traj]
    assert all(r.status != "ACTIVE_SET" for r in plain)
    for a, b in zip(fast, plain, strict=True):
        assert a.feasible and b.feasible
        np.testing.assert_allclose(a.wrenches, b.wrenches, atol=2e-2)
        np.testing.assert_allclose(a.residual, 0.0, atol=1e-3)


@pytest.mark.parametrize("use_daqp", [True, False], ids=["daqp", "range_space"])
def test_dual_active_set_method_agrees_with_highs_on_noisy_effort_problems(monkeypatch, use_daqp):
    """The effort QP changes every step (its Hessian with the posture): the dual active-set
    method (DAQP, or the range-space method from the last active set) must reach HiGHS's
    optimum (objective value; the wrenches only to the regulariser's weak hold on them) and
    feasibility verdict."""
    rp = importlib.import_module("predyn.envs.contact.repartition")
    monkeypatch.setattr(rp, "USE_DAQP", use_daqp)
    clear_cache()
    rng = np.random.default_rng(11)
    areas = _stance()
    com = np.array([0.3, 0.0, 0.8])
    base_jac = rng.normal(size=(len(areas), 6, 12))
    problems = []
    for _ in range(40):
        jac = base_jac + 0.05 * rng.normal(size=base_jac.shape)
        tau_free = rng.normal(size=12) * 20
        ige = np.array([15.0, -10.0, -80 * G, 12.0, -20.0, 3.0]) + rng.normal(size=6) * 20
        problems.append((ige, tau_free, jac))
    fast = [repartition(i, com, areas, tau_free=t, jacobians=j) for i, t, j in problems]
    assert sum(r.status == "ACTIVE_SET" for r in fast) > len(problems) // 2
    monkeypatch.setattr(rp, "ACTIVE_SET_SHORTCUT", False)
    clear_cache()
    plain = [repartition(i, com, areas, tau_free=t, jacobians=j) for i, t, j in problems]
    for (ige, tau_free, jac), a, b in zip(problems, fast, plain, strict=True):
        assert a.feasible == b.feasible
        ea, eb = _effort(tau_free, jac, a.wrenches), _effort(tau_free, jac, b.wrenches)
        assert ea == pytest.approx(eb, rel=1e-5)
        np.testing.assert_allclose(_total(areas, a.wrenches, com), -ige, atol=1e-3)


@pytest.mark.parametrize("use_daqp", [True, False], ids=["daqp", "range_space"])
def test_infeasible_answers_equal_the_plain_path(monkeypatch, use_daqp):
    """Proven infeasible by the least-violation QP's multipliers (Farkas) instead of HiGHS:
    the same least-violating wrenches and violation as the plain path."""
    rp = importlib.import_module("predyn.envs.contact.repartition")
    monkeypatch.setattr(rp, "USE_DAQP", use_daqp)
    clear_cache()
    areas = _stance(3)
    com = np.array([0.2, 0.0, 1.0])
    rng = np.random.default_rng(5)
    cases = [np.array([0.0, 0.0, -700.0, 0.0, 900.0, 0.0])]
    cases += [np.array([300.0, 0.0, -700.0, 0.0, 300.0, 0.0]) + rng.normal(size=6) * 30]
    cases += [np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0])]
    fast = [repartition(c, com, areas) for c in cases]
    monkeypatch.setattr(rp, "ACTIVE_SET_SHORTCUT", False)
    clear_cache()
    plain = [repartition(c, com, areas) for c in cases]
    for a, b in zip(fast, plain, strict=True):
        assert not a.feasible and not b.feasible
        assert a.violation == pytest.approx(b.violation, rel=1e-6)
        scale = np.abs(b.wrenches).max() + 1.0
        np.testing.assert_allclose(a.wrenches, b.wrenches, atol=1e-5 * scale)


def test_violation_does_not_depend_on_the_cache_history():
    """The least violation weighs moments by the areas' length scale as they are, not as they
    were when the cached problem was built."""
    com = np.array([0.2, 0.0, 1.0])
    ige = np.array([0.0, 0.0, -700.0, 0.0, 900.0, 0.0])
    far = [ContactArea.rectangle((x, 0.3 * x, 0.0), (0.25, 0.1)) for x in (0.0, 1.0)]
    near = [ContactArea.rectangle((x, 0.3 * x, 0.0), (0.25, 0.1)) for x in (0.0, 0.3)]
    clear_cache()
    repartition(ige, com, far)  # the cached structure gets the far areas' length scale
    warm = repartition(ige, com, near)
    clear_cache()
    cold = repartition(ige, com, near)
    assert warm.violation == pytest.approx(cold.violation, rel=1e-9)
    assert warm.length_scale == pytest.approx(cold.length_scale)
