"""The base's equilibrium, the torque limits and the ground between the nodes
(``SolverConfig.interval_points``), against Pinocchio's inverse dynamics and MuJoCo's sites at
those times; the lifted sites' clearance (``SolverConfig.swing_clearance_m``); and the
reference's wrenches between the nodes."""

import numpy as np
import pytest
from helpers import (
    mujoco_kinematics,
    pinocchio_torques,
    rows_by_label,
    shaken_motion,
    solution_at,
)

from predyn.envs.human.contact_areas import GROUND_SITES
from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import KNEEL
from predyn.optim.dynamics import N_BASE, euler_rate_matrix, qpos_from_coordinates
from predyn.optim.export import contact_figures, dense_motion, mujoco_velocities, world_areas
from predyn.optim.problem import PredictiveProblem, SolverConfig

GRID = {"n_nodes": 8, "n_control": 8}
CLEARANCE_M = 0.02


@pytest.fixture(scope="module")
def human():
    return HumanModel()


@pytest.fixture(scope="module")
def kneel(human):
    config = SolverConfig(
        **GRID, interval_points=2, interval_contact=True, swing_clearance_m=CLEARANCE_M
    )
    return PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), config)


def _held(problem, k):
    """The ground sites an area down at node ``k`` holds: a knee's own site, or a corner of
    a foot on a flat area of the same body, within 1 mm of its plane (MuJoCo's sites)."""
    m, areas = problem.human.mj_model, {a.name: a for a in problem.body_areas}
    held = set()
    for name in GROUND_SITES:
        site = m.site(name)
        for a in np.flatnonzero(problem.active[k]):
            area = areas[problem.area_names[a]]
            in_plane = abs(float(area.e3 @ (site.pos - area.center))) < 1e-3
            if area.name == name or (m.body(area.body).id == site.bodyid[0] and in_plane):
                held.add(name)
    return held


def test_the_rows_are_pinocchios_inverse_dynamics_between_the_nodes(human, kneel):
    problem = kneel
    grid = problem.grid
    plain = PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID))
    ground = sum(
        len(set(GROUND_SITES) - (_held(problem, k) & _held(problem, k + 1)))
        for k in range(grid.n_nodes - 1)
    )
    # An area down at both nodes keeps it between them: one row for toes on a sole that is
    # down too, six for another flat area, three and the normal's cone for a rounded one.
    names, contact = problem.area_names, 0
    for k in range(grid.n_nodes - 1):
        for a in np.flatnonzero(problem.active[k] & problem.active[k + 1]):
            sole = names[a].replace("_toe", "_sole")
            if names[a].endswith("_toe") and problem.active[k : k + 2, names.index(sole)].all():
                contact += 1
            else:
                contact += 4 if problem.level_areas[a] else 6
    # Per interval point: the base's and the joints' rows, the sites not held at both nodes
    # (the node rows of the lifted sites are in both, with other bounds) and those areas'.
    extra = problem.g.shape[0] - plain.g.shape[0]
    assert extra == 2 * (problem.nv * (grid.n_nodes - 1) + ground + contact)
    x = shaken_motion(problem)
    by_label = rows_by_label(problem, x)
    control, wrench = problem.unpack(x)
    lo, hi = human.mj_model.actuator_ctrlrange.T
    landing, checked = 0, 0
    for k in range(grid.n_nodes - 1):
        down = problem.active[k] & problem.active[k + 1]
        landing += int((problem.active[k] != problem.active[k + 1]).any())
        for s in (1 / 3, 2 / 3):
            rows, *_ = by_label[f"base equilibrium, node {k} + {s:.2f}"]
            torques, torques_lo, torques_hi = by_label[f"torque limits, node {k} + {s:.2f}"]
            np.testing.assert_array_equal(torques_lo, lo)
            np.testing.assert_array_equal(torques_hi, hi)
            t = np.array([(1 - s) * grid.times[k] + s * grid.times[k + 1]])
            q, qd, qdd = (grid.basis(t, d)[0] @ control for d in range(3))
            qpos = qpos_from_coordinates(q, problem.base)
            qvel, qacc = mujoco_velocities(q, qd, qdd, problem.base)
            local = ((1 - s) * wrench[:, k] + s * wrench[:, k + 1]).reshape(-1, 6)
            local = local * problem.wrench_scale
            areas = world_areas(problem, qpos)
            world = np.array(
                [
                    np.concatenate([area.rotation @ w[:3], area.rotation @ w[3:]])
                    for area, w in zip(areas, local, strict=True)
                ]
            )
            tau = pinocchio_torques(human, problem, qpos, qvel, qacc, down, world)
            # The rows are the base's generalised forces over the body weight: its force in the
            # world, and MuJoCo's pelvis-frame moment mapped onto the Euler rates (by power).
            to_pelvis = np.eye(3) if problem.base is None else problem.base.T
            e = to_pelvis @ euler_rate_matrix(q[3:6])
            expected = np.concatenate([tau[:3], e.T @ tau[3:6]]) / problem.weight
            atol = 1e-9 * (1.0 + np.abs(expected).max())
            np.testing.assert_allclose(rows, expected, rtol=0, atol=atol)
            scale = 1.0 + np.abs(tau).max()
            np.testing.assert_allclose(torques, tau[N_BASE:], rtol=0, atol=1e-9 * scale)
            checked += 1
    assert checked == 2 * (grid.n_nodes - 1)
    assert landing > 0  # the kneel schedule lands areas between some nodes


def test_the_reference_puts_no_wrench_on_an_area_down_at_one_node_only(kneel):
    problem = kneel
    sol = solution_at(problem, shaken_motion(problem, seed=1))
    dense, _ = dense_motion(problem, sol, contact_figures(problem, sol))
    nodes = problem.grid.times
    k = np.clip(np.searchsorted(nodes, dense.times, side="right") - 1, 0, len(nodes) - 2)
    inside = ~np.isin(dense.times, nodes)
    for i in np.flatnonzero(inside):
        down = problem.active[k[i]] & problem.active[k[i] + 1]
        np.testing.assert_array_equal(dense.active[i], down)
        assert np.all(dense.wrenches[i][~down] == 0.0)
        assert np.any(dense.wrenches[i][down] != 0.0)


def _site_heights(problem, q):
    d = mujoco_kinematics(problem, q)
    return {name: float(d.site(name).xpos[2]) for name in GROUND_SITES}


def test_the_ground_rows_between_the_nodes_are_mujocos_site_heights(kneel):
    """Between two nodes every ground site not held at both keeps its floor: for a site the
    schedule holds somewhere, the swing clearance times the time since it lifted or until
    it lands (as shares of the interval; 1 if held at neither node), else the ground."""
    problem, grid = kneel, kneel.grid
    rows = rows_by_label(problem, shaken_motion(problem, seed=2))
    control, _ = problem.unpack(shaken_motion(problem, seed=2))
    held = [_held(problem, k) for k in range(grid.n_nodes)]
    ever = set().union(*held)
    kinds = set()
    for k in range(grid.n_nodes - 1):
        sites = [n for n in GROUND_SITES if not (n in held[k] and n in held[k + 1])]
        for s in (1 / 3, 2 / 3):
            floors = []
            for n in sites:
                if n not in ever:
                    kind, share = "never down", 0.0
                elif n in held[k]:
                    kind, share = "lifting", s
                elif n in held[k + 1]:
                    kind, share = "landing", 1.0 - s
                else:
                    kind, share = "off at both nodes", 1.0
                floors.append(CLEARANCE_M * share)
                kinds.add(kind)
            values, lower, _ = rows[f"no ground penetration, node {k} + {s:.2f}"]
            t = np.array([(1 - s) * grid.times[k] + s * grid.times[k + 1]])
            heights = _site_heights(problem, grid.basis(t)[0] @ control)
            expected = np.array([heights[n] for n in sites])
            np.testing.assert_allclose(values, expected, rtol=0, atol=1e-12)
            np.testing.assert_allclose(lower, floors, rtol=0, atol=1e-15)
    # Lifting, landing, off at both nodes, and never down all occur in the kneel schedule.
    assert kinds == {"lifting", "landing", "off at both nodes", "never down"}


def _area_poses(problem, q):
    """MuJoCo's world position and rotation of every contact area's site at coordinates q."""
    d = mujoco_kinematics(problem, q)
    sites = {a: d.site(f"{a}_area") for a in problem.area_names}
    return {a: (site.xpos.copy(), site.xmat.copy()) for a, site in sites.items()}


def test_an_area_down_at_both_nodes_stays_down_between_them(kneel):
    """An area down at two neighbouring nodes is down at the interval points too: flat, on the
    ground and where it was put down (a sole), or on its sole's plane (toes on a sole that is
    down), each row within the slip tolerance; MuJoCo's sites give the same values. Without
    these rows the solved kneel's standing foot rose 3.5 mm and sank 4.1 mm between nodes."""
    problem, grid = kneel, kneel.grid
    x = shaken_motion(problem, seed=3)
    rows = rows_by_label(problem, x)
    control, _ = problem.unpack(x)
    node_poses = [
        _area_poses(problem, grid.basis(grid.times[[k]])[0] @ control) for k in range(grid.n_nodes)
    ]

    def sole_down(sole, k):
        return problem.active[k : k + 2, problem.area_names.index(sole)].all()

    checked = set()
    for a, name in enumerate(problem.area_names):
        col = problem.active[:, a]
        first = None
        for k in range(grid.n_nodes - 1):
            first = (k if first is None else first) if col[k] else None
            for s in (1 / 3, 2 / 3):
                label = f"{name} on the ground, node {k} + {s:.2f}"
                assert (label in rows) == bool(col[k] and col[k + 1]), label
                if label not in rows:
                    continue
                values, lower, upper = rows[label]
                np.testing.assert_allclose(upper, 1e-3)
                np.testing.assert_allclose(lower, -1e-3)
                t = np.array([(1 - s) * grid.times[k] + s * grid.times[k + 1]])
                pose = _area_poses(problem, grid.basis(t)[0] @ control)
                p, r = pose[name]
                r = r.reshape(3, 3)
                sole = name.replace("_toe", "_sole")
                p0, r0 = node_poses[first][name]
                x0 = r0.reshape(3, 3)[:, 0]
                if name.endswith("_toe") and sole_down(sole, k):
                    expected = [r[:, 2] @ pose[sole][1].reshape(3, 3)[:, 0]]
                    checked.add("toe on its sole")
                elif problem.level_areas[a]:
                    expected = [p[2], *(p[:2] - p0[:2])]
                    cone = rows[f"{name} normal near vertical, node {k} + {s:.2f}"][0]
                    np.testing.assert_allclose(cone, r[2, 2], rtol=0, atol=1e-12)
                    checked.add("rounded area")
                else:
                    spin = r[0, 0] * x0[1] - r[1, 0] * x0[0]
                    expected = [p[2], r[0, 2], r[1, 2], *(p[:2] - p0[:2]), spin]
                    checked.add("flat area")
                np.testing.assert_allclose(values, expected, rtol=0, atol=1e-9)
    assert checked == {"toe on its sole", "flat area", "rounded area"}


def test_the_areas_rows_between_the_nodes_are_an_option(human):
    """Without ``interval_contact`` no area has rows between the nodes, nor with it and no
    interval points."""
    between = {}
    for points, contact in ((2, False), (0, True)):
        config = SolverConfig(**GRID, interval_points=points, interval_contact=contact)
        problem = PredictiveProblem(human, KNEEL, np.array(KNEEL.default_target), config)
        labels = [c.label for c in problem.constraints if " + " in c.label]
        between[points] = len(labels)
        assert not any("on the ground" in label for label in labels)
    assert between[2] > 0 and between[0] == 0  # the base's rows are there, the areas' not


def test_a_lifted_site_keeps_the_clearance_at_the_nodes(human, kneel):
    """At a node the rows are the sites held by no area down, as without the clearance; the
    lifted ones (held at some other node) have the clearance as their floor."""
    problem, grid = kneel, kneel.grid
    plain = PredictiveProblem(
        human, KNEEL, np.array(KNEEL.default_target), SolverConfig(**GRID, interval_points=2)
    )
    x = shaken_motion(problem, seed=3)
    values, lower, _ = rows_by_label(problem, x)["no ground penetration"]
    plain_values, plain_lower, _ = rows_by_label(plain, x)["no ground penetration"]
    np.testing.assert_array_equal(values, plain_values)
    np.testing.assert_array_equal(plain_lower, 0.0)
    held = [_held(problem, k) for k in range(grid.n_nodes)]
    ever = set().union(*held)
    control, _ = problem.unpack(x)
    expected_values, floors = [], []
    for k in range(int(problem._start_fixed), grid.n_nodes):
        heights = _site_heights(problem, grid.basis(grid.times[k : k + 1])[0] @ control)
        for name in GROUND_SITES:
            if name not in held[k]:
                expected_values.append(heights[name])
                floors.append(CLEARANCE_M if name in ever else 0.0)
    np.testing.assert_allclose(values, expected_values, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(lower, floors)
    assert 0 < sum(f > 0 for f in floors) < len(floors)
