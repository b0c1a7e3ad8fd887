"""Aiming while standing (seed sec. 5.14, table 5.5): both feet fixed on the ground.

Table 5.5 constrains the start only to be static, so the stance is predicted with the aim:
the feet are placed where the natural point of aim puts them and stay there.
"""

from predyn.envs.tasks.spec import ContactPhase, TaskSpec

FEET = ("left_sole", "left_toe", "right_sole", "right_toe")
AIMING_COLLISIONS = (
    ("left_leg", "right_leg"),
    ("rifle_fore", "head"),
    ("rifle_fore", "torso"),
    ("left_forearm", "torso"),
    ("right_forearm", "torso"),
)
"""Feet and shins apart; the barrel and handguard clear of the head and torso; the forearms
clear of the torso (seed appendix A, sec. 6.10)."""

AIM = TaskSpec(
    name="aim",
    description="Raise the rifle from the ready position and aim while standing (table 5.5).",
    duration_s=1.0,
    phases=(ContactPhase(0.0, 1.0, FEET, "both feet on the ground"),),
    aim=True,
    hands_and_head_throughout=True,
    collisions=AIMING_COLLISIONS,
    default_target=(10.0, 0.0, 1.45),
    start="free",
    n_control=5,
    n_nodes=9,
)
