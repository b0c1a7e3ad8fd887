"""``predyn/Kneel-v0``: kneel on the right knee and aim (seed sec. 5.12.2, tables 4.1, 5.4)."""

from __future__ import annotations

from typing import ClassVar

from predyn.envs.aim_env import MANUAL
from predyn.envs.base_env import PredynEnv
from predyn.envs.tasks import KNEEL
from predyn.envs.tasks.spec import TaskSpec


class KneelEnv(PredynEnv):
    """Kneel from standing and aim: the right foot steps back, its toes and the knee go down.

    The contact schedule of table 4.1 over the task's duration (``KNEEL.duration_s``): (a) both
    feet, (b) the left foot alone while the right foot steps back, (c) the ball of the right
    foot (``right_toe``) down, (d) the right knee down. The rifle is held at the pistol grip
    (type 1). Default target (10, 0, 0.95) m.
    """

    __doc__ = (
        f"{__doc__}{MANUAL}"
        + """
    **Version history.** v0: first version. The kneeling knee's collision shape (the shank's,
    at the knee's area) changed within v0, before any kneel policy was published.
    """
    )

    task: ClassVar[TaskSpec] = KNEEL
    attachment: ClassVar[int] = 1
