"""Tasks as data: duration, contact schedule, aiming requirement and default target.

A task names the contact areas (of :mod:`predyn.envs.human.contact_areas`) that are on the
ground in each phase of the motion. An area that is on the ground is fixed there: its centre
does not move and its normal points up for as long as it stays in contact (seed tables 4.1-4.3,
5.2, 5.4, 5.5). Times are shares of the task's duration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray


class InvalidTask(ValueError):
    """A task or one of its options is wrong; the message names it and what is allowed."""


@dataclass(frozen=True)
class ContactPhase:
    """Areas on the ground from ``start`` to ``end`` (shares of the duration)."""

    start: float
    end: float
    areas: tuple[str, ...]
    label: str = ""
    """The seed's name of the stage, e.g. ``"(b) left foot only"``."""
    attachment: int | None = None
    """Rifle attachment type of seed table 6.8 in this phase; ``None`` takes the task's."""


@dataclass(frozen=True)
class Touch:
    """Two sites that must meet at the end of the motion (e.g. left elbow on left knee)."""

    site_a: str
    site_b: str
    max_distance_m: float = 0.02


@dataclass(frozen=True)
class TaskSpec:
    """One motion task of the seed."""

    name: str
    description: str
    duration_s: float
    phases: tuple[ContactPhase, ...]
    aim: bool = True
    """Final-frame aiming constraints (shoulder at the butt, eye on the sight line, target)."""
    touches: tuple[Touch, ...] = ()
    default_target: tuple[float, float, float] = (10.0, 0.0, 1.4)
    """Target in the world, m; the avatar starts facing +x."""
    hands_and_head_throughout: bool = False
    """At every node, not only the last: the left hand on the handguard (both hands carry the
    rifle), its palm almost upward and across the rifle, head upright and looking forward (the
    "throughout the motion" rows of tables 5.4 and 5.5). From a standing start (rifle in the
    right hand, left arm down) they begin when the first contact phase ends."""
    left_hand_on_rifle: tuple[float, float] | None = None
    """Share interval in which the left hand holds the handguard, palm up and across the rifle
    (as in :attr:`hands_and_head_throughout`, but for a part of the motion)."""
    look_forward: tuple[float, float] | None = None
    """Share interval in which the head stays upright and looks forward."""
    attachment: int | None = None
    """Rifle attachment type of seed table 6.8 (1 pistol grip, 2 stock, 3 barrel) for phases
    that do not name their own; ``None`` keeps the rifle the avatar is given."""
    collisions: tuple[tuple[str, str], ...] = ()
    """Pairs of collision groups kept apart at every node (seed appendix A; the group names are
    those of :mod:`predyn.optim.collision`, e.g. ``("left_leg", "right_leg")``)."""
    dense_collision: tuple[float, float] | None = None
    """Share interval where collisions are likely: there the clearances are also checked
    midway between the nodes (seed sec. 6.10)."""
    foot_area: str = "left_sole"
    """The area whose direction on the ground gives the natural point of aim angle."""
    start: str = "standing"
    """``standing``: the motion starts from the standing posture (only the heading is free);
    ``free``: the start posture is predicted too (static, with the first phase's contacts);
    ``given``: the motion starts, at rest, from a posture given to the solver (the end of
    the previous part of a longer motion)."""
    body_line: tuple[str, str] | None = None
    """Two bodies whose horizontal line is the body line of the natural point of aim angle
    (seed sec. 6.12, prone); ``None`` measures it along :attr:`foot_area` instead."""
    left_hand_across: bool = True
    """The left hand across the rifle wherever it holds the handguard (tables 5.4, 5.5); aiming
    prone (table 6.11) asks only for the left palm under the barrel."""
    base_pitch_deg: float = 0.0
    """Pitch of the frame the solver's base angles are measured about: 90 for a body lying on
    its front (the Z-Y-X angles are singular at a pitch of 90 deg)."""
    n_control: int = 8
    n_nodes: int = 16
    mu_strategy: Literal["monotone", "adaptive"] = "monotone"
    """IPOPT's rule for the barrier parameter of this task's problems (the solver config may
    override it). Kneeling takes ``adaptive``: measured, its motion then ends Solve_Succeeded
    at a lower objective (3.48 against 3.86 after 385 against 261 iterations) and its final
    posture reaches the deep kneel (objective 2.374 against 2.660, right knee at 130 against
    68 deg); the monotone rule is what the other tasks were measured with."""

    def final_posture(self) -> TaskSpec:
        """The task reduced to its final posture: the last phase's contacts, held still.

        Solving it first gives the full motion a balanced end posture to start from.
        """
        last = self.phases[-1]
        return replace(
            self,
            name=f"{self.name}_posture",
            description=f"final posture of {self.name}",
            duration_s=1.0,
            phases=(ContactPhase(0.0, 1.0, last.areas, last.label),),
            start="free",
            n_control=4,
            n_nodes=3,
        )

    def part(self, span: tuple[float, float], name: str, **changes: object) -> TaskSpec:
        """The stretch ``span = (start, end)`` of this task (shares) as a task of its own.

        Its phases are the ones overlapping the stretch, clipped and rescaled to ``[0, 1]``;
        the duration shrinks in proportion; ``changes`` replace further fields.
        """
        start, end = span
        if not 0.0 <= start < end <= 1.0:
            raise InvalidTask(f"{self.name}: part [{start}, {end}] is not inside [0, 1]")
        length = end - start
        phases = tuple(
            replace(
                p,
                start=max(0.0, (p.start - start) / length),
                end=min(1.0, (p.end - start) / length),
            )
            for p in self.phases
            if p.end > start + 1e-9 and p.start < end - 1e-9
        )
        fields: dict[str, object] = {
            "name": name,
            "duration_s": self.duration_s * length,
            "phases": phases,
        }
        fields.update(changes)
        return replace(self, **fields)  # type: ignore[arg-type]

    def hold_intervals(self) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
        """Share intervals of the left hand on the rifle and of looking forward.

        :attr:`hands_and_head_throughout` sets both: from the start, or, from a standing start
        (rifle in the right hand, left arm down), from the end of the first contact phase.
        """
        hand, head = self.left_hand_on_rifle, self.look_forward
        if self.hands_and_head_throughout:
            first = self.phases[0].end if self.start == "standing" else 0.0
            hand = hand or (first, 1.0)
            head = head or (first, 1.0)
        return hand, head

    def attachment_at(self, share: float) -> int | None:
        """Rifle attachment type at a time share (the phase's, else the task's)."""
        return self.phase_at(share).attachment or self.attachment

    def phase_at(self, share: float) -> ContactPhase:
        """The contact phase at a time share in [0, 1] (half-open but the last)."""
        for i, phase in enumerate(self.phases):
            last = i == len(self.phases) - 1
            if phase.start <= share < phase.end or (last and share <= phase.end):
                return phase
        raise InvalidTask(f"{self.name}: no contact phase covers t/T = {share:.3f}")

    def areas_at(self, share: float) -> tuple[str, ...]:
        """Areas on the ground at a time share in [0, 1] (phases are half-open but the last)."""
        return self.phase_at(share).areas

    def all_areas(self) -> tuple[str, ...]:
        """Every area that is on the ground at some time, in first-use order."""
        seen: dict[str, None] = {}
        for phase in self.phases:
            for area in phase.areas:
                seen.setdefault(area, None)
        return tuple(seen)

    def contact_matrix(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """``(n_nodes, n_areas)`` booleans: which of :meth:`all_areas` touch at each node."""
        areas = self.all_areas()
        out = np.zeros((len(times), len(areas)), dtype=bool)
        for k, t in enumerate(times):
            active = self.areas_at(float(t) / self.duration_s)
            out[k] = [a in active for a in areas]
        return out
