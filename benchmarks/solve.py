"""Solve times of the predictive-dynamics solver, cold and warm-started, and its contact checks.

    python benchmarks/solve.py [--tasks aim kneel prone] [--coarse]

For each task at its default target: the time to build the NLP and its exact derivatives, the
cold solve (from the inverse-kinematics guess) and a warm solve from that solution for a
neighbouring target (0.5 m to the left, 0.1 m up); iterations; whether every node meets NCM,
friction (mu = 0.8) and torsion to 1e-6 of body weight; and the natural-point-of-aim angle next
to the seed's (about 30 degrees standing, 42 kneeling) and the field manual's (45 kneeling).
With ``--zmp``, the same task is solved with the ZMP method too (sec. 4.6) and the ratio of
the two efforts and the ZMP method's NCM violations are printed (the seed's chapter 9
comparison, on our own motion). ``prone`` (stand, go prone, aim while prone: three problems in
a row) is solved cold only, the later parts' solvers built ahead on the second core: the
progress with its clock, the time of each part and of the whole against the goal of 15
minutes, and the natural point of aim (body line to target line, seed ~54 deg).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import get_task
from predyn.optim.predict import predict
from predyn.optim.problem import SolverConfig

SEED_NPOA_DEG = {"aim": 30.0, "kneel": 42.0, "prone": 54.0}
PRONE_GOAL_S = 15 * 60.0
FIELD_MANUAL_NPOA_DEG = {"kneel": 45.0}
NEIGHBOUR_OFFSET_M = np.array([0.0, 0.5, 0.1])


def main() -> None:
    """Run the benchmark and print one block per task."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks", nargs="+", default=["aim"], choices=["aim", "kneel", "prone"]
    )
    parser.add_argument("--coarse", action="store_true", help="5 nodes, 4 control points")
    parser.add_argument("--zmp", action="store_true", help="also solve with the ZMP method")
    args = parser.parse_args()
    grid = {"n_nodes": 5, "n_control": 4} if args.coarse else {}
    human = HumanModel()
    for name in args.tasks:
        if name == "prone":
            prone(human, SolverConfig(**grid))
            continue
        task = get_task(name)
        config = SolverConfig(**grid)
        start = time.perf_counter()
        cold = predict(name, human, None, config)
        cold_total = time.perf_counter() - start
        start = time.perf_counter()
        near = np.asarray(task.default_target) + NEIGHBOUR_OFFSET_M
        warm = predict(name, human, near, config, warm=cold)
        warm_total = time.perf_counter() - start
        weight = cold.problem.weight
        print(f"== {name} ({cold.problem.grid.n_nodes} nodes, "
              f"{cold.problem.grid.n_control} control points)")
        print(f"cold: {cold.solution.status}, {cold.solution.iterations} iterations, "
              f"solve {cold.solution.seconds:.1f} s, with build {cold_total:.1f} s")
        print(f"warm: {warm.solution.status}, {warm.solution.iterations} iterations, "
              f"solve {warm.solution.seconds:.1f} s, with build {warm_total:.1f} s; "
              f"ratio cold/warm solve {cold.solution.seconds / warm.solution.seconds:.1f}")
        for label, p in (("cold", cold), ("warm", warm)):
            ok = p.figures.ncm_violation_max <= 1e-6 * weight
            print(f"{label}: NCM/friction/torsion rows violated by at most "
                  f"{p.figures.ncm_violation_max:.2e} N ({'ok' if ok else 'NOT ok'} at 1e-6 of "
                  f"body weight); friction ratio {p.figures.max_friction_ratio:.3f}; smallest NCM "
                  f"margin {p.figures.min_ncm_margin_m * 1000:.1f} mm")
        seed = SEED_NPOA_DEG.get(name)
        manual = FIELD_MANUAL_NPOA_DEG.get(name)
        print(f"natural point of aim: {cold.report['npoa_angle_deg']:.1f} deg (seed ~{seed} deg"
              + (f", field manual {manual} deg" if manual else "") + ")")
        if args.zmp:
            zmp = predict(name, human, None, SolverConfig(**grid, contact="zmp"))
            ratio = zmp.solution.effort / cold.solution.effort
            print(f"ZMP method: {zmp.solution.status}, {zmp.solution.iterations} iterations; "
                  f"effort ZMP / NCM = {ratio:.2f}; NCM rows violated by up to "
                  f"{zmp.figures.ncm_violation_max:.1f} N, smallest NCM margin "
                  f"{zmp.figures.min_ncm_margin_m * 1000:.0f} mm (NCM method: "
                  f"{cold.figures.min_ncm_margin_m * 1000:.1f} mm)")


def prone(human: HumanModel, config: SolverConfig) -> None:
    """Stand, go prone, aim while prone, cold: each part's time and the whole's."""
    start = time.perf_counter()

    def progress(line: str) -> None:
        print(f"[{time.perf_counter() - start:6.0f} s] {line}", flush=True)

    result = predict("prone", human, None, config, progress=progress)
    total = time.perf_counter() - start
    print(f"== prone ({len(result.parts)} of 3 parts solved)")
    for problem, solution in result.parts:
        print(f"{problem.task.name}: {solution.status}, {solution.iterations} iterations, "
              f"solve {solution.seconds:.1f} s, largest violation {solution.max_violation:.1e}")
    goal = "met" if total <= PRONE_GOAL_S and result.report["success"] else "not met"
    print(f"whole: {total:.0f} s with the builds (goal {PRONE_GOAL_S / 60:.0f} min: {goal})")
    if result.report["success"]:
        print(f"natural point of aim: {result.report['npoa_angle_deg']:.1f} deg "
              f"(seed ~{SEED_NPOA_DEG['prone']:.0f} deg)")


if __name__ == "__main__":
    main()
