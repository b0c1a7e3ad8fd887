"""How close a reference's joint torques come to the simulated servos' limits.

Run: ``python benchmarks/reference_torques.py TASK REF_OR_DATASET [--top N]``. The solver keeps
the torques within the joints' limits at the nodes and the interval points; between them the
reference's torques (its 100 Hz samples, the problem's dynamics on the B-spline) are free. The
simulation's servos saturate at those limits (``actuator_forcerange``), so where a reference
asks for more, its own actions cannot follow it and a policy that tracks it cannot either.

For each reference this prints the ``N`` joints whose torque comes nearest (or furthest past)
its limit on the side it acts: the largest share of the limit and when, and how long the
torque is above 80 % and above 100 % of it.
"""

from __future__ import annotations

import argparse

import numpy as np

from predyn.envs.human.joints import JOINT_NAMES
from predyn.rl.dataset import reference_samples
from predyn.rl.scenarios import make_scenario_env, scenario_from_reference

NEAR_SHARE = 0.8
"""A torque above this share of its limit counts as near it."""


def torque_report(task: str, reference: str, top: int) -> list[str]:
    """The lines of one reference's report (see the module docstring)."""
    slot = make_scenario_env(task, scenario_from_reference(reference, "ref"), False, "first")
    env, table = slot.unwrapped, slot.table
    assert table is not None
    ref = table.reference
    tau = ref.tau[:, 6:]
    limit = np.where(tau >= 0.0, env.torque_upper, -env.torque_lower)
    share = np.abs(tau) / limit
    dt = np.gradient(ref.times)  # each sample's share of the time
    lines = [f"{reference}: {len(ref.times)} samples over {ref.times[-1]:.2f} s"]
    for j in np.argsort(-share.max(axis=0))[:top]:
        k = int(np.argmax(share[:, j]))
        near = float(dt[share[:, j] > NEAR_SHARE].sum())
        over = float(dt[share[:, j] > 1.0].sum())
        lines.append(
            f"  {JOINT_NAMES[j]:<34} {share[k, j]:5.2f} of its limit at {ref.times[k]:.2f} s"
            f" ({tau[k, j]:+.1f} N m); above {100 * NEAR_SHARE:.0f} % for {near:.2f} s, above 100 %"
            f" for {over:.2f} s"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=("aim", "kneel", "prone"))
    parser.add_argument("reference", help="a reference .npz, a solve's folder or a dataset folder")
    parser.add_argument("--top", type=int, default=5, help="joints to show (default 5)")
    args = parser.parse_args()
    for sample in reference_samples([args.reference], include_unconverged=True):
        for line in torque_report(args.task, str(sample.reference), args.top):
            print(line)


if __name__ == "__main__":
    main()
