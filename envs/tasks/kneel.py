"""Aiming while kneeling (seed sec. 5.12.2, tables 4.1 and 5.4).

The contact schedule of table 4.1: (a) both feet flat; (b) the right foot lifts and steps back,
the left foot alone on the ground; (c) the ball of the right foot (its toes) comes down; (d) the
right knee comes down. The left elbow rests on the left knee at the end.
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
    collisions=AIMING_COLLISIONS,
    default_target=(10.0, 0.0, 0.95),
    n_control=14,
    n_nodes=21,
)
