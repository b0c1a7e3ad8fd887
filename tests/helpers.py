"""Test helpers shared by several modules.

Pinocchio's inverse dynamics with contact wrenches; a decision vector's motion as a solution;
the solver's contact rows of one area at one node; every row's values by label at a shaken
motion; MuJoCo's kinematics at the solver's coordinates.
"""

from __future__ import annotations

import casadi as ca
import mujoco
import numpy as np
import pinocchio as pin

from predyn.optim.dynamics import N_BASE, qpos_from_coordinates
from predyn.optim.export import world_areas
from predyn.optim.solve import _solution


def pinocchio_torques(human, problem, qpos, qvel, qacc, active, wrenches):
    """MuJoCo's generalised forces of Pinocchio's ``rnea`` with ``wrenches`` as external forces.

    ``wrenches`` (n_areas, 6) are world-frame wrenches about each area's centre (placed by
    MuJoCo's kinematics at ``qpos``); only the areas in ``active`` push.
    """
    pmodel = human.pin_model
    pdata = pmodel.createData()
    qp = human.q_to_pinocchio(qpos)
    pin.forwardKinematics(pmodel, pdata, qp)
    areas = world_areas(problem, qpos)
    fext = [pin.Force.Zero() for _ in range(pmodel.njoints)]
    for a in np.flatnonzero(active):
        joint = pmodel.frames[pmodel.getFrameId(problem.body_areas[a].body)].parentJoint
        placement = pdata.oMi[joint]  # world <- joint
        w = wrenches[a]
        moment = w[3:] + np.cross(areas[a].center - placement.translation, w[:3])
        fext[joint] = fext[joint] + pin.Force(
            placement.rotation.T @ w[:3], placement.rotation.T @ moment
        )
    tau = pin.rnea(
        pmodel,
        pdata,
        qp,
        human.v_to_pinocchio(qpos, qvel),
        human.a_to_pinocchio(qpos, qvel, qacc),
        fext,
    )
    return human.force_from_pinocchio(qpos, tau)


def solution_at(problem, x):
    """The motion, torques and wrenches of the decision vector ``x`` as an unsolved solution.

    Its constraint values are taken as their lower bounds, its multipliers as zero.
    """
    unsolved = {"g": problem.lbg, "f": np.zeros(1), "lam_g": problem.lbg * 0, "lam_x": x * 0}
    return _solution(problem, x, unsolved, {}, 0.0)


def contact_rows(problem, x, node, area):
    """The values of the solver's NCM, friction and torsion rows of ``area`` at ``node`` at
    the decision vector ``x``."""
    i = [c.label for c in problem.constraints].index("NCM, friction and torsion")
    values = np.asarray(ca.Function("rows", [problem.x], [problem.constraints[i].g])(x)).ravel()
    per_area = values.size // int(problem.active.sum())
    order = [(k, b) for k in range(problem.grid.n_nodes) for b in np.flatnonzero(problem.active[k])]
    j = order.index((node, problem.area_names.index(area)))
    return values[j * per_area : (j + 1) * per_area]


def rows_by_label(problem, x):
    """Every constraint's values at ``x``, and its lower and upper bounds, by label."""
    g = np.asarray(ca.Function("g", [problem.x, problem.p], [problem.g])(x, problem.target))
    starts = np.cumsum([0] + [c.g.shape[0] for c in problem.constraints])
    return {
        c.label: (g.ravel()[a:b], problem.lbg[a:b], problem.ubg[a:b])
        for c, a, b in zip(problem.constraints, starts[:-1], starts[1:], strict=True)
    }


def shaken_motion(problem, seed=0):
    """A guess from standing to standing, its joints and wrenches shaken (any x will do: the
    rows are an identity of the dynamics, not of a solution)."""
    rng = np.random.default_rng(seed)
    x = problem.initial_guess(problem.human.standing_qpos())
    control, wrench = (v.copy() for v in problem.unpack(x))
    control[:, N_BASE:] += rng.uniform(-0.2, 0.2, control[:, N_BASE:].shape)
    wrench += rng.normal(0.0, 1.0, wrench.shape)
    x = problem.pack(control, wrench)
    return np.clip(x, problem.lbx, problem.ubx)  # areas off the ground carry nothing


def mujoco_kinematics(problem, q):
    """MuJoCo's kinematics at the solver's coordinates ``q``."""
    d = mujoco.MjData(problem.human.mj_model)
    d.qpos[:] = qpos_from_coordinates(q, problem.base)
    mujoco.mj_kinematics(problem.human.mj_model, d)
    return d
