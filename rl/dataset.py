"""Reference datasets: the solver over a grid or a random sample of targets (and avatars).

A dataset is a folder::

    manifest.json            the plan (task, solver options, every sample's target and avatar)
                             and the state of every sample
    samples/0000/            one folder per finished sample:
        reference.npz        the motion (:mod:`predyn.envs.reference`)
        report.json          the solver's report (``predyn solve``'s) plus ``wall_seconds``
        solution.npz         the decision vector and multipliers, to warm-start neighbours

:func:`copy_warm_starts` copies a dataset without its motions: the manifest, reports and
solutions from which the same dataset is solved again, each sample from its own optimum.

A sample's folder is written as ``0000.partial`` and renamed when complete, so rerunning the
same command skips the finished samples and redoes one that was interrupted. Each solve is
warm-started from the nearest solved sample of the same avatar (seed sec. 5.14: neighbouring
targets have neighbouring optima); the first solve of an avatar starts from the
inverse-kinematics guess (or from ``guess``, an earlier solve's motion and wrenches), from the
sample nearest the middle of the box. ``warm_from`` adds
the solved samples of other datasets of the same task and solver options as neighbours (a
held-out set warm-started from the training grid: no cold solve).

Samples run in this process by default; with ``address`` they run as Ray tasks (``ray.init(
address=address)``; ``"local"`` starts a Ray instance on this machine). A task gets its inputs
and returns the files' bytes, so the workers need no shared file system.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

MANIFEST = "manifest.json"
SAMPLES = "samples"
PARTIAL_SUFFIX = ".partial"
MANIFEST_SCHEMA = 1
SOLVED_TASKS = ("aim", "kneel")
"""Tasks a dataset can be built for. Prone is solved as a chain of three problems (about a
quarter of an hour a target, ``predict_chain``), not by one problem per sample."""
SOLVER_OPTIONS = (
    "n_nodes",
    "n_control",
    "interval_points",
    "interval_contact",
    "ground_shapes",
    "swing_clearance_m",
    "cop_margin",
    "torque_margin",
    "max_iter",
    "azimuth_deg",
    "mu",
    "hessian_threads",
)
"""Fields of :class:`predyn.optim.problem.SolverConfig` a dataset may set."""


class InvalidDataset(ValueError):
    """A dataset's options or folder are wrong; the message says what and what is allowed."""


@dataclass(frozen=True)
class PlannedSample:
    """One problem of a dataset: a target and an avatar."""

    id: str
    target: tuple[float, float, float]
    avatar: str


@dataclass(frozen=True)
class DatasetSample:
    """A finished sample of a dataset folder."""

    id: str
    target: tuple[float, float, float]
    avatar: str
    reference: Path
    report: dict[str, Any]

    @property
    def success(self) -> bool:
        """Whether the solve met every constraint."""
        return bool(self.report.get("success", False))


def grid_targets(
    low: Sequence[float], high: Sequence[float], counts: Sequence[int]
) -> list[tuple[float, float, float]]:
    """Targets on a regular grid of the box ``low``-``high`` with ``counts`` points per axis."""
    if len(counts) != 3 or min(counts) < 1:
        raise InvalidDataset(f"grid: {list(counts)} is not three counts >= 1 (x, y, z)")
    axes = [
        np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])
        for lo, hi, n in zip(low, high, counts, strict=True)
    ]
    return [(float(x), float(y), float(z)) for x, y, z in itertools.product(*axes)]


def random_targets(
    low: Sequence[float], high: Sequence[float], n: int, rng: np.random.Generator
) -> list[tuple[float, float, float]]:
    """``n`` targets drawn uniformly from the box ``low``-``high``."""
    if n < 1:
        raise InvalidDataset(f"samples: {n} is not allowed; use a whole number >= 1")
    points = rng.uniform(np.asarray(low, dtype=float), np.asarray(high, dtype=float), (n, 3))
    return [(float(p[0]), float(p[1]), float(p[2])) for p in points]


def plan_samples(
    low: Sequence[float],
    high: Sequence[float],
    grid: Sequence[int] | None = None,
    samples: int | None = None,
    avatars: Sequence[str] = ("santos",),
    seed: int = 0,
) -> list[PlannedSample]:
    """The samples of a dataset.

    Every grid target for every avatar, or ``samples`` random targets each with an avatar drawn
    from ``avatars``.
    """
    if len(low) != 3 or len(high) != 3 or any(lo > hi for lo, hi in zip(low, high, strict=True)):
        raise InvalidDataset(f"box: low {list(low)} and high {list(high)} are not a box (x, y, z)")
    if not avatars:
        raise InvalidDataset("avatars: give at least one avatar")
    if (grid is None) == (samples is None):
        raise InvalidDataset("give either a grid (counts per axis) or a number of random samples")
    if grid is not None:
        pairs = [(t, a) for a in avatars for t in grid_targets(low, high, grid)]
    else:
        rng = np.random.default_rng(seed)
        targets = random_targets(low, high, cast(int, samples), rng)
        chosen = rng.integers(0, len(avatars), len(targets))
        pairs = [(t, avatars[int(i)]) for t, i in zip(targets, chosen, strict=True)]
    return [PlannedSample(f"{i:04d}", t, a) for i, (t, a) in enumerate(pairs)]


# ------------------------------------------------------------------------------ one solve
SOLVER_CACHE_SIZE = 4
"""Built solvers kept per process (a cold and a warm one per task, avatar and options)."""
_SOLVERS: dict[tuple[str, ...], Any] = {}
"""Solvers built in this process (here, or in a Ray worker, which runs task after task), kept
for the next samples of the same task, avatar and options: only the target differs."""


def solve_sample(
    task: str,
    target: tuple[float, float, float],
    avatar: str,
    solver_options: dict[str, Any],
    warm: bytes | None = None,
    progress: Callable[[str], object] = lambda _: None,
    guess: bytes | None = None,
) -> dict[str, Any]:
    """Solve one sample; returns ``status`` and, when solved, the files' bytes.

    ``warm``: a neighbour's ``solution.npz`` (its motion and multipliers); else ``guess``: an
    earlier solve's (its motion and wrenches alone, :func:`predyn.optim.predict.predict`'s
    ``guesses``); else the inverse-kinematics guess. Runs anywhere (this process or a Ray
    worker): inputs and outputs are plain data.
    """
    from predyn.envs.human.avatar import load_avatar
    from predyn.envs.human.model import HumanModel
    from predyn.optim.export import to_reference
    from predyn.optim.predict import InvalidGuess, Prediction, UnreachableTarget, predict
    from predyn.optim.problem import SolverConfig
    from predyn.optim.solve import load_solution, solution_bytes

    start = time.perf_counter()
    human = HumanModel(load_avatar(avatar))
    warm_start = None
    if warm is not None:
        # predict reads only the solution of its warm start.
        warm_start = Prediction(cast(Any, None), load_solution(warm), cast(Any, None), {}, {})
    try:
        prediction = predict(
            task,
            human,
            np.asarray(target, dtype=float),
            SolverConfig(**solver_options),
            None,
            progress=progress,
            warm=warm_start,
            solvers=_SOLVERS,
            guesses=[load_solution(guess)] if warm is None and guess is not None else (),
        )
        while len(_SOLVERS) > SOLVER_CACHE_SIZE:
            _SOLVERS.pop(next(iter(_SOLVERS)))  # the least recently used
    except UnreachableTarget as err:
        return {"status": "unreachable", "error": str(err)}
    except InvalidGuess as err:
        return {"status": "invalid_guess", "error": str(err)}
    report = dict(prediction.report)
    report["wall_seconds"] = time.perf_counter() - start
    report["warm_start"] = warm is not None
    report["host"] = socket.gethostname()
    report["worker_pid"] = os.getpid()
    reference = to_reference(
        prediction.problem,
        prediction.solution,
        prediction.figures,
        extra={"npoa_angle_deg": report["npoa_angle_deg"], "wall_seconds": report["wall_seconds"]},
    )
    with tempfile.TemporaryDirectory() as folder:
        path = reference.save(Path(folder) / "reference.npz")
        reference_bytes = path.read_bytes()
    return {
        "status": "solved",
        "reference": reference_bytes,
        "report": report,
        "solution": solution_bytes(prediction.solution),
    }


# ---------------------------------------------------------------------------- runners
class _LocalRunner:
    """Runs one sample at a time in this process, forwarding the solver's progress."""

    slots = 1

    def __init__(self, progress: Callable[[str], object]) -> None:
        self._queue: list[tuple[str, tuple[Any, ...]]] = []
        self._progress = progress

    def submit(self, key: str, args: tuple[Any, ...]) -> None:
        self._queue.append((key, args))

    def next(self) -> tuple[str, dict[str, Any]]:
        key, args = self._queue.pop(0)
        task, target, avatar, options, warm, guess = args
        return key, solve_sample(
            task, target, avatar, options, warm, lambda line: self._progress(f"    {line}"), guess
        )

    def close(self) -> None:
        self._queue.clear()


class _RayRunner:
    """Runs samples as Ray tasks, as many at once as the cluster has CPUs for.

    Each task asks for as many CPUs as its solver evaluates the Hessian with threads
    (``SolverConfig.hessian_threads``), at most the cluster's.
    """

    def __init__(
        self, address: str, progress: Callable[[str], object], cpus_per_solve: int = 1
    ) -> None:
        try:
            import ray
        except ImportError:
            raise InvalidDataset(
                "address: Ray is not installed; install the rl extra (pip install 'predyn[rl]')"
            ) from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            if address == "local":
                ray.init(include_dashboard=False)
            else:
                ray.init(address=address)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        cpus_per_solve = max(1, min(cpus_per_solve, cpus))  # more would never be scheduled
        self._remote = ray.remote(num_cpus=cpus_per_solve)(solve_sample)
        self.slots = max(1, cpus // cpus_per_solve)
        self._pending: dict[Any, str] = {}
        progress(f"Ray cluster: {cpus} CPUs, {cpus_per_solve} per solve, {self.slots} at once")

    def submit(self, key: str, args: tuple[Any, ...]) -> None:
        task, target, avatar, options, warm, guess = args
        self._pending[self._remote.remote(task, target, avatar, options, warm, guess=guess)] = key

    def next(self) -> tuple[str, dict[str, Any]]:
        ready, _ = self._ray.wait(list(self._pending), num_returns=1)
        key = self._pending.pop(ready[0])
        return key, self._ray.get(ready[0])

    def close(self) -> None:
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending.clear()
        if self._started:
            self._ray.shutdown()


# ---------------------------------------------------------------------------- the folder
def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _manifest(
    task: str, solver_options: dict[str, Any], plan: Sequence[PlannedSample]
) -> dict[str, Any]:
    return {
        "schema_version": MANIFEST_SCHEMA,
        "task": task,
        "solver": solver_options,
        "samples": [asdict(s) for s in plan],
    }


def _other_problem(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The keys (task, solver options) in which two manifests' problems differ."""
    return [k for k in ("task", "solver") if old.get(k) != new[k]]


def _same_plan(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The keys in which an existing manifest's plan differs from this one."""
    differences = _other_problem(old, new)
    old_samples = [(s["id"], tuple(s["target"]), s["avatar"]) for s in old.get("samples", [])]
    new_samples = [(s["id"], tuple(s["target"]), s["avatar"]) for s in new["samples"]]
    if old_samples != new_samples:
        differences.append("samples")
    return differences


def _finished(folder: Path) -> dict[str, dict[str, Any]]:
    """Reports of the finished samples of a dataset folder, by sample id."""
    out = {}
    root = folder / SAMPLES
    if root.is_dir():
        for sample in sorted(root.iterdir()):
            report = sample / "report.json"
            if sample.is_dir() and not sample.name.endswith(PARTIAL_SUFFIX) and report.exists():
                out[sample.name] = json.loads(report.read_text())
    return out


def _solutions(folder: Path, finished: dict[str, dict[str, Any]]) -> dict[str, Path]:
    """The solution files of the converged samples among ``finished``, by sample id."""
    paths = {
        k: folder / SAMPLES / k / "solution.npz" for k, r in finished.items() if r.get("success")
    }
    return {k: p for k, p in paths.items() if p.exists()}


def _write_sample(
    folder: Path,
    sample_id: str,
    result: dict[str, Any],
    warm_from: str | None,
    guess: str | Path | None = None,
) -> dict[str, Any]:
    """Write a finished sample atomically (``ID.partial`` renamed to ``ID``); its report.

    The report says where the solve started: ``warm_from`` (a neighbour), or for a cold solve
    ``guess`` when it was given.
    """
    final = folder / SAMPLES / sample_id
    partial = final.with_name(sample_id + PARTIAL_SUFFIX)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    if result["status"] == "solved":
        (partial / "reference.npz").write_bytes(result["reference"])
        (partial / "solution.npz").write_bytes(result["solution"])
        report = result["report"]
        if warm_from is None and guess is not None:
            report["guess"] = str(guess)
    else:
        report = {"success": False, "solver_status": result["status"], "error": result["error"]}
    report["warm_from"] = warm_from
    (partial / "report.json").write_text(json.dumps(report, indent=2))
    os.replace(partial, final)
    return cast(dict[str, Any], report)


def _nearest(
    target: NDArray[np.float64], candidates: dict[str, NDArray[np.float64]]
) -> tuple[str | None, float]:
    best, best_distance = None, math.inf
    for key, point in candidates.items():
        distance = float(np.linalg.norm(point - target))
        if distance < best_distance:
            best, best_distance = key, distance
    return best, best_distance


def _next_sample(
    pending: list[PlannedSample],
    solved: dict[str, PlannedSample],
    cold_running: set[str],
) -> tuple[PlannedSample, str | None] | None:
    """The pending sample to start now and the solved sample to warm-start it from.

    A sample nearest to a solved one of its avatar goes first; an avatar with none solved gets
    one cold start (from the sample nearest the middle of its targets) and its other samples
    wait for it.
    """
    best: tuple[float, PlannedSample, str | None] | None = None
    for sample in pending:
        neighbours = {
            k: np.asarray(s.target) for k, s in solved.items() if s.avatar == sample.avatar
        }
        key, distance = _nearest(np.asarray(sample.target), neighbours)
        if key is not None and (best is None or distance < best[0]):
            best = (distance, sample, key)
    if best is not None:
        return best[1], best[2]
    for avatar in dict.fromkeys(s.avatar for s in pending):
        if avatar in cold_running:
            continue
        group = [s for s in pending if s.avatar == avatar]
        middle = np.mean([s.target for s in group], axis=0)
        first = min(group, key=lambda s: float(np.linalg.norm(np.asarray(s.target) - middle)))
        return first, None
    return None


@dataclass(frozen=True)
class DatasetResult:
    """What a dataset run did."""

    folder: Path
    solved: int
    """Samples solved by this run."""
    skipped: int
    """Samples already finished before this run."""
    converged: int
    """Finished samples (all runs) whose solve met every constraint."""
    total: int


def build_dataset(
    out: str | Path,
    task: str,
    plan: Sequence[PlannedSample],
    solver_options: dict[str, Any] | None = None,
    address: str | None = None,
    progress: Callable[[str], object] = print,
    warm_from: Sequence[str | Path] = (),
    guess: str | Path | None = None,
) -> DatasetResult:
    """Solve every sample of ``plan`` not yet finished in ``out``; see the module docstring.

    ``guess``: a folder with an earlier solve's ``solution.npz`` (``predyn solve --out``'s) of
    this task on the same grid, under other options (without the interval points, say): the
    cold samples start from its motion and wrenches instead of inverse-kinematics postures.

    Raises:
        InvalidDataset: a task without a solver, an unknown solver option, a folder that
            holds a dataset of another plan, a ``warm_from`` folder that is no dataset of
            this task and these solver options, or a ``guess`` folder without a solution or
            with one that does not fit the problem (another task or grid).
    """
    if task not in SOLVED_TASKS:
        raise InvalidDataset(
            f"task: {task!r} is solved as a chain, not per sample; datasets can be built for "
            f"{', '.join(SOLVED_TASKS)}"
        )
    options = dict(solver_options or {})
    unknown = sorted(set(options) - set(SOLVER_OPTIONS))
    if unknown:
        raise InvalidDataset(
            f"solver options {unknown} are not allowed; allowed: {', '.join(SOLVER_OPTIONS)}"
        )
    options.setdefault("print_level", 0)
    guess_bytes = None if guess is None else _guess_bytes(task, guess)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = _manifest(task, options, plan)
    manifest_path = folder / MANIFEST
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        differences = _same_plan(old, manifest)
        if differences:
            raise InvalidDataset(
                f"{folder} holds a dataset with another {', '.join(differences)}; use another "
                "folder, or the same options to resume it"
            )
    for partial in (folder / SAMPLES).glob(f"*{PARTIAL_SUFFIX}"):
        progress(f"redoing interrupted sample {partial.name[: -len(PARTIAL_SUFFIX)]}")
        shutil.rmtree(partial)
    finished = _finished(folder)
    by_id = {s.id: s for s in plan}
    status = {k: _sample_status(r) for k, r in finished.items() if k in by_id}
    manifest["status"] = status
    _write_json(manifest_path, manifest)
    solutions = {k: p for k, p in _solutions(folder, finished).items() if k in by_id}
    solved = {k: by_id[k] for k in solutions}
    for other in warm_from:
        for key, sample, path in _solved_elsewhere(Path(other), manifest):
            solved[key], solutions[key] = sample, path
    pending = [s for s in plan if s.id not in finished]
    skipped = len(plan) - len(pending)
    progress(
        f"dataset {folder}: {task}, {len(plan)} samples, {skipped} finished, "
        f"{len(pending)} to solve"
    )
    from predyn.optim.problem import SolverConfig

    threads = SolverConfig(**options).hessian_threads
    runner: _LocalRunner | _RayRunner = (
        _LocalRunner(progress) if address is None else _RayRunner(address, progress, threads)
    )
    start = time.perf_counter()
    running: dict[str, str | None] = {}
    done_now = 0
    try:
        while pending or running:
            while pending and len(running) < runner.slots:
                cold = {by_id[k].avatar for k, w in running.items() if w is None}
                chosen = _next_sample(pending, solved, cold)
                if chosen is None:
                    break
                sample, source = chosen
                pending.remove(sample)
                warm = None if source is None else solutions[source].read_bytes()
                running[sample.id] = source
                if source is not None:
                    start_from = f"warm start from {source}"
                else:
                    start_from = "cold start" + ("" if guess is None else f" from {guess}")
                progress(
                    f"sample {sample.id}: target {list(sample.target)} m, {sample.avatar}, "
                    + start_from
                )
                cold_guess = guess_bytes if source is None else None  # warm ones need none
                runner.submit(
                    sample.id, (task, sample.target, sample.avatar, options, warm, cold_guess)
                )
            key, result = runner.next()
            if result["status"] == "invalid_guess":
                raise InvalidDataset(f"guess: {guess}: {result['error']}")
            report = _write_sample(folder, key, result, running.pop(key), guess)
            status[key] = _sample_status(report)
            _write_json(manifest_path, manifest)
            if report.get("success"):
                solved[key] = by_id[key]
                solutions[key] = folder / SAMPLES / key / "solution.npz"
            done_now += 1
            elapsed = time.perf_counter() - start
            left = len(pending) + len(running)
            eta = elapsed / done_now * left / max(1, runner.slots)
            progress(
                f"[{skipped + done_now}/{len(plan)}] {key}: {status[key]['solver_status']}"
                + (
                    f", {report['iterations']} iterations, {report['wall_seconds']:.1f} s"
                    if "iterations" in report
                    else f" ({report.get('error', '')})"
                )
                + f"; elapsed {elapsed:.0f} s, about {eta:.0f} s left"
            )
    finally:
        runner.close()
    converged = sum(1 for s in status.values() if s["success"])
    progress(f"done: {converged}/{len(plan)} converged; manifest {manifest_path}")
    return DatasetResult(folder, done_now, skipped, converged, len(plan))


def _guess_bytes(task: str, folder: str | Path) -> bytes:
    """The earlier solve in ``folder`` (``predyn solve --guess``'s), to start the cold samples."""
    from predyn.optim.predict import InvalidGuess, load_guesses
    from predyn.optim.solve import solution_bytes

    try:
        (earlier,) = load_guesses(task, folder)  # a task of one problem: one solution
    except InvalidGuess as err:
        raise InvalidDataset(f"guess: {err}") from None
    return solution_bytes(earlier)


def _solved_elsewhere(
    other: Path, manifest: dict[str, Any]
) -> Iterator[tuple[str, PlannedSample, Path]]:
    """The converged samples of dataset ``other`` as warm starts: ``(other/id, plan, file)``.

    Raises:
        InvalidDataset: ``other`` is no dataset, or one of another task or solver options.
    """
    try:
        theirs = json.loads((other / MANIFEST).read_text())
    except (OSError, ValueError):
        raise InvalidDataset(f"warm_from: {other} is not a dataset folder") from None
    differences = _other_problem(theirs, manifest)
    if differences:
        raise InvalidDataset(
            f"warm_from: {other} is a dataset of another {', '.join(differences)} "
            f"({theirs.get('task')}, {theirs.get('solver')})"
        )
    solutions = _solutions(other, _finished(other))
    for s in theirs["samples"]:
        if s["id"] in solutions:
            sample = PlannedSample(s["id"], tuple(s["target"]), s["avatar"])
            yield f"{other.name}/{s['id']}", sample, solutions[s["id"]]


def _sample_status(report: dict[str, Any]) -> dict[str, Any]:
    return {
        "success": bool(report.get("success", False)),
        "solver_status": report.get("solver_status", "unknown"),
        "wall_seconds": report.get("wall_seconds"),
        "warm_from": report.get("warm_from"),
    }


def copy_warm_starts(dataset: str | Path, out: str | Path) -> int:
    """Copy a dataset's manifest, and its converged samples' reports and solutions, to ``out``.

    Returns the number of samples copied. The motions are left out: the copy is what
    ``warm_from`` reads, in about a seventh of the space (the kneel: 89 kB a sample against
    700 kB). A dataset of the same plan built from it warm-starts each sample at its own
    optimum, multipliers and all, where a cold solve's long search can end at another local
    optimum on another machine: the way a policy's training references are kept with it.

    Raises:
        InvalidDataset: ``dataset`` is no dataset folder, or ``out`` exists and is not empty.
    """
    source, target = Path(dataset), Path(out)
    if not (source / MANIFEST).exists():
        raise InvalidDataset(f"{source} is not a dataset folder (no {MANIFEST})")
    if target.exists() and any(target.iterdir()):
        raise InvalidDataset(f"{target} is not empty; give a new folder")
    solutions = _solutions(source, _finished(source))
    for key, path in solutions.items():
        folder = target / SAMPLES / key
        folder.mkdir(parents=True)
        shutil.copyfile(path, folder / "solution.npz")
        shutil.copyfile(path.with_name("report.json"), folder / "report.json")
    target.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source / MANIFEST, target / MANIFEST)
    return len(solutions)


def load_dataset(folder: str | Path, include_unconverged: bool = False) -> list[DatasetSample]:
    """The finished samples of a dataset folder (converged ones unless told otherwise).

    Raises:
        InvalidDataset: no manifest in ``folder``.
    """
    folder = Path(folder)
    manifest_path = folder / MANIFEST
    if not manifest_path.exists():
        raise InvalidDataset(
            f"{folder} is not a dataset folder (no {MANIFEST}); see predyn dataset"
        )
    manifest = json.loads(manifest_path.read_text())
    finished = _finished(folder)
    out = []
    for s in manifest["samples"]:
        report = finished.get(s["id"])
        reference = folder / SAMPLES / s["id"] / "reference.npz"
        if report is None or not reference.exists():
            continue
        sample = DatasetSample(s["id"], tuple(s["target"]), s["avatar"], reference, report)
        if sample.success or include_unconverged:
            out.append(sample)
    return out


def reference_samples(
    sources: Sequence[str | Path], include_unconverged: bool = False
) -> Iterator[DatasetSample]:
    """Samples from dataset folders and single reference files.

    A reference file is ``predyn solve``'s output (a folder holding ``reference.npz``, or the
    file); its ``report.json`` is read when present.

    Raises:
        InvalidDataset: a source that is neither.
    """
    from predyn.envs.reference import InvalidReference, load_reference

    for source in sources:
        path = Path(source)
        if path.is_dir() and (path / MANIFEST).exists():
            yield from load_dataset(path, include_unconverged)
            continue
        if path.is_dir() and (path / "reference.npz").exists():
            path = path / "reference.npz"
        try:
            reference = load_reference(path)
        except InvalidReference as err:
            raise InvalidDataset(
                f"references: {source} is neither a dataset folder nor a reference file: {err}"
            ) from None
        report_path = path.with_name("report.json")
        report = json.loads(report_path.read_text()) if report_path.exists() else {}
        report.setdefault("success", bool(reference.solver.get("success", False)))
        for key in ("solve_seconds", "wall_seconds"):
            if key not in report and reference.solver.get(key) is not None:
                report[key] = reference.solver[key]
        sample = DatasetSample(
            path.parent.name if path.name == "reference.npz" else path.stem,
            (float(reference.target[0]), float(reference.target[1]), float(reference.target[2])),
            str(reference.avatar.get("name", "santos")),
            path,
            report,
        )
        if sample.success or include_unconverged:
            yield sample
