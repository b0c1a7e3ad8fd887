"""``predyn/Prone-v0``: go prone from standing (seed sec. 6.4-6.5, table 4.2)."""

from __future__ import annotations

from typing import ClassVar

from predyn.envs.aim_env import MANUAL
from predyn.envs.base_env import PredynEnv
from predyn.envs.tasks import PRONE
from predyn.envs.tasks.prone import PRONE_ATTACHMENT
from predyn.envs.tasks.spec import TaskSpec


class ProneEnv(PredynEnv):
    """Go prone: down on both knees, rifle butt, left hand and right elbow to the ground.

    The contact schedule of table 4.2 over 5.0 s (:mod:`predyn.envs.tasks.prone`): feet flat,
    heels up, knees down, toes + knees + rifle butt, knees only, + left palm, + right elbow.
    The right hand holds the stock (attachment type 2); there is no aim term. Default target
    (10, 0, 0.3) m (observed only).
    """

    __doc__ = (
        f"{__doc__}{MANUAL}"
        + """
    **Version history.** v0: first version. Within v0, before any prone policy was published,
    going prone slowed from 3.0 to 5.0 s, its feet flat for the first 0.625 s instead of
    0.125 s (:mod:`predyn.envs.tasks.prone` says why).
    """
    )

    task: ClassVar[TaskSpec] = PRONE
    attachment: ClassVar[int] = PRONE_ATTACHMENT
