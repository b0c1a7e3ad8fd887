"""A terminal aim correction of a policy's motion, by shooting through the simulator.

A policy brings the rifle near its target at the task's end ``T`` but, being a smooth fit of
its teacher, not onto it: the kneel's is 3-5 deg off. :class:`TerminalAim` closes that gap as
a trajectory optimiser would, with the simulator as its model. At ``lead_s`` before ``T`` it

1. predicts the rest of the motion up to ``T + window_steps`` control steps: the policy in the
   loop, on a copy of the physics (:meth:`~predyn.envs.base_env.PredynEnv.what_if`);
2. reads the sight line's error at the frames ``T - window_steps ... T + window_steps`` (the
   target's direction in the rifle's sight frame, the rear sight's pair of
   :meth:`~predyn.envs.base_env.PredynEnv.sight_features`, whose norm is the sine of the
   angle ``predyn eval`` reports);
3. solves for the constant offset of the aiming arm's servo targets, from now on, that makes
   those errors least (least squares): Gauss-Newton in a 2-D aim correction ``v``, the offset
   being ``-J+ v`` with ``J+`` the damped pseudo-inverse of the sight error's kinematic
   Jacobian in the arm's joints now; the errors' sensitivity to ``v`` starts as the kinematic
   one (the identity per frame) and is updated by Broyden from each prediction.

The episode then plays the policy with that offset added to its servo targets. The prediction
is the episode (the same simulator and the same deterministic policy), so the error the last
iteration predicts is the error the episode has at ``T``.

It costs up to ``iterations + 1`` predictions of ``lead_s`` and ``window_steps`` control steps
(fewer once a prediction is within ``tolerance_deg``; on the kneel, 3 iterations over 0.3 s:
17 control steps each, 19-43 ms in all). So made, it does not hold the aim: the offset is
constant from ``T - lead_s`` on, so the rifle's sway in the hold (the policy's own) goes on
around the corrected aim, as ``aim_hold_deg`` shows.

To hold it, ``knots_s`` gives the offset more knots, in the hold (times after ``T``): it is then
linear in time between them, one 2-D aim correction per knot, and ``hold_weight`` adds the
hold's sight errors to the least squares. The errors' sensitivity to the knots' corrections
then starts from finite differences (two predictions per knot, to the hold's end), every
iteration runs, and the iteration of least objective is played. On the kneel's 25 training
references, knots at ``T``, ``T + 0.2`` and ``T + 0.5`` s with ``hold_weight`` 0.3 and 5
iterations take the largest error of the hold from 6.7 to 0.37 deg in the mean (the aim at
``T`` 0.06 deg), at 0.5 s a motion.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import mujoco
import numpy as np
from numpy.typing import NDArray

from predyn.envs.base_env import PredynEnv
from predyn.envs.human.joints import JOINT_INDEX
from predyn.rl.scenarios import PolicySide

if TYPE_CHECKING:  # the training module's cloning uses this one
    from predyn.rl.train import Actor

FloatArray = NDArray[np.float64]

AIMING_ARM = (
    "right_shoulder_flexion",
    "right_shoulder_abduction",
    "right_shoulder_internal_rotation",
    "right_elbow_flexion",
    "right_wrist_flexion",
    "right_wrist_radial_deviation",
)
"""The joints whose servo targets the correction moves: the arm that holds the rifle's grip."""

HOLDING_AIM: dict[str, Any] = {"knots_s": (0.0, 0.2, 0.5), "hold_weight": 0.3, "iterations": 5}
"""The options of a correction that holds the aim through a hold of 0.5 s (``predyn eval
--aim-hold``; see the module docs)."""


@dataclass(frozen=True)
class AimCorrection:
    """Options of :class:`TerminalAim`."""

    lead_s: float = 0.3
    """How long before the task's end the correction is solved and starts, s."""
    iterations: int = 3
    """Gauss-Newton iterations at most (each one prediction more)."""
    tolerance_deg: float = 0.2
    """Iterating stops once the predicted aim error at the task's end is below this, deg."""
    window_steps: int = 2
    """Control steps either side of the task's end whose sight errors the offset makes least
    (least squares)."""
    damping: float = 0.02
    """Damping of the Jacobian's pseudo-inverse (in its units: sine per rad)."""
    max_correction_rad: float = 0.3
    """Largest offset of a servo target, rad."""
    joints: tuple[str, ...] = field(default=AIMING_ARM)
    """The joints whose servo targets are offset."""
    knots_s: tuple[float, ...] = ()
    """Further knots of the offset, s after the task's end (increasing, within the hold): the
    offset is then piecewise linear in time from ``T - lead_s``, one 2-D aim correction per
    knot, and constant after the last. Empty: one constant offset."""
    hold_weight: float = 0.0
    """Weight of the hold's sight errors (the frames after ``T + window_steps``) beside the
    window's, each 1. With it, every iteration is run (the tolerance is on ``T`` alone)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lead_s) and self.lead_s > 0.0):
            raise ValueError(f"lead_s: {self.lead_s!r} is not allowed; use a number > 0 s")
        for name in ("iterations", "window_steps"):
            value = getattr(self, name)
            low = 1 if name == "iterations" else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: {value!r} is not allowed; use a whole number >= {low}")
        for name in ("tolerance_deg", "damping", "max_correction_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: {value!r} is not allowed; use a number > 0")
        if not self.joints:
            raise ValueError("joints: give at least one joint")
        knots = tuple(float(k) for k in self.knots_s)
        if not all(math.isfinite(k) and k >= 0.0 for k in knots) or any(
            b <= a for a, b in zip(knots, knots[1:], strict=False)
        ):
            raise ValueError(
                f"knots_s: {self.knots_s!r} is not allowed; use increasing times >= 0 s"
            )
        object.__setattr__(self, "knots_s", knots)
        if not (math.isfinite(self.hold_weight) and self.hold_weight >= 0.0):
            raise ValueError(f"hold_weight: {self.hold_weight!r} is not allowed; use a number >= 0")

    def summary(self) -> dict[str, Any]:
        """The options as plain data (``eval.json``)."""
        out = asdict(self)
        out["joints"] = list(self.joints)
        out["knots_s"] = list(self.knots_s)
        return out


class TerminalAim(gym.Wrapper[FloatArray, NDArray[np.float32], FloatArray, NDArray[np.float32]]):
    """The policy's actions, with the terminal aim correction added (see the module docs).

    ``env``: a scenario's environment as :func:`~predyn.rl.scenarios.make_scenario_env` builds
    it (observation wrappers, and the residual's action mapping outermost if any). ``actor``:
    the policy that drives it, for the predictions. After each episode :attr:`last` holds what
    the correction did (``None`` before the correction's time).

    Raises:
        ValueError: not an aiming task, ``lead_s`` not inside the task, an unknown joint, or a
            wrapper the predictions cannot reproduce.
    """

    def __init__(
        self,
        env: gym.Env[FloatArray, NDArray[np.float32]],
        actor: Actor,
        config: AimCorrection | None = None,
    ) -> None:
        super().__init__(env)
        self.config = config or AimCorrection()
        self.actor = actor
        u = cast(PredynEnv, env.unwrapped)
        if not u.task.aim:
            raise ValueError(f"aim correction: task {u.task.name!r} has no aim")
        dt = u.config.control_dt
        self.end_step = round(u.task.duration_s / dt)
        self.start_step = self.end_step - round(self.config.lead_s / dt)
        if not 0 <= self.start_step < self.end_step:
            raise ValueError(
                f"lead_s: {self.config.lead_s} s is not inside the task's "
                f"{u.task.duration_s} s (at least one control step of {dt} s)"
            )
        self.last_step = u.episode_steps
        self.knot_steps = np.array(
            [self.start_step] + [self.end_step + round(k / dt) for k in self.config.knots_s]
        )
        if np.any(np.diff(self.knot_steps) <= 0) or self.knot_steps[-1] > self.last_step:
            raise ValueError(
                f"knots_s: {list(self.config.knots_s)} s must fall at distinct control steps "
                f"of {dt} s after the correction's start and within the hold's "
                f"{u.config.hold_s} s"
            )
        unknown = [n for n in self.config.joints if n not in JOINT_INDEX]
        if unknown:
            raise ValueError(f"joints: {unknown} are not joints of the model")
        # one servo per joint, in the joints' order, after the free base's 7 coordinates
        self._actuators = np.array([JOINT_INDEX[n] for n in self.config.joints])
        self._qpos = 7 + self._actuators
        span = u.target_upper[self._actuators] - u.target_lower[self._actuators]
        self._units = 2.0 / span
        """Action units per radian of servo target, on the corrected actuators."""
        try:
            self._side = PolicySide(env)
        except ValueError as err:
            raise ValueError(f"aim correction: the predictions cannot reproduce {err}") from err
        self.unwrapped_env = u
        self.offsets_rad = np.zeros((len(self.knot_steps), len(self._actuators)))
        """The offsets at the knots (one row each); :meth:`offset_at` interpolates them."""
        self.last: dict[str, Any] | None = None

    # --------------------------------------------------------------------------- gym API
    def reset(self, **kwargs: Any) -> tuple[FloatArray, dict[str, Any]]:
        """Reset the environment and forget the last correction."""
        self.restart()
        return self.env.reset(**kwargs)

    def restart(self) -> None:
        """Forget the last correction: a new episode has started (reset from outside)."""
        self.offsets_rad = np.zeros_like(self.offsets_rad)
        self.last = None

    def update(self) -> None:
        """Solve the correction if it is its time and it is not solved yet."""
        if self.unwrapped_env.step_count == self.start_step and self.last is None:
            self.last = self.solve()
            self.offsets_rad = np.asarray(self.last["offsets_rad"], dtype=float)

    def offset_at(self, step: int, offsets_rad: FloatArray | None = None) -> FloatArray:
        """The servo targets' offset at control step ``step``, rad.

        Zero before the correction's start, linear between the knots, the last knot's after it.
        """
        knots = self.offsets_rad if offsets_rad is None else offsets_rad
        if step < self.start_step:
            return np.zeros(knots.shape[1])
        k = int(np.searchsorted(self.knot_steps, step, side="right")) - 1
        if k >= len(knots) - 1:
            return knots[-1]
        # np.interp's arithmetic, on all the joints at once (the same values to the bit)
        slope = (knots[k + 1] - knots[k]) / (self.knot_steps[k + 1] - self.knot_steps[k])
        return slope * (step - self.knot_steps[k]) + knots[k]

    @property
    def offset_rad(self) -> FloatArray:
        """The offset the next step's action gets, rad."""
        return self.offset_at(self.unwrapped_env.step_count)

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Step with the correction added; solve it first at its time."""
        self.update()
        env_action = self.env_action(action)
        obs, reward, terminated, truncated, info = self._side.inner.step(env_action)
        return obs, float(reward), terminated, truncated, info

    def env_action(
        self, action: NDArray[np.float32], offsets_rad: FloatArray | None = None
    ) -> NDArray[np.float32]:
        """The environment's action for the policy's ``action`` now.

        The offset at the knots ``offsets_rad`` (the solved one if ``None``), interpolated at
        the present step, is added to the corrected servo targets from the correction's start on.
        """
        out = np.asarray(self._side.env_action(action), dtype=float)
        step = self.unwrapped_env.step_count
        if step >= self.start_step:
            out = out.copy()
            out[self._actuators] += self.offset_at(step, offsets_rad) * self._units
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------------ the solve
    def observe(self) -> FloatArray:
        """The policy's observation of the present state."""
        return self._side.observe()

    def predict(self, offsets_rad: FloatArray) -> FloatArray:
        """Sight errors ``(frames, 2)`` at the objective's frames, offset from now on.

        ``offsets_rad``: the offset at the knots, one row each. The frames are ``T -
        window_steps`` to ``T + window_steps``, or to the episode's end if the hold counts.
        NaN where the prediction's physics diverged.
        """
        u, c = self.unwrapped_env, self.config
        first = self.end_step - c.window_steps
        last = self.last_step if c.hold_weight > 0.0 else self.end_step + c.window_steps
        errors = np.full((last - first + 1, 2), np.nan)
        with u.what_if():
            while u.step_count < last:
                u.advance(self.env_action(self.actor(self.observe()), offsets_rad))
                if not np.all(np.isfinite(u.data.qpos)):
                    break
                if u.step_count >= first:
                    errors[u.step_count - first] = u.sight_features()[:2]
        return errors

    def jacobian(self) -> FloatArray:
        """The sight error's kinematic Jacobian ``(2, joints)`` in the corrected joints, now."""
        u = self.unwrapped_env
        out = np.zeros((2, len(self._qpos)))
        step = 1e-6
        with u.what_if():
            d = u.data
            e0 = u.sight_features()[:2]
            q = d.qpos.copy()
            for k, i in enumerate(self._qpos):
                d.qpos[:] = q
                d.qpos[i] += step
                mujoco.mj_kinematics(u.model, d)
                out[:, k] = (u.sight_features()[:2] - e0) / step
        return out

    def solve(self) -> dict[str, Any]:
        """The offset for this episode and how the predicted aim error at ``T`` went, deg.

        ``predicted_aim_deg``: before the correction, then after each iteration; the offset is
        the last iteration's whose prediction stayed finite (none if the first did not). With
        the hold weighted, ``predicted_hold_deg`` is the largest error from ``T`` on, and the
        offset is that of the iteration whose objective was least (``chosen_iteration``, 0
        for none). ``offsets_rad``: the offset at each knot; ``offset_rad``: at the first (the
        correction's start).
        """
        c = self.config
        tick = time.perf_counter()
        jac = self.jacobian()
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + c.damping**2 * np.eye(2))
        knots = len(self.knot_steps)
        at_end = c.window_steps
        hold = c.hold_weight > 0.0

        def offsets(v: FloatArray) -> FloatArray:
            return np.clip(
                -(pinv @ v.reshape(knots, 2).T).T, -c.max_correction_rad, c.max_correction_rad
            )

        def degrees(sine: FloatArray) -> float:
            return math.degrees(math.asin(min(1.0, float(np.linalg.norm(sine)))))

        errors = self.predict(offsets(np.zeros(2 * knots)))
        frames = len(errors)
        weights = np.ones(frames)
        weights[2 * c.window_steps + 1 :] = math.sqrt(c.hold_weight)

        def residual(e: FloatArray) -> FloatArray:
            return (e * weights[:, None]).ravel()

        v = np.zeros(2 * knots)
        predicted = [degrees(errors[at_end])]
        held = [max(degrees(e) for e in errors[at_end:])] if hold else []
        status = "solved" if np.all(np.isfinite(errors)) else "the prediction diverged"
        # -d(residual)/dv: the kinematic identity for one knot; for more, finite differences
        sensitivity = np.tile(np.eye(2), (frames, 1)) * np.repeat(weights, 2)[:, None]
        if knots > 1 and status == "solved":
            sensitivity = np.empty((2 * frames, 2 * knots))
            h = 0.005
            r0 = residual(errors)
            for i in range(2 * knots):
                trial = self.predict(offsets(h * np.eye(2 * knots)[i]))
                if not np.all(np.isfinite(trial)):
                    status = "the prediction diverged in the finite differences"
                    break
                sensitivity[:, i] = -(residual(trial) - r0) / h
        best = (float(residual(errors) @ residual(errors)), v, 0)
        for iteration in range(1, c.iterations + 1):
            if status != "solved" or (predicted[-1] < c.tolerance_deg and not hold):
                break
            r = residual(errors)
            step = np.linalg.lstsq(sensitivity, r, rcond=None)[0]
            if not float(step @ step) > 0.0:
                break
            trial = self.predict(offsets(v + step))
            if not np.all(np.isfinite(trial)):
                status = f"the prediction diverged at iteration {iteration}"
                break
            change = residual(trial) - r
            sensitivity += np.outer(-change - sensitivity @ step, step) / float(step @ step)
            v, errors = v + step, trial
            predicted.append(degrees(errors[at_end]))
            if hold:
                held.append(max(degrees(e) for e in errors[at_end:]))
                objective = float(residual(errors) @ residual(errors))
                if objective < best[0]:
                    best = (objective, v, iteration)
        chosen = offsets(best[1] if hold else v)
        out: dict[str, Any] = {
            "status": status,
            "offset_rad": chosen[0].tolist(),
            "offsets_rad": chosen.tolist(),
            "predicted_aim_deg": predicted,
            "seconds": time.perf_counter() - tick,
        }
        if hold:
            out["predicted_hold_deg"] = held
            out["chosen_iteration"] = best[2]
        return out
