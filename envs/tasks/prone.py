"""Going prone from standing (seed sec. 6.4-6.5, table 4.2, table 6.4; rifle attachment type 2).

The contact schedule of table 4.2, stage by stage: (a) both feet flat; (b) the heels lift, the
feet rest on their middles and toes; (c) the knees come down beside the feet; (d) the feet are
on their toes, with both knees and the rifle butt; (e), (f) both knees only; (g) the knees and
the left hand (wrist); (h) the knees, the left hand and the right elbow. The seed's two
subtasks have seven time grid points each (table 6.4), stage (d) closing the first and opening
the second, so the motion has 13 grid points evenly spread over the duration; each stage holds
from half a grid interval before its first point to half an interval after its last one.
The seed's ``LeftWrist`` GRF point is the left palm area here.

The seed does not print the duration of the motion; 3.0 s is an assumption (the two subtasks
of figure 6.1 at about 1.5 s each). The right hand holds the narrow part of the stock
(attachment type 2, table 6.8) throughout, and there is no aiming at the end.
"""

from predyn.envs.tasks.spec import ContactPhase, TaskSpec

GRID_POINTS = 13
"""Time grid points of the two subtasks of table 6.4 together (stage (d) is shared)."""


def _share(grid_point: float) -> float:
    """Time share of a (fractional) grid point, numbered from 0."""
    return min(max(grid_point / (GRID_POINTS - 1), 0.0), 1.0)


_FEET_FLAT = ("left_sole", "left_toe", "right_sole", "right_toe")
_FEET_HEELS_UP = ("left_middle", "left_toe", "right_middle", "right_toe")
_KNEES = ("left_knee", "right_knee")

PRONE_ATTACHMENT = 2
"""Rifle attachment of seed table 6.8 used while going prone: the right hand on the stock."""

PRONE = TaskSpec(
    name="prone",
    description="Go prone from standing: kneel on both knees, hand and elbow down (table 4.2).",
    duration_s=3.0,
    phases=(
        ContactPhase(_share(0), _share(0.5), _FEET_FLAT, "(a) both feet"),
        ContactPhase(_share(0.5), _share(3.5), _FEET_HEELS_UP, "(b) heels up"),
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
    default_target=(10.0, 0.0, 0.3),
    start="standing",
    n_control=12,
    n_nodes=25,
)
