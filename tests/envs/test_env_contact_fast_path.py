"""The per-step contact work (cached facets, warm-started active sets) against fresh solves.

Every step the environment re-partitions the IGE wrench and computes the ten margins through
caches: the margins from a pool of LP facets and warm-started dual simplex, the QPs by the dual
active-set method from the last active set, the decision of feasibility from the margins while
the areas stay put. Here, over 150 and 600 steps of every task (a policy that holds its
posture with noise, and random actions), each step's result is compared with the same problem
solved from scratch, without any cache: the margins by ``scipy.optimize.linprog`` on the
inequality form, the QPs by HiGHS and an exact polish in empty caches (the plain path, no
active-set shortcut), in the original order (wrench-norm QP first, the effort QP when a
feasible partition exists).

The effort QP's regulariser is small (``EFFORT_REGULARIZATION``), so its wrenches are
determined only weakly in the directions that move no joint torque (between the heel and toe
areas of one foot, say): two exact solvers agree on its optimal value, not on every wrench
component. Its optimum is compared by the objective and the joint torques; the wrench-norm QP
(well conditioned) and the least-violation QP by their wrenches.
"""

from __future__ import annotations

import importlib
from collections import OrderedDict

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import predyn  # noqa: F401
from predyn.envs import ENVIRONMENTS
from predyn.envs.contact import repartition, stability_margins
from predyn.envs.contact.repartition import EFFORT_REGULARIZATION

ENV_IDS = [env_id for env_id, _, _ in ENVIRONMENTS]
STEPS = {"hold": 150, "random": 600}
"""Steps per policy: random actions mostly fall, and only some of their steps have a
feasible or re-partitioned contact to check."""
REL = 1e-6
STEPS_POOL = 900
"""Hold steps of the facet-pool test (six episodes: the near ties show up after a few)."""


def _fresh(monkeypatch, call):
    """Run ``call`` with empty re-partition caches and no active-set shortcut, then restore."""
    rp = importlib.import_module("predyn.envs.contact.repartition")
    with monkeypatch.context() as patch:
        patch.setattr(rp, "_CACHE", OrderedDict())
        patch.setattr(rp, "_LAST", [None])
        patch.setattr(rp, "ACTIVE_SET_SHORTCUT", False)
        return call()


def _effort(tau_free, jac, wrenches):
    tau = tau_free - np.einsum("kij,ki->j", jac, wrenches)
    return tau, float(tau @ tau)


def _check_step(env, monkeypatch):
    u = env.unwrapped
    c = u._last_contact
    if not c.areas or c.objective == "zmp_outside":
        return None
    m, d = u.model, u.data
    jac = np.zeros((len(c.areas), 6, m.nv))
    bodies = [int(u.area_bodies[i]) for i in np.flatnonzero(c.active)]
    for k, (area, body) in enumerate(zip(c.areas, bodies, strict=True)):
        mujoco.mj_jac(m, d, jac[k, :3], jac[k, 3:], area.center, body)
    jac = jac[:, :, 6:]
    tau_free = u._tau_free[6:].copy()
    ige, about = c.ige_about, c.about
    wrench_norm = _fresh(monkeypatch, lambda: repartition(ige, about, c.areas, "wrench_norm"))
    assert c.feasible == wrench_norm.feasible
    if not c.feasible:
        assert c.objective == "wrench_norm"
        np.testing.assert_allclose(c.violation, wrench_norm.violation, rtol=REL)
        scale = np.abs(wrench_norm.wrenches).max()
        np.testing.assert_allclose(
            c.wrenches[c.active], wrench_norm.wrenches, rtol=0, atol=REL * scale
        )
        np.testing.assert_allclose(c.margins, -wrench_norm.violation, rtol=REL)
        return "infeasible"
    reference = stability_margins(ige, about, c.areas, backend="linprog").as_array()
    reference[np.isnan(reference)] = -np.inf
    finite = np.isfinite(reference)
    assert np.array_equal(finite, np.isfinite(c.margins))
    assert np.array_equal(reference[~finite], c.margins[~finite])
    np.testing.assert_allclose(c.margins[finite], reference[finite], rtol=REL, atol=REL)
    effort = _fresh(
        monkeypatch,
        lambda: repartition(ige, about, c.areas, tau_free=tau_free, jacobians=jac),
    )
    expected = "effort" if effort.feasible else "wrench_norm"
    assert c.objective == expected
    if expected == "wrench_norm":
        scale = np.abs(wrench_norm.wrenches).max()
        np.testing.assert_allclose(
            c.wrenches[c.active], wrench_norm.wrenches, rtol=0, atol=REL * scale
        )
        return "wrench_norm"
    tau_fast, value_fast = _effort(tau_free, jac, c.wrenches[c.active])
    tau_ref, value_ref = _effort(tau_free, jac, effort.wrenches)
    np.testing.assert_allclose(c.tau, tau_fast, rtol=1e-9, atol=1e-9)
    # The QP minimises sum tau^2 plus the regulariser, which is EFFORT_REGULARIZATION of its
    # size: two optima of it may trade one for the other by that much. So sum tau^2 (the
    # reward's term) agrees to a few times that, the torques to its square root.
    slack = 10.0 * EFFORT_REGULARIZATION
    np.testing.assert_allclose(value_fast, value_ref, rtol=slack)
    np.testing.assert_allclose(tau_fast, tau_ref, rtol=0, atol=np.sqrt(slack * value_ref))
    # A feasible partition: balance and every area's constraints.
    total = np.zeros(6)
    for area, wrench in zip(c.areas, c.wrenches[c.active], strict=True):
        rows = area.constraint_matrix @ area.to_local(wrench)
        assert rows.min() >= -1e-6 * np.abs(ige[:3]).max()
        total[:3] += wrench[:3]
        total[3:] += wrench[3:] + np.cross(area.center - about, wrench[:3])
    np.testing.assert_allclose(total, -ige, atol=1e-5 * np.abs(ige).max())
    return "effort"


def _hold_action(env, rng, noise):
    u = env.unwrapped
    q = u.data.qpos[7:]
    a = 2.0 * (q - u.target_lower) / (u.target_upper - u.target_lower) - 1.0
    return np.clip(a + rng.normal(0.0, noise, a.shape), -1, 1).astype(np.float32)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("policy", ["hold", "random"])
def test_contact_results_equal_fresh_solves(env_id, policy, monkeypatch):
    env = gym.make(env_id)
    env.reset(seed=3)
    env.action_space.seed(3)
    rng = np.random.default_rng(3)
    seen: dict[str, int] = {}
    for _ in range(STEPS[policy]):
        if policy == "hold":
            action = _hold_action(env, rng, 0.01)
        else:
            action = env.action_space.sample()
        _, _, terminated, truncated, _ = env.step(action)
        kind = _check_step(env, monkeypatch)
        if kind is not None:
            seen[kind] = seen.get(kind, 0) + 1
        if terminated or truncated:
            env.reset()
    env.close()
    assert sum(seen.values()) >= 10, seen
    if policy == "hold":
        # Held upright, the prone avatar can balance on its contacts only while its feet are
        # flat (stage (a)); from stage (b) the balls of the feet alone cannot carry a standing
        # body, so fewer of its steps reach the effort QP.
        least = 10 if env_id == "predyn/Prone-v0" else 50
        assert seen.get("effort", 0) >= least, seen


def test_a_stored_facet_that_is_optimal_settles_its_margin_without_pivots(monkeypatch):
    """A stored facet is valid only to the dual tolerance, so a nearly parallel one (the sole
    and toe areas of a foot give many) can bound a margin slightly below its optimum: the
    pool must still try the facet that attains it, not pivot back to a facet it holds."""
    margins = importlib.import_module("predyn.envs.contact.margins")
    counts = {"new": 0, "known": 0}
    add = margins._MarginLP._add_facet

    def counted(self, k, basis, binv):
        key = tuple(sorted(basis[:5].tolist()))
        counts["known" if key in self.facet_keys else "new"] += 1
        return add(self, k, basis, binv)

    monkeypatch.setattr(margins._MarginLP, "_add_facet", counted)
    env = gym.make("predyn/Aim-v0")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(STEPS_POOL):
        _, _, terminated, truncated, _ = env.step(_hold_action(env, rng, 0.01))
        if terminated or truncated:
            env.reset()
    env.close()
    assert counts["new"] > 20, counts
    assert counts["known"] <= 0.02 * counts["new"], counts


def test_support_polygon_equals_the_convex_hull_of_the_corners():
    """The ZMP pre-test's polygon (monotone chain) against scipy's Qhull on random rotated
    rectangles: the same facets, so the same inside/outside verdict for any point."""
    from scipy.spatial import ConvexHull

    from predyn.envs.base_env import _support_polygon
    from predyn.envs.contact import ContactArea

    rng = np.random.default_rng(12)
    for _ in range(100):
        areas = []
        for _ in range(int(rng.integers(1, 6))):
            turn = rng.uniform(0.0, 2.0 * np.pi)
            areas.append(
                ContactArea.rectangle(
                    (*rng.normal(size=2), 0.0),
                    (rng.uniform(0.05, 0.3), rng.uniform(0.05, 0.2)),
                    axis=(np.cos(turn), np.sin(turn), 0.0),
                )
            )
        normals, offsets = _support_polygon(areas)
        corners = np.concatenate([a.world_vertices()[:, :2] for a in areas])
        hull = ConvexHull(corners)
        assert len(normals) == len(hull.equations)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
        for point in rng.normal(size=(50, 2)) * 1.5:
            inside = bool((hull.equations[:, :2] @ point + hull.equations[:, 2]).max() <= 0.0)
            assert inside == bool((normals @ point - offsets).max() <= 0.0)


@pytest.mark.slow
def test_long_mixed_runs_raise_no_floating_point_warnings():
    """The solvers' caches are shared by every environment of a process: the aim task's facet
    pools, then the kneel task's, over thousands of steps. A basis inverse that loses its
    accuracy after many pivots must hand the LP to HiGHS, not divide by a zero pivot."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for env_id, policy in [
            ("predyn/Aim-v0", "hold"),
            ("predyn/Aim-v0", "random"),
            ("predyn/Kneel-v0", "hold"),
        ]:
            env = gym.make(env_id)
            env.reset(seed=0)
            env.action_space.seed(0)
            rng = np.random.default_rng(0)
            for _ in range(20):
                env.step(env.action_space.sample())
            env.reset(seed=0)
            for _ in range(2000):
                if policy == "hold":
                    action = _hold_action(env, rng, 0.01)
                else:
                    action = env.action_space.sample()
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    env.reset()
            env.close()
