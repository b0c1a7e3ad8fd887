"""Sampling model-predictive control around a reference's own actions, on the simulator.

The reference's own actions (:func:`predyn.rl.scenarios.reference_actions`, the PD inversion
of the solver's torques) are the solver's feed-forward; played open loop they leave the
path where the simulator's contacts differ from the solver's. :class:`SamplingMPC` adds
feedback by predictive sampling: at each control step it draws ``samples`` sequences of
corrections to those actions' servo targets over ``horizon`` control steps (piecewise linear
between knots every ``knot_steps`` steps; the first sequence is the nominal, the last step's
best shifted by one step), rolls each out from the environment's exact physics state with
:func:`mujoco.rollout.rollout` (the simulator is its own model), scores each by how far the
root, the end-effector sites and the joint angles get from the reference (and, with an
``aim_weight``, how far the sight line is off the target from the task's end on; with a
``clearance_weight``, how far the bodies that may not touch the ground come down to it), and
plays the first step of the best (or, with a ``temperature``, of the samples' mean weighted by
their costs, as MPPI does).

It is an expert, not a policy: it needs the reference and, on the kneel with 32-64 samples,
0.3-1 s of simulation per control step. What it shows is whether the simulator can follow a
reference with feedback at all, and its actions are candidate labels for a policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import mujoco
import numpy as np
from mujoco import rollout
from numpy.typing import NDArray

from predyn.envs import rewards
from predyn.envs.base_env import PredynEnv
from predyn.rl.scenarios import ScenarioSlot

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MPCConfig:
    """Options of :class:`SamplingMPC`."""

    samples: int = 32
    """Correction sequences rolled out per control step (the nominal one included)."""
    horizon: int = 20
    """Control steps each sequence looks ahead."""
    knot_steps: int = 5
    """Control steps between the knots of a sequence (linear in between)."""
    sigma_rad: float = 0.05
    """Standard deviation of a knot's perturbation of the nominal, rad."""
    max_correction_rad: float = 0.3
    """Largest correction of a servo target, rad."""
    root_weight: float = 10.0
    """Cost weight of the root's distance from the reference, per m^2 and control step."""
    end_effector_weight: float = 4.0
    """Cost weight of the end-effector sites' distances, per m^2 and control step."""
    joint_weight: float = 0.5
    """Cost weight of the joint-angle errors, per rad^2 and control step."""
    margin_m: float = 0.3
    """A tracked point further than this from the reference adds ``margin_weight`` times the
    square of the excess (the environment ends an episode at 0.5 m)."""
    margin_weight: float = 50.0
    """Weight of the excess over ``margin_m``, per m^2 and control step."""
    aim_weight: float = 0.0
    """Weight of the aim error (:attr:`PredynEnv.aim_error_rad`, at the episode's target), per
    rad^2 and control step, at the steps from the task's duration on (the aim and the hold) on
    aiming tasks. 0: the cost tracks the reference only, as the solver's aim is in it."""
    clearance_weight: float = 0.0
    """Weight of the forbidden bodies' approach to the ground, per m^2 and control step: the
    square of how far a collision shape outside the task's areas' bodies (those the
    environment ends an episode for, off the areas) comes lower than the smaller of
    ``clearance_m`` and its height in the reference at that step. 0: no such term."""
    clearance_m: float = 0.03
    """Height above the ground, m, below which the clearance term counts a shape's approach
    (where the reference itself keeps it higher)."""
    temperature: float | None = None
    """``None``: play the best sample (predictive sampling). A value: play the samples' mean
    weighted by ``exp(-(cost - least) / (temperature * (median - least)))`` (MPPI, the
    temperature relative to the samples' spread of costs), which moves less from step to
    step than the best of random draws."""
    seed: int = 0
    """Seed of the perturbations."""
    threads: int = 1
    """Threads of the rollouts (``mujoco.rollout`` shares the samples among them)."""

    def __post_init__(self) -> None:
        whole = {
            "samples": self.samples,
            "horizon": self.horizon,
            "knot_steps": self.knot_steps,
            "threads": self.threads,
        }
        for name, value in whole.items():
            if value < 1:
                raise ValueError(f"{name}: {value} is not allowed; use a whole number >= 1")
        for name in ("aim_weight", "clearance_weight", "clearance_m"):
            value = getattr(self, name)
            if value < 0.0:
                raise ValueError(f"{name}: {value} is not allowed; use a value >= 0")
        if self.sigma_rad < 0.0 or self.max_correction_rad < 0.0:
            raise ValueError("sigma_rad, max_correction_rad: use values >= 0 rad")
        if self.temperature is not None and not self.temperature > 0.0:
            raise ValueError(f"temperature: {self.temperature} is not allowed; use a value > 0")


class SamplingMPC:
    """Predictive sampling of corrections to a scenario's reference actions (module docs)."""

    def __init__(self, slot: ScenarioSlot, config: MPCConfig | None = None) -> None:
        if slot.actions is None:
            raise ValueError("the MPC corrects a reference's own actions: the scenario has none")
        self.config = config or MPCConfig()
        self.env = cast(PredynEnv, slot.unwrapped)
        env = self.env
        self.base_ctrl = env.ctrl_from_action(slot.actions)
        """The reference's servo targets per control step, rad."""
        self.knots = self.config.horizon // self.config.knot_steps + 1
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._rollout_data = [mujoco.MjData(env.model) for _ in range(self.config.threads)]
        self._kinematics = mujoco.MjData(env.model)
        self._ref_qpos, self._ref_ee = env.reference_track()
        m = env.model
        collides = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self._watched = np.flatnonzero(collides & ~env.allowed_geom)
        """Collision shapes that may touch the ground only on a task's area."""
        self._ref_floor = np.zeros((len(self._ref_qpos), len(self._watched)))
        """The clearance term's floor per reference row and watched shape, m."""
        kin = self._kinematics
        kin.qpos[:] = self._ref_qpos[0]
        mujoco.mj_kinematics(m, kin)
        self._ground = ground_plane(kin, env.ground_geom)
        """The ground plane's origin and unit normal (a world geom's, fixed)."""
        if self.config.clearance_weight:
            for row, qpos in enumerate(self._ref_qpos):
                kin.qpos[:] = qpos
                mujoco.mj_kinematics(m, kin)
                heights = lowest_heights(m, kin, self._watched, env.ground_geom)
                self._ref_floor[row] = np.minimum(heights, self.config.clearance_m)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the nominal sequence and restart the perturbations (a new episode).

        ``seed`` draws them anew (``None``: the configuration's ``seed``, the same draws as
        the last episode's).
        """
        self.nominal = np.zeros((self.knots, self.env.model.nu))
        self.rng = np.random.default_rng(self.config.seed if seed is None else seed)
        self.last_costs: FloatArray = np.zeros(0)
        """The sampled sequences' costs at the last step (the nominal's first)."""
        self.last_controls: FloatArray = np.zeros((0, self.config.horizon, self.env.model.nu))
        """Their servo targets ``(samples, horizon, nu)``, rad."""

    def sequences(self, knots: FloatArray) -> FloatArray:
        """Corrections ``(n, horizon, nu)`` of knots ``(n, knots, nu)``, linear in between."""
        return _between(knots, np.arange(self.config.horizon) / self.config.knot_steps)

    def controls(self, step: int, corrections: FloatArray) -> FloatArray:
        """Servo targets ``(n, horizon, nu)`` of ``corrections`` from control step ``step``."""
        rows = np.minimum(step + np.arange(corrections.shape[1]), len(self.base_ctrl) - 1)
        env = self.env
        return np.clip(self.base_ctrl[rows][None] + corrections, env.target_lower, env.target_upper)

    def predict(self, controls: FloatArray) -> FloatArray:
        """Physics states ``(n, horizon, nstate)`` at the ends of the control steps.

        ``controls`` ``(n, horizon, nu)`` are servo targets, held over each control step's
        physics steps, from the environment's present state.
        """
        env = self.env
        m, d = env.model, env.data
        state = np.empty(mujoco.mj_stateSize(m, self._spec))
        mujoco.mj_getState(m, d, state, self._spec)
        frame_skip = env.config.frame_skip
        physics = np.repeat(controls, frame_skip, axis=1)
        states, _ = rollout.rollout(
            m, self._rollout_data, state, physics, initial_warmstart=d.qacc_warmstart.copy()
        )
        return cast(FloatArray, states[:, frame_skip - 1 :: frame_skip])

    def costs(self, step: int, states: FloatArray) -> FloatArray:
        """Tracking cost of each predicted sequence of states from control step ``step``."""
        env, c = self.env, self.config
        m, kin = env.model, self._kinematics
        ref_qpos, ref_ee = self._ref_qpos, self._ref_ee
        last = len(ref_qpos) - 1
        aim_from = round(env.task.duration_s / env.config.control_dt)
        aim = c.aim_weight if env.task.aim else 0.0
        sights = (env.eye_site, env.rear_site, env.front_site)
        total = np.zeros(states.shape[0])
        watched = self._watched
        if c.clearance_weight:  # the shapes' poses, scored together after the loop
            xpos = np.empty((*states.shape[:2], len(watched), 3))
            xmat = np.empty((*states.shape[:2], len(watched), 9))
        for b in range(states.shape[0]):
            for k in range(states.shape[1]):
                kin.qpos[:] = states[b, k, 1 : 1 + m.nq]  # after the state's time
                mujoco.mj_kinematics(m, kin)
                row = min(step + k + 1, last)
                ee = np.linalg.norm(kin.site_xpos[env.ee_sites] - ref_ee[row], axis=1)
                root = float(np.linalg.norm(kin.qpos[:3] - ref_qpos[row, :3]))
                q = kin.qpos[7:] - ref_qpos[row, 7:]
                worst = max(root, float(ee.max()))
                total[b] += (
                    c.root_weight * root**2
                    + c.end_effector_weight * float(ee @ ee)
                    + c.joint_weight * float(q @ q)
                    + c.margin_weight * max(0.0, worst - c.margin_m) ** 2
                )
                if c.clearance_weight:
                    xpos[b, k] = kin.geom_xpos[watched]
                    xmat[b, k] = kin.geom_xmat[watched]
                if aim and step + k + 1 >= aim_from:
                    x = kin.site_xpos
                    error = rewards.aim_error(*(x[i] for i in sights), env.target)
                    total[b] += aim * error**2
        if c.clearance_weight:
            heights = support_heights(
                xpos, xmat, m.geom_size[watched], m.geom_type[watched], *self._ground
            )
            rows = np.minimum(step + 1 + np.arange(states.shape[1]), last)
            below = np.maximum(self._ref_floor[rows][None] - heights, 0.0)
            total += c.clearance_weight * np.einsum("bkg,bkg->b", below, below)
        return total

    def act(self) -> NDArray[np.float32]:
        """The environment action at the present step: the first of the chosen sequence."""
        c, env = self.config, self.env
        step = env.step_count
        shape = (c.samples, self.knots, env.model.nu)
        knots = self.nominal[None] + c.sigma_rad * self.rng.standard_normal(shape)
        knots[0] = self.nominal
        knots = np.clip(knots, -c.max_correction_rad, c.max_correction_rad)
        controls = self.controls(step, self.sequences(knots))
        self.last_controls = controls
        self.last_costs = self.costs(step, self.predict(controls))
        weights = self.weights()
        chosen = np.tensordot(weights, knots, axes=1)
        self.nominal = self._shifted(chosen)
        return env.action_from_ctrl(self.controls(step, chosen[None, :1])[0, 0])

    def weights(self) -> FloatArray:
        """The samples' weights in the chosen sequence at the last step (they sum to 1)."""
        costs, temperature = self.last_costs, self.config.temperature
        least = float(costs.min())
        if temperature is None:
            weights = np.zeros_like(costs)
            weights[int(np.argmin(costs))] = 1.0
            return weights
        spread = max(float(np.median(costs)) - least, 1e-12)
        weights = np.exp(-(costs - least) / (temperature * spread))
        return cast(FloatArray, weights / weights.sum())

    def _shifted(self, knots: FloatArray) -> FloatArray:
        """The knots of the same corrections one control step later (the last one held)."""
        c = self.config
        return _between(knots[None], (np.arange(self.knots) * c.knot_steps + 1) / c.knot_steps)[0]


def ground_plane(data: mujoco.MjData, ground: int) -> tuple[FloatArray, FloatArray]:
    """The origin and unit normal of the plane geom ``ground``, from ``data``'s geom poses."""
    return data.geom_xpos[ground].copy(), data.geom_xmat[ground].reshape(3, 3)[:, 2].copy()


def lowest_heights(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: NDArray[np.int_], ground: int
) -> FloatArray:
    """Height of each geom's lowest point above the ground plane ``ground``, m.

    Negative: in it. From ``data``'s geom poses (:func:`mujoco.mj_kinematics`); see
    :func:`support_heights`.
    """
    return support_heights(
        data.geom_xpos[geoms],
        data.geom_xmat[geoms],
        model.geom_size[geoms],
        model.geom_type[geoms],
        *ground_plane(data, ground),
    )


def support_heights(
    xpos: FloatArray,
    xmat: FloatArray,
    size: FloatArray,
    kind: NDArray[np.int_],
    origin: FloatArray,
    normal: FloatArray,
) -> FloatArray:
    """Heights ``(..., g)`` of the lowest points of ``g`` shapes over a plane, m.

    ``xpos`` ``(..., g, 3)`` and ``xmat`` ``(..., g, 9)`` are the shapes' world poses (any
    leading axes: samples, steps), ``size`` ``(g, 3)`` and ``kind`` ``(g,)`` their MuJoCo sizes
    and types. Spheres, capsules, cylinders, ellipsoids and boxes, exactly: the support of the
    shape in the direction into the plane.
    """
    centre = (xpos - origin) @ normal
    # The plane's normal in each geom's frame: entry i of R^T n is n's component on axis i.
    n = np.einsum("...ji,j->...i", xmat.reshape(*xmat.shape[:-1], 3, 3), normal)
    reach = np.full(centre.shape, np.nan)
    t = mujoco.mjtGeom
    sphere = kind == t.mjGEOM_SPHERE
    reach[..., sphere] = size[sphere, 0]
    capsule = kind == t.mjGEOM_CAPSULE
    reach[..., capsule] = size[capsule, 0] + np.abs(n[..., capsule, 2]) * size[capsule, 1]
    cylinder = kind == t.mjGEOM_CYLINDER
    axial = np.abs(n[..., cylinder, 2])
    radial = np.sqrt(np.maximum(1.0 - axial**2, 0.0))
    reach[..., cylinder] = size[cylinder, 0] * radial + axial * size[cylinder, 1]
    ellipsoid = kind == t.mjGEOM_ELLIPSOID
    reach[..., ellipsoid] = np.linalg.norm(n[..., ellipsoid, :] * size[ellipsoid], axis=-1)
    box = kind == t.mjGEOM_BOX
    reach[..., box] = np.abs(n[..., box, :] * size[box]).sum(axis=-1)
    unknown = ~(sphere | capsule | cylinder | ellipsoid | box)
    if unknown.any():
        names = sorted({t(int(k)).name for k in kind[unknown]})
        raise ValueError(f"lowest_heights: geom types {names} are not supported")
    return cast(FloatArray, centre - reach)


def _between(knots: FloatArray, t: FloatArray) -> FloatArray:
    """Knots ``(n, k, nu)`` evaluated at knot times ``t``, linear in between, held past the end."""
    k = knots.shape[1]
    i0 = np.minimum(np.floor(t).astype(int), k - 1)
    i1 = np.minimum(i0 + 1, k - 1)
    w = (t - np.floor(t))[None, :, None]
    return cast(FloatArray, knots[:, i0] * (1.0 - w) + knots[:, i1] * w)
