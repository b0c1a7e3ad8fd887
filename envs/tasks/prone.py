"""Stand, go prone and aim while prone (seed ch. 6: sec. 6.3-6.11, tables 4.2, 6.1-6.11).

**Going prone** (:data:`PRONE`, the schedule of table 4.2 stage by stage): (a) both feet flat;
(b) the heels lift, the feet rest on their balls and toes; (c) the knees come down beside the
feet; (d) the feet are on their toes, with both knees and the rifle butt; (e), (f) both knees
only; (g) the knees and the left hand (wrist); (h) the knees, the left hand and the right
elbow. The seed's two subtasks have seven time grid points each (table 6.4), stage (d) closing
the first and opening the second, so the motion has 13 grid points evenly spread over the
duration; each stage holds from half a grid interval before its first point to half an
interval after its last one, but (a), which holds to grid point 1.5 instead of 0.5 (below).
The seed's ``LeftWrist`` GRF point is the left palm area here.
With the heels up the feet rest on their balls: the seed's GRF points ``LeftMiddle`` and
``RightMiddle`` with a support hull from the front of the sole (``MiddleOuter``) to the toe
tips (figure 6.1 (b), (c)) are the toe areas here (ball of the foot to the toe tips); the
middle areas could only lie flat with the heels nearly down.
The right hand holds the narrow part of the stock (attachment type 2, table 6.8) throughout.

The solver takes going prone as the seed's two optimisation problems (tables 6.2, 6.3):
:data:`GOING_PRONE_1` (stages (a)-(d), ending static with the rifle butt down) and
:data:`GOING_PRONE_2` (stages (d)-(h)), the second starting at rest where the first ends, so
position, velocity and acceleration are continuous where they meet.

**Aim while prone** (:data:`AIM_PRONE`, tables 6.7, 6.9-6.11): one problem in three parts with
the rifle attachment switching from type 2 (right hand on the stock) to type 3 (left hand on
the barrel) to type 1 (right hand on the pistol grip); where it switches the rifle does not
move (continuity of rifle motion, sec. 6.9). Part 1 (tables 6.7, 6.9): the left hand, down
at the start with the knees and the right elbow, leaves the ground for the barrel as the left
elbow lands ("left hand under the barrel", "left elbow touches ground"); part 2 (table 6.10):
the left elbow static, the hips come down and the right hand moves from the stock to the
pistol grip; part 3 (table 6.11): both elbows down ("right elbow touches ground"), the rifle is
shouldered and aimed, ending static with the left palm under the barrel (table 6.11 asks no
more of the left hand: :attr:`TaskSpec.left_hand_across` is off). The knees stay where going
prone put them (table 6.3 fixes them; the prone body lies forward of them).

One departure from table 6.9, whose right elbow stays static through part 1: our going prone
ends with the right elbow 0.2 m ahead of the knees, where lying prone and aiming puts it about
1.1 m ahead, and our contact areas do not slide; the hips can only come down ahead of the knees
once the right elbow is up, so it lifts with the left hand (at 0.3) and lands again to aim.
With the elbow down until the hips land, or the hips down while it is static, IPOPT stopped
at local infeasibilities (the right elbow's or the hips' no-slip rows off by 0.1-0.3 m).

Assumed where the seed does not print it: the durations (5.0 s of going prone, the two
subtasks of figure 6.1 at 2.5 s each; 4.0 s of aiming while prone, in which the hips
travel half a metre forward and down), the hips on the ground from part 2 on (the prone
firing position lies on the front of the pelvis), and the share of each part (0.4, 0.3, 0.3).
The left hand stays down for the first 0.3: the motion starts at rest, and with the hips
landing by the second node IPOPT stopped at a local infeasibility.

Going prone was 3.0 s with the heels up from grid point 0.5, 0.125 s after the standing start
at rest. Between the nodes that cannot be balanced: standing, the centre of mass is 0.13 m
behind the toe areas (santos), and pushing on the heels, 0.06 m behind it, accelerates it
forward at 0.6 m/s^2 at most, 5 mm in 0.125 s. With the base's equilibrium
and the torque limits at the interval midpoints as well (``interval_points=1``), going prone 1
then ended locally infeasible 0.014 from the constraints (the toes' ground rows where the
heels lift), the left knee at its torque limit; 2.5 s a part with the feet flat to grid point
1.5 (heels up at 0.625 s, knees down at 1.46 s) brought that to 1.5e-4.
"""

import math

from predyn.envs.tasks.spec import ContactPhase, TaskSpec

PRONE_TURN_DEG = 30.0
"""The firer stands facing the target and turns this far to his right before going prone
(seed sec. 6.2, step 1), deg."""
PRONE_TARGET_M = (
    10.0 * math.cos(math.radians(PRONE_TURN_DEG)),
    10.0 * math.sin(math.radians(PRONE_TURN_DEG)),
    0.3,
)
"""Default target of the stand-to-prone-to-aim task, world frame, m: 10 m out, 0.3 m up and
:data:`PRONE_TURN_DEG` to the left of the standing heading (+x), so that the standing start is
the firer already turned to his right."""

GRID_POINTS = 13
"""Time grid points of the two subtasks of table 6.4 together (stage (d) is shared)."""


def _share(grid_point: float) -> float:
    """Time share of a (fractional) grid point, numbered from 0."""
    return min(max(grid_point / (GRID_POINTS - 1), 0.0), 1.0)


_FEET_FLAT = ("left_sole", "left_toe", "right_sole", "right_toe")
_FEET_HEELS_UP = ("left_toe", "right_toe")
_KNEES = ("left_knee", "right_knee")
_HIPS = ("left_hip", "right_hip")

PRONE_ATTACHMENT = 2
"""Rifle attachment of seed table 6.8 used while going prone: the right hand on the stock."""

PRONE_COLLISIONS = (
    ("left_leg", "right_leg"),
    ("rifle_fore", "head"),
    ("rifle_fore", "torso"),
)
"""Legs apart; the barrel and handguard clear of the head and the torso (sec. 6.10)."""

PRONE = TaskSpec(
    name="prone",
    description="Go prone from standing: kneel on both knees, hand and elbow down (table 4.2).",
    duration_s=5.0,
    phases=(
        ContactPhase(_share(0), _share(1.5), _FEET_FLAT, "(a) both feet"),
        ContactPhase(_share(1.5), _share(3.5), _FEET_HEELS_UP, "(b) heels up"),
        ContactPhase(_share(3.5), _share(5.5), (*_FEET_HEELS_UP, *_KNEES), "(c) knees down"),
        ContactPhase(
            _share(5.5),
            _share(6.5),
            ("left_toe", "right_toe", *_KNEES, "rifle_butt"),
            "(d) toes, knees and rifle butt",
        ),
        ContactPhase(_share(6.5), _share(10.5), _KNEES, "(e), (f) both knees"),
        ContactPhase(_share(10.5), _share(11.5), (*_KNEES, "left_palm"), "(g) left hand down"),
        ContactPhase(
            _share(11.5), _share(12), (*_KNEES, "left_palm", "right_elbow"), "(h) right elbow down"
        ),
    ),
    aim=False,
    default_target=PRONE_TARGET_M,
    start="standing",
    attachment=PRONE_ATTACHMENT,
    collisions=PRONE_COLLISIONS,
    foot_area="left_toe",
    n_control=12,
    n_nodes=25,
)

GOING_PRONE_1 = PRONE.part(
    (0.0, 0.5),
    "going_prone_1",
    description="Going prone, problem 1 (table 6.2): down on both knees, rifle butt down.",
    start="given",  # standing at the origin facing +x: turned 30 deg right of the target
    left_hand_on_rifle=(_share(3.5) / 0.5, 1.0),  # from stage (c): the knees down
    look_forward=(0.0, 1.0),
    n_control=15,
    n_nodes=15,
)
"""Stages (a)-(d), looking forward; the left hand under the barrel once the knees are down
(from the standing start, left arm down, it has stages (a) and (b) to get there). 15 nodes as
15 control points: with 11, IPOPT reached the constraints but stalled there, its dual residual
oscillating."""

GOING_PRONE_2 = PRONE.part(
    (0.5, 1.0),
    "going_prone_2",
    description="Going prone, problem 2 (table 6.3): left hand, then right elbow down.",
    start="given",
    look_forward=(0.0, 1.0),
    n_control=15,
    n_nodes=15,
)
"""Stages (d)-(h), from the end of problem 1; the left hand lets go of the barrel (stage 4)."""

AIM_PRONE = TaskSpec(
    name="aim_prone",
    description="Aim while prone (tables 6.7, 6.9-6.11): the rifle from hand to hand, aim.",
    duration_s=4.0,
    phases=(
        ContactPhase(0.0, 0.3, (*_KNEES, "left_palm", "right_elbow"), "1: left hand down", 2),
        ContactPhase(0.3, 0.4, (*_KNEES, "left_elbow"), "1-2: left elbow down, hand up", 2),
        ContactPhase(0.4, 0.7, (*_KNEES, *_HIPS, "left_elbow"), "2-3: hips down, grip", 3),
        ContactPhase(
            0.7, 1.0, (*_KNEES, *_HIPS, "left_elbow", "right_elbow"), "3-4: elbows down, aim", 1
        ),
    ),
    aim=True,
    look_forward=(0.0, 1.0),
    collisions=(
        ("rifle_fore", "head"),
        ("rifle_fore", "torso"),
        ("left_leg", "right_leg"),
    ),
    dense_collision=(0.3, 1.0),
    default_target=PRONE_TARGET_M,
    start="given",
    body_line=("pelvis", "thorax_upper"),
    left_hand_across=False,  # table 6.11: "left palm under the barrel" only
    base_pitch_deg=90.0,
    n_control=13,
    n_nodes=13,
)

STAND_PRONE_AIM = (GOING_PRONE_1, GOING_PRONE_2, AIM_PRONE)
"""The parts of ``predyn solve prone``, solved in order, each starting where the last ends."""
