"""Where a reference's body meets the ground as MuJoCo's collision shapes have it.

Run: ``python benchmarks/reference_ground.py TASK REF_OR_DATASET``. The solver keeps its
contact areas' sites on the ground and its ground sites above it; the simulation collides whole
shapes. For each reference this poses the model at every 100 Hz sample and prints:

- each body's deepest penetration of the ground (MuJoCo's contact distance) and when, marked
  where the shape is one a contact area down at that time carries (the solver's
  ``carried_shapes``, allowed 10 mm into the ground: a kneeling leg's shin and thigh, a
  standing foot and shin);
- for the areas the schedule has down, how far their sites leave the ground (up and down)
  and how far a flat one tilts, over the samples between the nodes too.

A shape deep in the ground where the schedule has nothing down, or a standing foot that rises
or tilts between the nodes, is a reference the simulated body cannot follow exactly.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np

from predyn.optim.collision import carried_shapes
from predyn.optim.problem import FLAT_AREA_SUFFIXES
from predyn.rl.dataset import load_dataset
from predyn.rl.scenarios import make_scenario_env, scenario_from_reference


def ground_report(task: str, reference: str) -> list[str]:
    """The lines of one reference's report (see the module docstring)."""
    slot = make_scenario_env(task, scenario_from_reference(reference, "ref"), False, "first")
    env, table = slot.unwrapped, slot.table
    assert table is not None
    m, d, ref = env.model, env.data, table.reference
    deepest: dict[str, tuple[float, float, bool]] = {}
    area_geoms = [
        {m.geom(g).id for g in carried_shapes(m, m.body(m.site_bodyid[site]).name)}
        for site in env.area_sites
    ]
    heights: dict[str, list[float]] = {n: [] for n in env.area_names}
    tilts: dict[str, list[float]] = {n: [] for n in env.area_names}
    flat = {n: n.endswith(FLAT_AREA_SUFFIXES) for n in env.area_names}  # as the solver has them
    for k, t in enumerate(ref.times):
        d.qpos[:] = ref.qpos[k]
        mujoco.mj_forward(m, d)
        areas = zip(area_geoms, ref.active[k], strict=True)
        carried = set().union(*(geoms for geoms, on in areas if on))
        for i in range(d.ncon):
            c = d.contact[i]
            for g in (c.geom1, c.geom2):
                body = m.body(m.geom_bodyid[g]).name
                if body != "world" and c.dist < deepest.get(body, (0.0, 0.0, False))[0]:
                    deepest[body] = (float(c.dist), float(t), g in carried)
        for name, site, down in zip(env.area_names, env.area_sites, ref.active[k], strict=True):
            if down:
                heights[name].append(float(d.site_xpos[site][2]))
                normal_z = float(d.site_xmat[site].reshape(3, 3)[2, 2])
                tilts[name].append(float(np.degrees(np.arccos(min(1.0, normal_z)))))
    carries = " (an area down carries it)"
    lines = [
        f"  {body}: {1000 * dist:+.1f} mm at {t:.2f} s" + (carries if on else "")
        for body, (dist, t, on) in sorted(deepest.items(), key=lambda item: item[1][0])
    ]
    for name in env.area_names:
        if heights[name]:
            h = 1000 * np.asarray(heights[name])
            tilt = f", tilted up to {max(tilts[name]):.2f} deg" if flat[name] else ""
            lines.append(f"  {name} while down: {h.min():+.1f} to {h.max():+.1f} mm{tilt}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("task", choices=("aim", "kneel", "prone"))
    parser.add_argument("reference", help="a reference .npz or a dataset folder")
    args = parser.parse_args()
    path = Path(args.reference)
    references = [str(s.reference) for s in load_dataset(path)] if path.is_dir() else [str(path)]
    for reference in references:
        print(f"{reference}: deepest into the ground, by body")
        print("\n".join(ground_report(args.task, reference)), flush=True)


if __name__ == "__main__":
    main()
