"""Aiming while kneeling (seed sec. 5.12.2, tables 4.1 and 5.4).

The contact schedule of table 4.1: (a) both feet flat; (b) the right foot lifts and steps back,
the left foot alone on the ground; (c) the ball of the right foot (its toes) comes down; (d) the
right knee comes down. The left elbow rests on the left knee at the end.

The grid has as many B-spline control points as time nodes (an interpolating spline: the node
values are free and the spline supplies consistent velocities and accelerations). With fewer
control points than nodes, a foot that stays on the ground while the pelvis drops ties the leg's
spline to the inverse kinematics of the base's at every node, which it cannot follow: with 14
control points on 21 nodes IPOPT stalled at a largest violation of 3e-4 (contact slips) or
declared the problem infeasible, with 21 on 21 it met every constraint to 4e-6.
"""

from predyn.envs.tasks.aim import AIMING_COLLISIONS
from predyn.envs.tasks.spec import ContactPhase, TaskSpec, Touch

LEFT_FOOT = ("left_sole", "left_toe")

KNEEL = TaskSpec(
    name="kneel",
    description="Kneel on the right knee from standing and aim (tables 4.1, 5.4; sec. 5.12.2).",
    duration_s=3.0,
    phases=(
        ContactPhase(0.0, 0.3, (*LEFT_FOOT, "right_sole", "right_toe"), "(a) both feet"),
        ContactPhase(0.3, 0.5, LEFT_FOOT, "(b) left foot, right foot steps back"),
        ContactPhase(0.5, 0.7, (*LEFT_FOOT, "right_toe"), "(c) ball of the right foot down"),
        ContactPhase(0.7, 1.0, (*LEFT_FOOT, "right_toe", "right_knee"), "(d) right knee down"),
    ),
    aim=True,
    touches=(Touch("left_elbow", "left_knee_top", 0.03),),
    hands_and_head_throughout=True,
    collisions=AIMING_COLLISIONS,
    default_target=(10.0, 0.0, 0.95),
    n_control=15,
    mu_strategy="adaptive",
    n_nodes=15,
)
