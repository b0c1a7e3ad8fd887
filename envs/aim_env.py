"""``predyn/Aim-v0``: raise the rifle and aim while standing (seed sec. 5.14, table 5.5)."""

from __future__ import annotations

from typing import ClassVar

from predyn.envs.base_env import PredynEnv
from predyn.envs.tasks import AIM
from predyn.envs.tasks.spec import TaskSpec

MANUAL = """
    **Actuation.** PD position servos (``actuation="pd"``, default): one per joint, stiffness
    ``kp = max|torque limit| / pd_saturation_rad`` (0.3 rad by default: a servo reaches its
    torque limit 0.3 rad off its target), damping ``kd = 0.1 s * kp``, force-limited to the
    model's asymmetric torque limits. Reasons: a policy that outputs posture targets keeps the
    avatar standing from the first update (with torque motors a random or zero action
    collapses it at once, which makes imitation learning of a 55-DOF body slow); MuJoCo's
    ``implicitfast`` integrator treats the servo damping implicitly, so stiff servos are stable
    at 2 ms; the torque limits are still met exactly (force limits); and the effort term does
    not depend on the choice, being computed from the realised motion by inverse dynamics and
    the NCM re-partition. ``actuation="torque"`` uses the model's torque motors instead.
    An armature of 0.01 kg m^2 is added to every hinge: without it the light segments (toes,
    hands, neck) make the 2 ms integration diverge, even in a passive fall.

    **Action** ``Box(-1, 1, (49,), float32)``, one entry per joint in the order of
    ``predyn.envs.human.joints.JOINT_NAMES``:

    ======================  ===============================================================
    actuation               meaning of ``a_j``
    ======================  ===============================================================
    ``pd``                  servo target ``l_j + (a_j + 1) / 2 (u_j - l_j)`` in the joint's
                            range ``[l_j, u_j]`` (rad)
    ``torque``              torque ``a_j * upper_j`` for ``a_j >= 0``, ``-a_j * lower_j``
                            below (N m, the model's asymmetric limits)
    ======================  ===============================================================

    **Observation** ``Box(-inf, inf, (n,), float64)``, sliced as ``observation_structure``
    says (``observation_slices`` gives the slices); "pelvis frame" is body-local:

    =======================  ====================  ===========================================
    name                     size                  content
    =======================  ====================  ===========================================
    root_height              1                     pelvis height above the ground, m
    gravity                  3                     world down direction, pelvis frame
    root_linear_velocity     3                     pelvis velocity, pelvis frame, m/s
    root_angular_velocity    3                     pelvis angular velocity, pelvis frame, rad/s
    joint_angles             49                    hinge angles, rad
    joint_velocities         49                    hinge velocities, rad/s
    end_effectors            27                    head top, wrists, foot middles, knees,
                                                   muzzle, rifle butt, from the pelvis, pelvis
                                                   frame, m
    com                      3                     CoM from the pelvis, pelvis frame, m
    com_velocity             3                     CoM velocity, pelvis frame, m/s
    area_heights             n_areas               height of each task contact area, m
    task_share               1                     time / task duration (> 1 while holding)
    phase                    n_phases              one-hot contact phase
    scheduled_areas          n_areas               1 where the schedule wants the area down
    target                   3                     target from the cyclopean eye, pelvis
                                                   frame, m
    sight                    4                     only with ``sight_observation=True``: the
                                                   target's direction in the rifle's sight
                                                   frame (``sight_features``), from the rear
                                                   sight and from the eye
    reference                58 * n_horizons       only with ``reference``: per horizon
                                                   (1 and 5 steps ahead) the joint angles
                                                   (49), root position from the pelvis in
                                                   the pelvis frame (3, m) and orientation
                                                   relative to the pelvis (first two columns
                                                   of the rotation matrix, 6)
    avatar                   5 + n_armor           stature (m), mass (100 kg), female (0/1),
                                                   backpack (100 kg), stock length (m), one
                                                   flag per armor piece of configs/armor.yaml
    =======================  ====================  ===========================================

    **Rewards.** ``_reward_terms()`` returns raw terms; the reward is
    ``sum(config.reward.scales[name] * term)`` and ``info["reward_<name>"]`` holds every
    weighted term (``info["terms"]`` the raw ones). Defaults in
    ``predyn.envs.env_config.DEFAULT_REWARD_SCALES``:

    ===============  ========  ==============================================================
    term             weight    raw term
    ===============  ========  ==============================================================
    pose             0.5       ``exp(-2 err^2)``, err: joint angles and root orientation, rad
                               (only with a reference, like the next three)
    velocity         0.05      ``exp(-0.1 err^2)``, joint velocities, rad/s
    end_effector     0.15      ``exp(-40 err^2)``, the 9 tracked points, m
    com              0.1       ``exp(-10 err^2)``, centre of mass, m
    aim              0.3       ``exp(-err^2 / (5 deg)^2)``, aim error of the sight line
                               (aiming tasks only)
    aim_fine         0         ``exp(-err^2 / (1 deg)^2)``: the same error within a degree
                               (a policy fine-tuned for precision weighs it)
    contacts         0.2       share of the scheduled contact areas touching the ground
    effort           -5e-5     ``sum tau_j^2`` (N^2 m^2) of the realised motion with the
                               contact wrenches re-partitioned by OSQP under NCM (sec. 9.3)
    discomfort       -2e-5     joint discomfort, eq. 5.11.1 with k = 5
    tipping_margin   1.0       smallest tipping margin / (body weight * stature), clipped
                               to [-1, 1]; margins are about the mean centre of the touching
                               areas (a force perturbation acts on the ground)
    slipping_margin  0.1       smallest slipping margin / body weight (moment: / (weight *
                               stature)), clipped to [-1, 1]; -1 with no support
    ncm_violation    -0.5      least balance violation of the re-partition / body weight
                               (0 when a feasible partition exists; when the ZMP is outside
                               the support polygon, ``F_z d / stature`` with ``d`` the
                               distance outside, and the effort is that of ``tau_free``)
    alive            0.1       1 per step
    ===============  ========  ==============================================================

    **Info** (every step): ``reward_<term>`` (weighted), ``terms`` (raw), ``phase``,
    ``time_s``, ``active_areas`` (scheduled and touching), ``contact_wrenches`` (n_areas, 6)
    re-partitioned ``[F; M]`` about each area centre, world (zero off the ground),
    ``joint_torques`` (49,) after the re-partition, ``margins`` (10,) in the order of
    ``predyn.envs.reference.MARGIN_NAMES`` (N, N m), ``ncm_feasible``, ``ncm_violation_n``,
    ``repartition_objective`` (``effort``; ``wrench_norm`` when the effort QP stopped short of
    feasibility; ``zmp_outside``; ``none`` without support), ``aim_error_deg``,
    ``forbidden_contact``, ``tracking_lost``, ``unstable``.

    **Episode.** Starts standing (or at the reference's first frame; with
    ``reference_init="random"`` at a frame drawn over the task's duration, with
    ``"random_with_hold"`` over the duration and the hold after it) with uniform noise of
    ``reset_noise_rad`` on joint angles and velocities. Terminates when a body part that no
    task area belongs to touches the ground off the areas (the thigh's end beside a kneeling
    knee is on the knee's area), when tracking is lost (a tracked point or the
    root more than 0.5 m from the reference) or when the physics diverges; truncation by
    ``TimeLimit`` after the task's duration plus ``hold_s`` (0.5 s), in which the schedule
    stays in its last phase and a reference at its last frame (at the default 100 Hz and
    hold; pass ``max_episode_steps`` to ``gym.make`` with another ``control_frequency_hz`` or
    ``hold_s``).

    **Arguments** (``gym.make`` keywords; a bad one raises ``InvalidEnvOption`` naming it):
    ``avatar`` (santos, santos_a, santos_c, sophia, a YAML path, an ``Avatar`` or a mapping),
    ``armor`` (pieces of configs/armor.yaml), ``stock_length_m``, ``rifle_model``, ``target``
    (a point or ``{"low": ..., "high": ...}``), ``reference`` (.npz), ``reference_init``
    (first or random), ``reward_scales``, ``control_frequency_hz`` (100), ``actuation``
    (pd), ``pd_saturation_rad`` (0.3), ``reset_noise_rad``, ``hold_s`` (0.5), ``record_path``
    (rerun ``.rrd`` per episode: bodies, sight line, contact areas, contact forces drawn at
    their NCM points; the margins go next to it in ``.margins.npz``), ``sight_observation``
    (False),
    ``render_mode`` (``rgb_array`` or ``human``).
"""


class AimEnv(PredynEnv):
    """Aim while standing: both feet stay on the ground, the rifle comes up to the target.

    The contact schedule (table 5.5) keeps ``left_sole``, ``left_toe``, ``right_sole`` and
    ``right_toe`` on the ground for the whole 1.0 s; the rifle is held at the pistol grip
    (attachment type 1). Default target (10, 0, 1.45) m.
    """

    __doc__ = (
        f"{__doc__}{MANUAL}"
        + """
    **Version history.** v0: first version.
    """
    )

    task: ClassVar[TaskSpec] = AIM
    attachment: ClassVar[int] = 1
