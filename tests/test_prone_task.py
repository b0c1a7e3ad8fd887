"""Stand-prone-aim as data and as an NLP: parts, attachment switching, rifle continuity, dense
collision checks, and joining the parts into one motion (seed ch. 6)."""

from __future__ import annotations

import casadi as ca
import mujoco
import numpy as np
import pytest

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import PRONE
from predyn.envs.tasks.prone import AIM_PRONE, GOING_PRONE_1, GOING_PRONE_2, STAND_PRONE_AIM
from predyn.optim.dynamics import coordinates_from_qpos
from predyn.optim.problem import PredictiveProblem, SolverConfig
from predyn.optim.solve import join_solutions


@pytest.fixture(scope="module")
def human() -> HumanModel:
    return HumanModel()


@pytest.fixture(scope="module")
def aim_prone(human: HumanModel) -> PredictiveProblem:
    start = human.standing_qpos()
    return PredictiveProblem(
        human, AIM_PRONE, np.array(AIM_PRONE.default_target), SolverConfig(), start_qpos=start
    )


def test_going_prone_parts_are_the_schedule_of_table_4_2_split_at_stage_d() -> None:
    assert GOING_PRONE_1.duration_s + GOING_PRONE_2.duration_s == pytest.approx(PRONE.duration_s)
    for share in np.linspace(0.0, 1.0, 61):
        t = share * PRONE.duration_s
        first = GOING_PRONE_1.duration_s
        part, local = (GOING_PRONE_1, t) if t < first else (GOING_PRONE_2, t - first)
        assert part.areas_at(local / part.duration_s) == PRONE.areas_at(share), share
    # Stage (d) ends the first problem (rifle butt down, static) and opens the second.
    assert "rifle_butt" in GOING_PRONE_1.areas_at(1.0)
    assert "rifle_butt" in GOING_PRONE_2.areas_at(0.0)
    assert GOING_PRONE_2.start == "given" and AIM_PRONE.start == "given"
    assert [t.name for t in STAND_PRONE_AIM] == ["going_prone_1", "going_prone_2", "aim_prone"]


def test_aim_prone_switches_attachment_2_3_1_with_one_continuity_block_each(
    aim_prone: PredictiveProblem,
) -> None:
    att = aim_prone.node_attachment
    changes = [att[0]] + [b for a, b in zip(att, att[1:], strict=False) if a != b]
    assert changes == [2, 3, 1]  # table 6.8: stock, barrel, pistol grip
    labels = [c.label for c in aim_prone.constraints if c.label.startswith("rifle continuity")]
    assert len(labels) == 2
    assert set(aim_prone.humans) == {1, 2, 3}
    assert aim_prone.human.rifle.attachment == 1  # the last node's: aiming


def _constant_motion(problem: PredictiveProblem, qpos: np.ndarray) -> np.ndarray:
    """Decision vector of a motion resting at ``qpos`` (every control point the same)."""
    q = coordinates_from_qpos(qpos, problem.base)
    control = np.tile(q, (problem.grid.n_control, 1))
    wrench = np.zeros((6 * len(problem.area_names), problem.grid.n_nodes))
    return problem.pack(control, wrench)


def test_rifle_continuity_rows_measure_the_rifle_jump_between_the_two_holds(
    aim_prone: PredictiveProblem, human: HumanModel
) -> None:
    rng = np.random.default_rng(3)
    model = human.mj_model
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    block = next(c for c in aim_prone.constraints if c.label.startswith("rifle continuity"))
    g = ca.Function("g", [aim_prone.x], [block.g])
    for _ in range(3):
        qpos = human.standing_qpos()
        qpos[7:] = lo + rng.uniform(0.2, 0.8, lo.shape) * (hi - lo)
        value = np.asarray(g(_constant_motion(aim_prone, qpos))).ravel()
        poses = {}
        for a in (2, 3):
            m = aim_prone.humans[a].mj_model
            d = mujoco.MjData(m)
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            poses[a] = (d.body("rifle").xpos.copy(), d.body("rifle").xmat.reshape(3, 3).copy())
        (p2, r2), (p3, r3) = poses[2], poses[3]
        rel = r2.T @ r3
        skew = 0.5 * np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
        np.testing.assert_allclose(value[:3], p2 - p3, atol=1e-9)
        np.testing.assert_allclose(value[3:6], skew, atol=1e-9)
        assert value[6] == pytest.approx(0.5 * (np.trace(rel) - 1.0), abs=1e-9)
        assert np.linalg.norm(p2 - p3) > 0.05  # the holds differ: the rows are not trivially 0


def test_rifle_continuity_block_holds_only_when_both_holds_put_the_rifle_in_one_place(
    aim_prone: PredictiveProblem, human: HumanModel
) -> None:
    """Move the left arm until the equality rows vanish (left hand on the barrel as attachment
    3 holds it, right hand on the stock as attachment 2): if the block holds, the rifle's
    points coincide in both models; a half-turn also zeroes the skew rows, and then the
    block's cosine row must be violated."""
    from scipy.optimize import least_squares

    from predyn.envs.human.joints import JOINT_NAMES

    block = next(c for c in aim_prone.constraints if c.label.startswith("rifle continuity"))
    g = ca.Function("g", [aim_prone.x], [block.g])
    parts = ("shoulder", "elbow", "forearm", "wrist", "clavicle")
    left = [
        7 + i
        for i, n in enumerate(JOINT_NAMES)
        if n.startswith("left_") and any(p in n for p in parts)
    ]
    outcomes = set()
    for seed in range(4):
        qpos0 = human.standing_qpos()
        qpos0[7 + JOINT_NAMES.index("right_shoulder_flexion")] = 0.6
        z0 = qpos0[left] + np.random.default_rng(seed).uniform(-0.5, 0.5, len(left))

        def rows(z: np.ndarray, qpos0: np.ndarray = qpos0) -> np.ndarray:
            qpos = qpos0.copy()
            qpos[left] = z
            return np.asarray(g(_constant_motion(aim_prone, qpos))).ravel()

        fit = least_squares(lambda z: rows(z)[:6], z0)
        value = rows(fit.x)
        if np.max(np.abs(value[:6])) > 1e-7:
            continue  # the arm cannot reach from this start
        qpos = qpos0.copy()
        qpos[left] = fit.x
        points = []
        for a in (2, 3):
            m = aim_prone.humans[a].mj_model
            d = mujoco.MjData(m)
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            points.append(
                np.array(
                    [d.site(s).xpos for s in ("rifle_butt", "rifle_muzzle", "rifle_rear_sight")]
                )
            )
        same = np.allclose(points[0], points[1], atol=1e-6)
        holds = value[6] >= block.lb[6] - 1e-9
        assert same == holds, (value, points)
        outcomes.add(same)
    assert outcomes, "no start reached a posture where the equality rows vanish"


def test_guess_through_hand_over_postures_keeps_the_rifle_where_it_is(human: HumanModel) -> None:
    """The aim-prone guess passes through postures with both hands on the rifle at the two
    hand-overs: its rifle continuity rows nearly hold there, where the straight guess from the
    start to the final posture breaks them by tens of centimetres."""
    from predyn.envs.human.poses import prone_postures
    from predyn.optim.dynamics import qpos_from_coordinates
    from predyn.optim.predict import chain_guess, handover_waypoints
    from predyn.optim.solve import constraint_violation

    start = prone_postures(human)["prone_support"].qpos
    target = np.array(AIM_PRONE.default_target)
    problem = PredictiveProblem(human, AIM_PRONE, target, SolverConfig(), start_qpos=start)
    assert [(o, n) for _, o, n in problem.handovers()] == [(2, 3), (3, 1)]
    final = chain_guess(human, AIM_PRONE, target, start)
    waypoints = handover_waypoints(human, problem, final, start)
    assert sorted(waypoints) == [k for k, _, _ in problem.handovers()]
    through = problem.initial_guess(final, waypoints)
    control, _ = problem.unpack(through)
    nodes = problem.grid.b0 @ control
    for k, qpos in waypoints.items():
        got = qpos_from_coordinates(nodes[k], problem.base)
        # The guess fits the nodes in the least-squares sense within the joint ranges.
        np.testing.assert_allclose(got[7:], qpos[7:], atol=0.05)  # hinges, rad
    np.testing.assert_allclose(qpos_from_coordinates(nodes[0], problem.base), start, atol=1e-6)

    def jump(x: np.ndarray) -> float:
        v = constraint_violation(problem, x)
        return max(val for label, val in v.items() if label.startswith("rifle continuity"))

    straight = jump(problem.initial_guess(final))
    assert straight > 0.2
    assert jump(through) < 0.1 * straight


def test_projected_guess_puts_every_node_on_its_contacts(human: HumanModel) -> None:
    """Every interior node of the projected aim-prone guess has its areas down where they
    stay, the rifle clear of head and torso and, at the hand-overs, both hands on the rifle:
    the kinematic rows the straight guess breaks by decimetres nearly hold."""
    from predyn.envs.human.poses import prone_postures
    from predyn.optim.predict import chain_guess, projected_guess
    from predyn.optim.solve import constraint_violation

    start = prone_postures(human)["prone_support"].qpos
    target = np.array(AIM_PRONE.default_target)
    problem = PredictiveProblem(human, AIM_PRONE, target, SolverConfig(), start_qpos=start)
    final = chain_guess(human, AIM_PRONE, target, start)
    postures = projected_guess(human, problem, final, start)
    assert sorted(postures) == list(range(1, problem.grid.n_nodes - 1))

    def worst(x: np.ndarray, *kinds: str) -> float:
        v = constraint_violation(problem, x)
        return max(val for label, val in v.items() if any(k in label for k in kinds))

    straight = problem.initial_guess(final)
    projected = problem.initial_guess(final, postures)
    for kinds in (("on the ground",), ("rifle continuity",)):
        assert worst(projected, *kinds) < 0.5 * worst(straight, *kinds), kinds
    assert worst(projected, "on the ground") < 0.2  # m (slip or height) or a normal's cosine
    assert worst(projected, "collision avoidance") < 0.1  # scaled clearance


def test_dense_collision_rows_are_the_clearances_midway_between_nodes(
    aim_prone: PredictiveProblem, human: HumanModel
) -> None:
    problem = aim_prone
    dense = [c for c in problem.constraints if "after node" in c.label]
    assert dense, "aim while prone checks collisions between nodes where they are likely"
    first = int(dense[0].label.rsplit(" ", 1)[1])
    assert problem.grid.times[first] / problem.grid.duration >= AIM_PRONE.dense_collision[0] - 1e-9
    # A motion that moves: start and end postures differ in the arms.
    a, b = human.standing_qpos(), human.standing_qpos()
    b[7:] += 0.3
    qa, qb = coordinates_from_qpos(a, problem.base), coordinates_from_qpos(b, problem.base)
    s = np.linspace(0.0, 1.0, problem.grid.n_control)[:, None]
    control = qa[None, :] + s * (qb - qa)[None, :]
    x = problem.pack(control, np.zeros((6 * len(problem.area_names), problem.grid.n_nodes)))
    k = first
    t_mid = 0.5 * (problem.grid.times[k] + problem.grid.times[k + 1])
    q_mid = (problem.grid.basis(np.array([t_mid])) @ control).ravel()
    from predyn.optim.dynamics import qpos_from_coordinates

    m = problem.humans[problem.node_attachment[k]].mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos_from_coordinates(q_mid, problem.base)
    mujoco.mj_kinematics(m, d)
    world = {}
    for body, local in problem.collisions.body_points():
        world[(body, local)] = ca.DM(d.body(body).xpos + d.body(body).xmat.reshape(3, 3) @ local)
    expected = np.asarray(problem.collisions.clearances(world)).ravel()
    value = np.asarray(ca.Function("g", [problem.x], [dense[0].g])(x)).ravel()
    np.testing.assert_allclose(value, expected, atol=1e-9)


def test_joined_parts_run_on_in_time_and_keep_each_areas_wrenches(
    human: HumanModel,
) -> None:
    """Two coarse static parts joined: times add up, the junction node appears once, areas
    are the union, and the sums and worst status carry over."""
    from predyn.optim.solve import Solution

    def part(names: tuple[str, ...], n: int, value: float) -> Solution:
        z = np.zeros((n, 55))
        return Solution(
            times=np.linspace(0.0, 1.0, n),
            q=z + value,
            qd=z,
            qdd=z,
            qpos=np.zeros((n, 56)) + value,
            tau=z,
            wrenches=np.full((n, len(names), 6), value),
            active=np.ones((n, len(names)), dtype=bool),
            area_names=names,
            effort=value,
            discomfort=value,
            objective=value,
            status="Solve_Succeeded",
            success=True,
            iterations=3,
            seconds=1.0,
            max_violation=value * 1e-9,
            x=np.zeros(1),
            lam_g=np.zeros(1),
            lam_x=np.zeros(1),
        )

    first, second = part(("a", "b"), 4, 1.0), part(("b", "c"), 3, 2.0)
    joined = join_solutions([first, second])
    assert joined.area_names == ("a", "b", "c")
    np.testing.assert_allclose(joined.times, [0, 1 / 3, 2 / 3, 1, 1.5, 2])
    assert joined.q.shape[0] == 6
    assert not joined.active[4:, 0].any() and joined.active[4:, 1:].all()
    assert not joined.active[:4, 2].any()
    np.testing.assert_allclose(joined.wrenches[4:, 1], 2.0)
    assert joined.effort == 3.0 and joined.iterations == 6 and joined.success


@pytest.mark.slow
def test_longer_stock_moves_the_eye_back_from_the_sight_in_the_prone_firing_posture() -> None:
    """Seed table 6.14 on the prone firing posture (the last part's contacts held still, solved
    for each length of pull): a longer stock puts the rear sight further from the shoulder
    that holds the butt, and the eye follows it only part of the way: it sits further behind
    the rear sight, by less than the stock grew. Every posture aims exactly."""
    from predyn.envs.human.poses import prone_aim_pose
    from predyn.envs.human.rifle import Rifle
    from predyn.optim.predict import solve_final_posture
    from predyn.optim.report import aim_error_deg

    target = np.array(AIM_PRONE.default_target)
    lengths = (0.31, 0.33, 0.38)  # seed: retracted 2 cm, default, extended 5 cm
    relief = []
    for length in lengths:
        human = HumanModel(rifle=Rifle(stock_length_m=length))
        guess = prone_aim_pose(human, tuple(target)).qpos
        problem, solution = solve_final_posture(human, AIM_PRONE, target, None, guess)
        assert solution.success, solution.status
        assert aim_error_deg(problem, solution.qpos[-1]) < 1e-3
        model = problem.human.mj_model
        data = mujoco.MjData(model)
        data.qpos[:] = solution.qpos[-1]
        mujoco.mj_kinematics(model, data)
        eye, rear = data.site("cyclopean_eye").xpos, data.site("rifle_rear_sight").xpos
        relief.append(float(np.linalg.norm(eye - rear)))
    assert relief[0] < relief[1] < relief[2], relief
    assert relief[2] - relief[0] < lengths[2] - lengths[0], relief


def test_no_ground_row_repeats_a_contact_row(aim_prone: PredictiveProblem) -> None:
    """A site whose contact area is down has its height fixed by the contact rows; a second,
    ground-penetration row for it would be the same row (same gradient), which leaves the
    multipliers non-unique. No two rows of the two blocks are parallel at a random motion."""
    rng = np.random.default_rng(0)
    blocks = [
        c
        for c in aim_prone.constraints
        if c.label == "no ground penetration" or " on the ground, node " in c.label
    ]
    g = ca.vertcat(*[c.g for c in blocks])
    jac = ca.Function("J", [aim_prone.x, aim_prone.p], [ca.jacobian(g, aim_prone.x)])
    x = aim_prone.lbx + rng.uniform(0.3, 0.7, aim_prone.lbx.shape) * np.clip(
        aim_prone.ubx - aim_prone.lbx, 0.0, 2.0
    )
    rows = np.asarray(ca.DM(jac(x, aim_prone.target)))
    rows = rows[np.linalg.norm(rows, axis=1) > 0]
    unit = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    cos = unit @ unit.T
    np.fill_diagonal(cos, 0.0)
    assert np.max(np.abs(cos)) < 1.0 - 1e-9


def test_second_hip_keeps_the_heading_of_the_line_from_the_first(
    aim_prone: PredictiveProblem, human: HumanModel
) -> None:
    """The two hips lie on one body: the second adds only its height and the heading of the
    hip line. Its rows, in a motion that turns, equal the right hip's height and the sine of
    the hip line's turn since landing, measured with MuJoCo."""
    from predyn.optim.dynamics import qpos_from_coordinates

    problem = aim_prone
    labels = [c.label for c in problem.constraints if c.label.startswith("right_hip on the")]
    first = int(labels[0].rsplit(" ", 1)[1])
    k = int(labels[-1].rsplit(" ", 1)[1])
    block = next(c for c in problem.constraints if c.label == labels[-1])
    assert block.g.shape[0] == 2
    rng = np.random.default_rng(5)
    q0 = coordinates_from_qpos(human.standing_qpos(), problem.base)
    control = q0[None, :] + rng.normal(0.0, 0.15, (problem.grid.n_control, q0.size))
    x = problem.pack(control, np.zeros((6 * len(problem.area_names), problem.grid.n_nodes)))
    value = np.asarray(ca.Function("g", [problem.x], [block.g])(x)).ravel()
    nodes = problem.grid.b0 @ control
    model = problem.humans[problem.node_attachment[k]].mj_model
    data = mujoco.MjData(model)
    sites = {}
    for node in (first, k):
        data.qpos[:] = qpos_from_coordinates(nodes[node], problem.base)
        mujoco.mj_kinematics(model, data)
        sites[node] = [data.site(f"{s}_hip_area").xpos.copy() for s in ("left", "right")]
    u0 = (sites[first][1] - sites[first][0])[:2]
    uk = (sites[k][1] - sites[k][0])[:2]
    spin = (uk[0] * u0[1] - uk[1] * u0[0]) / (np.linalg.norm(uk) * np.linalg.norm(u0))
    np.testing.assert_allclose(value, [sites[k][1][2], spin], atol=1e-9)
    assert abs(spin) > 1e-3  # the motion does turn the hip line


@pytest.mark.slow
def test_the_going_prone_reference_samples_each_part_on_its_own_spline(
    human: HumanModel, tmp_path
) -> None:
    """``predyn solve prone``'s reference: the two going-prone parts at 100 Hz, each on its
    own spline, joined where the second starts (its first sample dropped), the nodes as the
    parts have them."""
    from helpers import solution_at

    from predyn.envs.reference import load_reference
    from predyn.optim.export import contact_figures, join_figures
    from predyn.optim.predict import chain_guess
    from predyn.optim.report import chain_report, write_chain_outputs

    config = SolverConfig(n_nodes=4, n_control=5)
    target = np.array(GOING_PRONE_1.default_target)
    parts = []
    start = None
    for task in (GOING_PRONE_1, GOING_PRONE_2):
        problem = PredictiveProblem(human, task, target, config, start_qpos=start)
        x = problem.initial_guess(chain_guess(human, task, target, start))
        solution = solution_at(problem, x)
        parts.append((problem, solution))
        start = solution.qpos[-1]
    joined = join_solutions([s for _, s in parts])
    figures = join_figures(
        [contact_figures(p, s) for p, s in parts],
        [s.area_names for _, s in parts],
        joined.area_names,
    )
    reports = [(p, s, {"npoa_angle_deg": 0.0, "aim_error_deg": 0.0}) for p, s in parts]
    report = chain_report("prone", reports, 2, joined, figures)
    paths = write_chain_outputs(
        parts, joined, figures, report, tmp_path, reference_parts=2, reference_task="prone"
    )
    ref = load_reference(paths["reference"])
    duration = sum(p.grid.duration for p, _ in parts)
    assert ref.task == "prone" and ref.area_names == joined.area_names
    assert np.all(np.diff(ref.times) > 0) and ref.times[-1] == pytest.approx(duration)
    assert np.diff(ref.times).max() <= 0.01 + 1e-9
    # 100 Hz over each part and every node besides, nothing else (the parts meet at one time).
    offsets = np.cumsum([0.0] + [p.grid.duration for p, _ in parts[:-1]])
    expected = np.concatenate(
        [np.linspace(0.0, duration, int(round(100 * duration)) + 1)]
        + [p.grid.times + o for (p, _), o in zip(parts, offsets, strict=True)]
    )
    expected = np.unique(np.round(expected, 9))
    np.testing.assert_allclose(ref.times, expected, atol=1e-9)
    at = [int(np.argmin(np.abs(ref.times - t))) for t in joined.times]
    np.testing.assert_allclose(ref.times[at], joined.times, atol=1e-12)
    np.testing.assert_allclose(ref.qpos[at], joined.qpos, atol=1e-12)
    scale = float(np.abs(joined.wrenches).max())
    np.testing.assert_allclose(ref.wrenches[at], joined.wrenches, atol=1e-9 * scale)
    np.testing.assert_array_equal(ref.active[at], joined.active)
