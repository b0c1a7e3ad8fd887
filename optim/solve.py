"""Solve a predictive-dynamics problem with IPOPT (bundled with CasADi, MUMPS), warm-startable."""

from __future__ import annotations

import io
import multiprocessing
import time
import traceback
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from predyn.envs.human.model import HumanModel
from predyn.envs.tasks import TaskSpec
from predyn.optim.dynamics import N_BASE, qpos_from_coordinates
from predyn.optim.problem import PredictiveProblem, SolverConfig

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class SolveFailed(RuntimeError):
    """IPOPT ended without a solution that meets the constraints (the message says why)."""


class SolverProcessDied(RuntimeError):
    """A :class:`SolverProcess` ended before it answered (killed, or out of memory)."""


class Solution(NamedTuple):
    """A solved motion: the trajectory at the time nodes and the solver's statistics."""

    times: NDArray[np.float64]  # (N,)
    q: NDArray[np.float64]  # (N, nv) solver coordinates (Euler base)
    qd: NDArray[np.float64]  # (N, nv)
    qdd: NDArray[np.float64]  # (N, nv)
    qpos: NDArray[np.float64]  # (N, nq) MuJoCo coordinates
    tau: NDArray[np.float64]  # (N, nv); rows 0-5 are the base residual (zero when balanced)
    wrenches: NDArray[np.float64]  # (N, n_areas, 6) world frame, about each area's centre
    active: NDArray[np.bool_]  # (N, n_areas)
    area_names: tuple[str, ...]
    effort: float  # integral of the sum of squared joint torques, N^2 m^2 s
    discomfort: float  # eq. 5.11.1
    objective: float
    status: str
    success: bool
    iterations: int
    seconds: float
    max_violation: float  # largest constraint violation
    x: NDArray[np.float64]  # decision vector, for warm starts
    lam_g: NDArray[np.float64]
    lam_x: NDArray[np.float64]


def _ipopt_options(problem: PredictiveProblem, warm: bool) -> dict[str, Any]:
    cfg = problem.config
    opts: dict[str, Any] = {
        "ipopt.max_iter": cfg.max_iter,
        "ipopt.tol": cfg.tol,
        "ipopt.constr_viol_tol": cfg.constraint_tol,
        "ipopt.acceptable_tol": cfg.acceptable_tol,
        "ipopt.acceptable_iter": cfg.acceptable_iter,
        "ipopt.acceptable_obj_change_tol": cfg.acceptable_obj_change_tol,
        "ipopt.acceptable_constr_viol_tol": cfg.constraint_tol,
        "ipopt.print_level": cfg.print_level,
        "ipopt.hessian_approximation": cfg.hessian,
        "ipopt.mu_strategy": cfg.mu_strategy or problem.task.mu_strategy,
        "ipopt.linear_solver": "mumps",
        "ipopt.sb": "yes",
        "print_time": False,
    }
    if cfg.print_level:
        opts["ipopt.print_frequency_iter"] = 10
    if warm:
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.mu_init": 1e-4,
            }
        )
    return opts


def build_solver(problem: PredictiveProblem, warm: bool = False) -> ca.Function:
    """The IPOPT solver of ``problem`` (building its exact derivatives takes most of the time).

    The target is a parameter, so one solver serves every target of the same problem. With
    the exact Hessian and ``config.hessian_threads > 1``, the Hessian is
    :func:`split_hessian`'s.
    """
    nlp = {"x": problem.x, "f": problem.f, "g": problem.g, "p": problem.p}
    options = _ipopt_options(problem, warm)
    threads = problem.config.hessian_threads
    if problem.config.hessian == "exact" and threads > 1:
        options["hess_lag"] = split_hessian(problem, threads)
    return ca.nlpsol("predictive_dynamics", "ipopt", nlp, options)


def hessian_parts(problem: PredictiveProblem, n_parts: int) -> list[tuple[list[int], list[int]]]:
    """The Lagrangian's rows and objective terms cut into ``n_parts`` runs of time nodes.

    Each part is ``(rows of g, indices into problem.objective_terms)`` of consecutive nodes
    (:meth:`~predyn.optim.problem.PredictiveProblem.lagrangian_nodes`); the cuts fall where
    the parts' expressions are about equally large (SX instructions; each node's dynamics
    dominates its part's Hessian). Every row and term is in exactly one part.
    """
    row_nodes, term_nodes = problem.lagrangian_nodes()
    n_nodes = problem.grid.n_nodes
    n_parts = max(1, min(n_parts, n_nodes))
    sizes = []
    for k in range(n_nodes):
        rows = np.flatnonzero(row_nodes == k).tolist()
        terms = [problem.objective_terms[i] for i in np.flatnonzero(term_nodes == k)]
        expr = ca.vertcat(problem.g[rows], *terms)
        sizes.append(ca.Function("node", [problem.x, problem.p], [expr]).n_instructions())
    cumulative = np.cumsum(sizes)
    ends = [
        int(np.argmin(np.abs(cumulative - cumulative[-1] * j / n_parts))) + 1
        for j in range(1, n_parts)
    ]
    bounds = [0, *sorted(set(ends)), n_nodes]
    return [
        (
            np.flatnonzero((row_nodes >= lo) & (row_nodes < hi)).tolist(),
            np.flatnonzero((term_nodes >= lo) & (term_nodes < hi)).tolist(),
        )
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
        if lo < hi
    ]


def split_hessian(problem: PredictiveProblem, n_parts: int) -> ca.Function:
    """The Hessian of the Lagrangian, upper triangle, as parts evaluated in parallel threads.

    ``sigma f + lam^T g`` is the sum of the parts of :func:`hessian_parts` (each its rows'
    terms of ``lam^T g`` and its objective terms times ``sigma``), so its Hessian is the sum
    of theirs: one exact SX Hessian per part, all evaluated at once by CasADi's threaded map,
    then added. IPOPT's ``hess_lag`` signature: ``(x, p, lam_f, lam_g) -> hess_gamma_x_x``.
    """
    x, p = problem.x, problem.p
    sigma = ca.SX.sym("lam_f")
    lam = ca.SX.sym("lam_g", problem.g.shape[0])
    hessians: list[Any] = []
    for rows, terms in hessian_parts(problem, n_parts):
        objective = ca.sum1(ca.vertcat(*[problem.objective_terms[i] for i in terms]))
        lagrangian = sigma * objective + ca.dot(lam[rows], problem.g[rows])
        hessians.append(ca.triu(ca.hessian(lagrangian, x)[0]))
    pattern = hessians[0].sparsity()
    for h in hessians[1:]:
        pattern = pattern.unite(h.sparsity())
    parts = [
        ca.Function(f"hess_part_{j}", [x, p, sigma, lam], [ca.project(h, pattern)])
        for j, h in enumerate(hessians)
    ]
    n = len(parts)
    xs, ps = ca.MX.sym("x", x.shape[0]), ca.MX.sym("p", p.shape[0])
    sigmas, lams = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", problem.g.shape[0])
    if n == 1:
        total = parts[0](xs, ps, sigmas, lams)
    else:
        switch = ca.Function.conditional("hess_part", parts[:-1], parts[-1])
        each = switch.map(n, "thread", n)(
            ca.DM(np.arange(n)[None, :]),
            *(ca.repmat(v, 1, n) for v in (xs, ps, sigmas, lams)),
        )
        nx = x.shape[0]
        total = each[:, :nx]
        for j in range(1, n):
            total = total + each[:, j * nx : (j + 1) * nx]
    return ca.Function(
        "nlp_hess_l",
        [xs, ps, sigmas, lams],
        [total],
        ["x", "p", "lam_f", "lam_g"],
        ["hess_gamma_x_x"],
    )


def solver_key(problem: PredictiveProblem, warm: bool) -> tuple[str, ...]:
    """What a built solver of ``problem`` depends on: all of the problem but its target and start.

    The task, avatar, rifle and configuration (as their values), and whether the solver warm
    starts (IPOPT's options differ). The target is the solver's parameter and the start
    posture the bounds of its start rows (:func:`solver_inputs`).
    """
    return (
        repr(problem.task),
        repr(problem.human.avatar),
        repr(problem.human.rifle),
        repr(problem.config),
        "warm" if warm else "cold",
    )


def solve(
    problem: PredictiveProblem,
    x0: NDArray[np.float64],
    warm: Solution | None = None,
    solver: ca.Function | None = None,
) -> Solution:
    """Solve from the decision vector ``x0``; with ``warm``, also reuse its multipliers.

    ``solver`` (from :func:`build_solver`) skips rebuilding the derivatives.
    """
    if solver is None:
        solver = build_solver(problem, warm is not None)
    return _solution(problem, *_run(solver, solver_inputs(problem, x0, warm)))


def solver_inputs(
    problem: PredictiveProblem, x0: NDArray[np.float64], warm: Solution | None = None
) -> dict[str, NDArray[np.float64]]:
    """The numbers IPOPT solves ``problem`` with: start point, bounds, target, multipliers.

    The start posture of a part of a chain enters here only (the start rows' bounds), not the
    solver: one built for a part serves every start posture of it. A warm start's multipliers
    are passed only where they are this problem's (a solve of the same variables with other
    rows, such as one from before a change of the contact rows, starts from its motion alone).
    """
    args = {
        "x0": np.asarray(x0, dtype=float),
        "lbx": problem.lbx,
        "ubx": problem.ubx,
        "lbg": problem.lbg,
        "ubg": problem.ubg,
        "p": problem.target,
    }
    if warm is not None and warm.lam_x.size == problem.lbx.size:
        args["lam_x0"] = warm.lam_x
        if warm.lam_g.size == problem.lbg.size:
            args["lam_g0"] = warm.lam_g
    return args


def _run(
    solver: ca.Function, inputs: dict[str, NDArray[np.float64]]
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]], dict[str, Any], float]:
    """Call IPOPT: the solution vector, its outputs as arrays, the statistics, the seconds."""
    start = time.perf_counter()
    out = solver(**inputs)
    seconds = time.perf_counter() - start
    arrays = {k: np.asarray(v).ravel() for k, v in out.items()}
    return arrays["x"], arrays, solver.stats(), seconds


class SolverProcess:
    """IPOPT solvers of one or more tasks built and run in a child process, to overlap work.

    Building a solver (its exact derivatives) takes a minute or more for the prone parts, on
    one core. Started while this process solves the first part of a chain, the child builds
    the later parts' solvers in turn on the second core; each later part is then solved in
    the child, which sends back what IPOPT returned. The child builds each problem with the
    task's own start posture: a solver serves every target and start posture of its problem
    (:func:`solver_inputs`), so it can be built before the start is known.

    A context manager; :meth:`close` ends the child. The child is a daemon: it ends with this
    process too.
    """

    def __init__(
        self,
        human: HumanModel,
        tasks: Sequence[TaskSpec],
        target: NDArray[np.float64],
        config: SolverConfig,
        warm: bool = False,
    ) -> None:
        self.tasks = tuple(tasks)
        self.warm = warm
        # Spawned, not forked: the child starts from a clean interpreter (no copied BLAS
        # threads or solver state), the same on every platform.
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_serve_solvers,
            args=(child, human, self.tasks, np.asarray(target, dtype=float), config, warm),
            name=f"predyn-solvers-{'-'.join(t.name for t in self.tasks)}",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._keys: list[tuple[str, ...]] | None = None

    def solve(
        self,
        problem: PredictiveProblem,
        x0: NDArray[np.float64],
        warm: Solution | None = None,
    ) -> Solution:
        """Solve ``problem`` (of one of this process's tasks) in the child, as :func:`solve`.

        Waits for the child's builds if they are still running. Raises :class:`ValueError`
        for a problem the child's solvers were not built for, :class:`SolverProcessDied` if
        the child ended, and :class:`RuntimeError` with the child's traceback if it failed.
        """
        if (warm is not None) != self.warm:
            raise ValueError(
                f"this process's solvers are for {'warm' if self.warm else 'cold'} starts"
            )
        if self._keys is None:
            self._keys = self._receive()  # once every problem is built
        key = solver_key(problem, self.warm)
        if key not in self._keys:
            names = ", ".join(t.name for t in self.tasks)
            raise ValueError(
                f"problem of {problem.task.name} does not match the solvers built for "
                f"{names}: {key} not in {self._keys}"
            )
        self._conn.send((self._keys.index(key), solver_inputs(problem, x0, warm)))
        return _solution(problem, *self._receive())

    def _receive(self) -> Any:
        names = ", ".join(t.name for t in self.tasks)
        try:
            while not self._conn.poll(1.0):
                if not self._process.is_alive():
                    raise EOFError
            kind, value = self._conn.recv()
        except EOFError as error:
            self._process.join(timeout=5.0)
            raise SolverProcessDied(
                f"the solver process of {names} ended (exit code "
                f"{self._process.exitcode}) before it answered; out of memory?"
            ) from error
        if kind == "error":
            raise RuntimeError(f"the solver process of {names} failed:\n{value}")
        return value

    def close(self) -> None:
        """End the child (at once if it is still building or solving); again does nothing."""
        if self._conn.closed:
            return
        if self._process.is_alive():
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._conn.close()

    def __enter__(self) -> SolverProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _serve_solvers(
    conn: Connection,
    human: HumanModel,
    tasks: tuple[TaskSpec, ...],
    target: NDArray[np.float64],
    config: SolverConfig,
    warm: bool,
) -> None:
    """The child of :class:`SolverProcess`: build, send the keys, answer solves until None.

    Each task's solver is built in turn; a request is ``(index into tasks, solver inputs)``.
    """
    try:
        solvers, keys = [], []
        for task in tasks:
            problem = PredictiveProblem(human, task, target, config)
            solvers.append(build_solver(problem, warm))
            keys.append(solver_key(problem, warm))
        conn.send(("ok", keys))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while (request := conn.recv()) is not None:
        index, inputs = request
        try:
            conn.send(("ok", _run(solvers[index], inputs)))
        except Exception:
            conn.send(("error", traceback.format_exc()))


def constraint_violation(problem: PredictiveProblem, x: NDArray[np.float64]) -> dict[str, float]:
    """Largest violation of each labelled constraint block at ``x``."""
    g = np.asarray(ca.Function("g", [problem.x, problem.p], [problem.g])(x, problem.target))
    g = g.ravel()
    out: dict[str, float] = {}
    start = 0
    for c in problem.constraints:
        value = g[start : start + c.lb.shape[0]]
        start += c.lb.shape[0]
        worst = max(0.0, np.max(c.lb - value, initial=0.0), np.max(value - c.ub, initial=0.0))
        out[c.label] = max(out.get(c.label, 0.0), float(worst))  # a label may name two blocks
    return out


def largest_violations(
    problem: PredictiveProblem, x: NDArray[np.float64], count: int = 8
) -> dict[str, float]:
    """The ``count`` constraint blocks most violated at ``x`` (label: violation), worst first.

    Blocks met exactly are left out.
    """
    ranked = sorted(constraint_violation(problem, x).items(), key=lambda kv: -kv[1])
    return {label: v for label, v in ranked[:count] if v > 0.0}


def solution_bytes(solution: Solution) -> bytes:
    """The fields of a :class:`Solution` as ``.npz`` bytes (:func:`load_solution` reads them)."""
    buffer = io.BytesIO()
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in solution._asdict().items()}
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def load_solution(source: str | Path | bytes) -> Solution:
    """A :class:`Solution` from a ``solution.npz`` file or its bytes."""
    data = io.BytesIO(source) if isinstance(source, bytes) else source
    with np.load(data, allow_pickle=False) as arrays:
        values: dict[str, Any] = {}
        for name in Solution._fields:
            value = np.array(arrays[name])
            values[name] = value.item() if value.ndim == 0 else value
    values["area_names"] = tuple(str(a) for a in values["area_names"])
    return Solution(**values)


def _solution(
    problem: PredictiveProblem,
    x: NDArray[np.float64],
    out: dict[str, Any],
    stats: dict[str, Any],
    seconds: float,
) -> Solution:
    q, qd, qdd = (np.asarray(v) for v in problem.q_nodes_fn(x))
    tau = np.asarray(problem.tau_fn(x)).T  # (N, nv)
    n_areas = len(problem.area_names)
    flat = np.asarray(problem.wrench_fn(x))  # (6, n_areas * N)
    wrenches = flat.T.reshape(problem.grid.n_nodes, n_areas, 6)
    g = out["g"]
    violation = float(
        max(np.max(problem.lbg - g, initial=0.0), np.max(g - problem.ubg, initial=0.0))
    )
    bound_violation = float(
        max(np.max(problem.lbx - x, initial=0.0), np.max(x - problem.ubx, initial=0.0))
    )
    status = str(stats.get("return_status", "unknown"))
    effort = float(problem.grid.weights @ np.sum(tau[:, N_BASE:] ** 2, axis=1))
    return Solution(
        times=problem.grid.times.copy(),
        q=q,
        qd=qd,
        qdd=qdd,
        qpos=np.array([qpos_from_coordinates(row, problem.base) for row in q]),
        tau=tau,
        wrenches=wrenches,
        active=problem.active.copy(),
        area_names=problem.area_names,
        effort=effort,
        discomfort=float(problem.discomfort_fn(x)),
        objective=float(out["f"][0]),
        status=status,
        success=status in SUCCESS_STATUSES and violation < 1e-4,
        iterations=int(stats.get("iter_count", -1)),
        seconds=seconds,
        max_violation=max(violation, bound_violation),
        x=x,
        lam_g=out["lam_g"],
        lam_x=out["lam_x"],
    )


def join_solutions(parts: list[Solution]) -> Solution:
    """Consecutive solutions as one motion.

    Times run on; each later part's first node (its rest posture, the last part's end) is
    dropped; the areas are the union, in first-use order, off the ground (zero wrench) in the
    parts that do not use them. Sums of effort, discomfort, objective, iterations and seconds;
    the worst status and violation. The decision vector and multipliers are the last part's.
    """
    names = tuple(dict.fromkeys(n for p in parts for n in p.area_names))
    rows: dict[str, list[NDArray[np.float64]]] = {
        k: [] for k in ("times", "q", "qd", "qdd", "qpos", "tau")
    }
    wrenches, active = [], []
    offset = 0.0
    for i, p in enumerate(parts):
        keep = slice(0 if i == 0 else 1, None)
        rows["times"].append(p.times[keep] + offset)
        for key in ("q", "qd", "qdd", "qpos", "tau"):
            rows[key].append(getattr(p, key)[keep])
        n = len(p.times[keep])
        w = np.zeros((n, len(names), 6))
        on = np.zeros((n, len(names)), dtype=bool)
        for a, name in enumerate(p.area_names):
            j = names.index(name)
            w[:, j] = p.wrenches[keep, a]
            on[:, j] = p.active[keep, a]
        wrenches.append(w)
        active.append(on)
        offset += float(p.times[-1])
    failed = [p for p in parts if not p.success]
    last = parts[-1]
    return Solution(
        times=np.concatenate(rows["times"]),
        q=np.concatenate(rows["q"]),
        qd=np.concatenate(rows["qd"]),
        qdd=np.concatenate(rows["qdd"]),
        qpos=np.concatenate(rows["qpos"]),
        tau=np.concatenate(rows["tau"]),
        wrenches=np.concatenate(wrenches),
        active=np.concatenate(active),
        area_names=names,
        effort=float(sum(p.effort for p in parts)),
        discomfort=float(sum(p.discomfort for p in parts)),
        objective=float(sum(p.objective for p in parts)),
        status=failed[0].status if failed else last.status,
        success=not failed,
        iterations=int(sum(p.iterations for p in parts)),
        seconds=float(sum(p.seconds for p in parts)),
        max_violation=float(max(p.max_violation for p in parts)),
        x=last.x,
        lam_g=last.lam_g,
        lam_x=last.lam_x,
    )
