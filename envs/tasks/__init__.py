"""Aim, kneel and prone tasks: phases, contact schedules, targets and constraints as data."""

from predyn.envs.tasks.aim import AIM
from predyn.envs.tasks.kneel import KNEEL
from predyn.envs.tasks.prone import PRONE
from predyn.envs.tasks.spec import ContactPhase, InvalidTask, TaskSpec, Touch

TASKS: dict[str, TaskSpec] = {task.name: task for task in (AIM, KNEEL, PRONE)}
"""Every task by name."""


def get_task(name: str) -> TaskSpec:
    """A task by name, with an error that lists the tasks there are."""
    try:
        return TASKS[name]
    except KeyError:
        raise InvalidTask(f"unknown task {name!r}; tasks: {', '.join(TASKS)}") from None


__all__ = [
    "AIM",
    "KNEEL",
    "PRONE",
    "TASKS",
    "ContactPhase",
    "InvalidTask",
    "TaskSpec",
    "Touch",
    "get_task",
]
