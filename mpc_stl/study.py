"""Solver comparison studies: a grid of runs (scenarios x planners x solvers x seeds), executed
in parallel (joblib processes or a Dask cluster), resumable, aggregated per configuration.

Conventions
- Seed ``s`` runs ``scenario.variant(s)`` (ego start and obstacles drawn from the scenario
  file's ``[randomize]`` ranges) with ``RunSettings(seed=s)``; seed 0 runs the scenario *as
  written*, so study seed 0 is the nominal scenario. A study of randomized variants therefore
  starts at ``seed_offset=1``.
- A planner that solves no NLP (``SOLVER_FREE``, read from the planner registry: the
  ``paper`` baseline, (i)LQR reproduction) ignores the solver: it runs once per seed with
  solver ``"-"``.
- ``overrides`` (``--set key=value``) change planner settings: each key goes to the chosen
  planners whose settings have it and must belong to at least one; a cell records its own.
- Every finished cell is written atomically to ``OUT/cells/<key>.json`` by the process that
  drives the study (workers only compute), so a study on a cluster needs no shared disk and an
  interrupted study loses only the cells in flight. A rerun with the same ``OUT`` skips the
  finished cells and rebuilds ``results.csv`` from the cell files of the grid.
- A cell that raises is recorded (status ``error`` with the message) instead of stopping the
  study; ``retry_errors=True`` runs such cells again.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from threadpoolctl import threadpool_limits
from tqdm import tqdm

import scenarios
from mpc_stl.atomic import write_text
from mpc_stl.errors import DataError, ProblemError
from mpc_stl.pipeline import check_run, run_scenario
from mpc_stl.planners import PLANNERS, SOLVER_FREE
from mpc_stl.problem.backends import SOLVERS
from mpc_stl.receding import MODES, RunResult, RunSettings
from mpc_stl.validate import MAX_CELLS, MAX_JOBS, MAX_SEED, MAX_STEPS, describe, integer

NO_SOLVER = "-"

KEY_COLUMNS = ("scenario", "planner", "solver", "mode", "seed")
OUTCOME_COLUMNS = (
    "status",
    "success",
    "success_excused",
    "reached_goal",
    "collision",
    "spec_robustness",
    "spec_robustness_excused",
    "min_clearance_m",
    "fallbacks",
    "cycles",
    "events",
    "emergency_stops",
    "error",
)
TIMING_COLUMNS = (
    "planning_time_s",
    "median_cycle_time_s",
    "p95_cycle_time_s",
    "worst_cycle_share",
    "evaluations",
    "wall_time_s",
)
"""Columns that depend on wall time. ``evaluations`` is one of them: the ``nlp`` planner's
timing search stops when a cycle's budget is spent, so the number of inner solves (and in
budget-bound cycles the plan itself) depends on the machine's speed and load."""
COLUMNS = KEY_COLUMNS + OUTCOME_COLUMNS + TIMING_COLUMNS
PERIOD_S = RunSettings.period  # the default replanning period of the periodic mode


@dataclass(frozen=True)
class Cell:
    """One run of the grid. ``digest`` fingerprints the scenario file, so a resumed study
    never mixes results of an edited scenario with new ones."""

    scenario: str
    digest: str
    planner: str
    solver: str
    seed: int
    mode: str
    cycles: int | None = None
    timed: bool = True  # False: no wall-clock budget, so the result does not depend on load
    overrides: tuple[tuple[str, str], ...] = ()  # the planner's --set key=value pairs
    budget: str = "cycle"  # RunSettings.budget
    budget_scale: float = 1.0
    period: float = PERIOD_S  # RunSettings.period (periodic mode)
    monitor: bool = True  # RunSettings.monitor

    def __post_init__(self) -> None:  # JSON gives lists back
        object.__setattr__(self, "overrides", tuple((k, v) for k, v in self.overrides))

    @property
    def key(self) -> str:
        """File-name stem of the cell's record in ``OUT/cells``."""
        cycles = "" if self.cycles is None else f"_c{self.cycles}"
        timed = "" if self.timed else "_untimed"
        knobs = ""
        if self.overrides:
            text = json.dumps(self.overrides).encode()
            knobs = "_set" + hashlib.sha256(text).hexdigest()[:8]
        budget = "" if self.budget == "cycle" else f"_b{self.budget}"
        budget += "" if self.budget_scale == 1 else f"_x{_exact(self.budget_scale)}"
        budget += "" if self.period == PERIOD_S else f"_p{_exact(self.period)}"
        budget += "" if self.monitor else "_nomonitor"
        stem = (
            f"{self.scenario}_{self.planner}_{self.solver}_{self.mode}{cycles}{timed}{budget}"
            f"{knobs}_s{self.seed}"
        )
        return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in stem)

    def label(self) -> str:
        """``planner:solver``, how a configuration is named in tables and figures."""
        return f"{self.planner}:{self.solver}"


@dataclass(frozen=True)
class Grid:
    """The cells of a study, validated, with the loaded scenarios keyed by name."""

    cells: tuple[Cell, ...]
    scenarios: dict[str, object]

    def configs(self) -> list[str]:
        """``planner:solver`` labels in grid order (the first one is the default baseline)."""
        return list(dict.fromkeys(cell.label() for cell in self.cells))


@dataclass(frozen=True)
class StudyOutcome:
    """What ``run_study`` did: the records of every cell of the grid (grid order) and counts."""

    records: list[dict]
    ran: int
    skipped: int
    results_csv: Path


def make_grid(
    scenario_names: Sequence[str],
    planners: Sequence[str],
    solvers: Sequence[str],
    seeds: int,
    *,
    seed_offset: int = 0,
    mode: str = "cycles",
    cycles: int | None = None,
    period: float = PERIOD_S,
    timed: bool = True,
    monitor: bool = True,
    overrides: Mapping[str, str] | None = None,
    budget: str = "cycle",
    budget_scale: float = 1.0,
) -> Grid:
    """The grid scenarios x planners x solvers x seeds ``seed_offset .. seed_offset+seeds-1``;
    bad names, counts or planner settings raise one ``MpcStlError`` naming the option."""
    _check_names("planner", planners, PLANNERS)
    _check_names("solver", solvers, SOLVERS)
    if not scenario_names:
        raise ProblemError("--scenarios: give at least one scenario")
    if mode not in MODES:
        raise ProblemError(f"--mode: unknown mode {mode!r}; choose one of {MODES}")
    seeds = integer(seeds, "--seeds", minimum=1, maximum=MAX_CELLS)
    seed_offset = integer(seed_offset, "--seed-offset", minimum=0, maximum=MAX_SEED)
    if seed_offset + seeds - 1 > MAX_SEED:
        raise ProblemError(f"--seed-offset + --seeds - 1 must be <= {MAX_SEED}")
    if cycles is not None:
        integer(cycles, "--cycles", minimum=1, maximum=MAX_STEPS)
    if not isinstance(timed, bool):
        raise ProblemError(f"timed must be True or False, got {describe(timed)}")
    RunSettings(  # checks
        mode=mode,
        cycles=cycles,
        period=period,
        monitor=monitor,
        budget=budget,
        budget_scale=budget_scale,
    )
    n_cells = len(set(scenario_names)) * len(set(planners)) * len(set(solvers)) * seeds
    if n_cells > MAX_CELLS:
        raise ProblemError(f"the grid has {n_cells} cells; a study may have at most {MAX_CELLS}")
    loaded = {}
    digests = {}
    for name in dict.fromkeys(scenario_names):
        scenario = scenarios.load(name)
        if scenario.name in loaded:
            raise ProblemError(f"--scenarios: two scenarios are named {scenario.name!r}")
        loaded[scenario.name] = scenario
        digests[scenario.name] = _digest(scenario.path)
    for solver in dict.fromkeys(solvers):  # every solver checked against the budget
        knobs = _planner_overrides(dict.fromkeys(planners), dict(overrides or {}), solver, timed)
    configs = list(
        dict.fromkeys(
            (planner, NO_SOLVER if planner in SOLVER_FREE else solver)
            for planner in dict.fromkeys(planners)
            for solver in dict.fromkeys(solvers)
        )
    )
    cells = tuple(
        Cell(
            name,
            digests[name],
            planner,
            solver,
            seed,
            mode,
            cycles,
            timed,
            knobs[planner],
            budget,
            float(budget_scale),
            float(period) if mode == "periodic" else PERIOD_S,  # only periodic runs read it
            monitor,
        )
        for name in loaded
        for planner, solver in configs
        for seed in range(seed_offset, seed_offset + seeds)
    )
    return Grid(cells=cells, scenarios=loaded)


def _planner_overrides(
    planners: Iterable[str], overrides: dict[str, str], solver: str, timed: bool
) -> dict[str, tuple[tuple[str, str], ...]]:
    """Each planner's share of ``overrides``, checked by its settings class (and the solver
    against a timed run's budget) before any work."""
    out = {}
    for planner in planners:
        entry = PLANNERS[planner]
        own = {k: v for k, v in overrides.items() if k in entry.setting_names()}
        check_run(planner, solver, RunSettings(timed=timed), own)
        out[planner] = tuple(sorted(own.items()))
    stray = [k for k in overrides if not any(k in dict(pairs) for pairs in out.values())]
    if stray:
        known = sorted({name for planner in out for name in PLANNERS[planner].setting_names()})
        raise ProblemError(
            f"--set {stray[0]}: not a setting of planner {' or '.join(out)}; "
            f"known: {', '.join(known)}"
        )
    return out


def _check_names(option: str, given: Sequence[str], known: Sequence[str]) -> None:
    if not given:
        raise ProblemError(f"--{option}s: give at least one {option}")
    unknown = [name for name in given if name not in known]
    if unknown:
        raise ProblemError(
            f"--{option}s: unknown {option} {unknown[0]!r:.40}; choose from {', '.join(known)}"
        )


def _digest(path: Path | None) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12] if path else "inline"


def run_cell(cell: Cell, scenario) -> dict:
    """Run one cell and return its record; an exception becomes an ``error`` record.

    The same function runs in joblib workers and on Dask workers. BLAS is limited to one
    thread so one cell uses one core whatever the executor, and numbers do not depend on it.
    """
    started = time.perf_counter()
    try:
        with threadpool_limits(limits=1):
            variant = scenario if cell.seed == 0 else scenario.variant(cell.seed)
            settings = RunSettings(
                seed=cell.seed,
                mode=cell.mode,
                cycles=cell.cycles,
                period=cell.period,
                timed=cell.timed,
                budget=cell.budget,
                budget_scale=cell.budget_scale,
                monitor=cell.monitor,
            )
            result = run_scenario(
                variant,
                planner=cell.planner,
                solver=cell.solver,
                settings=settings,
                overrides=dict(cell.overrides),
            )
        return _record(cell, _outcome(result), time.perf_counter() - started, result)
    except Exception as err:
        message = f"{type(err).__name__}: {err}".splitlines()[0]
        record = _record(cell, {"status": "error", "error": message}, time.perf_counter() - started)
        record["traceback"] = traceback.format_exc()
        return record


def _outcome(result: RunResult) -> dict:
    """The outcome and timing columns of a finished run."""
    times = np.array([c.optimization_time_s for c in result.cycles])
    geometry = result.geometry
    clean = bool(geometry.reached_goal and not geometry.collision)
    excused = result.spec_robustness_excused
    excused = float(result.spec_robustness if excused is None else excused)
    return {
        "status": "ok",
        "success": clean and result.spec_robustness > 0,
        "success_excused": clean and excused > 0,
        "reached_goal": bool(geometry.reached_goal),
        "collision": bool(geometry.collision),
        "spec_robustness": float(result.spec_robustness),
        "spec_robustness_excused": excused,
        "min_clearance_m": float(geometry.min_clearance_m),
        "fallbacks": sum(c.fallback is not None for c in result.cycles),
        "cycles": len(result.cycles),
        "events": len(result.events),
        "emergency_stops": sum(c.fallback == "brake" for c in result.events),
        "error": "",
        "planning_time_s": float(times.sum()),
        "median_cycle_time_s": float(np.median(times)),
        "p95_cycle_time_s": float(np.percentile(times, 95)),
        "worst_cycle_share": float(result.worst_cycle_share),
        "evaluations": sum(c.evaluations for c in result.cycles),
    }


def _record(cell: Cell, outcome: dict, wall: float, result: RunResult | None = None) -> dict:
    """A cell's JSON record: the results.csv row, the per-cycle times and budgets, the cell."""
    row = {column: None for column in COLUMNS}
    row |= {
        "scenario": cell.scenario,
        "planner": cell.planner,
        "solver": cell.solver,
        "mode": cell.mode,
        "seed": cell.seed,
        "error": "",
    }
    row |= outcome
    row["wall_time_s"] = wall
    cycles = result.cycles if result is not None else []
    return {
        "cell": asdict(cell),
        "row": row,
        "cycle_times_s": [c.optimization_time_s for c in cycles],
        "cycle_budgets_s": [c.budget_s or c.cycle_duration_s for c in cycles],
        "traceback": None,
    }


def run_study(
    grid: Grid,
    out: Path,
    *,
    jobs: int = 1,
    dask_address: str | None = None,
    progress: bool = True,
    retry_errors: bool = False,
) -> StudyOutcome:
    """Run the grid's unfinished cells (joblib with ``jobs`` processes, or on the Dask
    scheduler at ``dask_address``), write each record as it finishes, then ``results.csv``."""
    jobs = integer(jobs, "--jobs", minimum=1, maximum=MAX_JOBS)
    cells_dir = _prepare(Path(out))
    done = {cell.key: rec for cell in grid.cells if (rec := _load(cells_dir, cell)) is not None}
    if retry_errors:
        done = {key: rec for key, rec in done.items() if rec["row"]["status"] != "error"}
    todo = [cell for cell in grid.cells if cell.key not in done]
    results = _dask(todo, grid, dask_address) if dask_address else _joblib(todo, grid, jobs)
    try:
        with tqdm(total=len(todo), unit="cell", disable=not progress or not todo) as bar:
            for record in results:
                path = cells_dir / f"{Cell(**record['cell']).key}.json"
                if path.resolve().parent != cells_dir.resolve():  # keys are sanitised; be sure
                    raise DataError(f"cell file {path} would lie outside {cells_dir}")
                _write_json(path, record)
                done[Cell(**record["cell"]).key] = record
                bar.update()
    except BaseException:
        # Ctrl-C, SIGTERM (the CLI turns it into KeyboardInterrupt) or an error: stop the
        # workers now; the finished cells are on disk, each complete, for a resumed run.
        _stop(results, joblib=not dask_address)
        raise
    records = [done[cell.key] for cell in grid.cells]
    results_csv = Path(out) / "results.csv"
    write_results(records, results_csv)
    return StudyOutcome(
        records, ran=len(todo), skipped=len(grid.cells) - len(todo), results_csv=results_csv
    )


def _prepare(out: Path) -> Path:
    """Create ``OUT/cells`` and prove it is writable before any cell runs."""
    cells_dir = out / "cells"
    try:
        cells_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=cells_dir):
            pass
    except OSError as err:
        raise DataError(f"--out {out}: cannot write there: {err.strerror or err}") from None
    return cells_dir


def _load(cells_dir: Path, cell: Cell) -> dict | None:
    """The finished record of ``cell``, or None; a record of another scenario version or a
    corrupt file is an error (the study directory belongs to one version of the inputs)."""
    path = cells_dir / f"{cell.key}.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        stored = Cell(**record["cell"])
        _check_record(record)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DataError(f"{path}: not a cell record ({err}); delete it to rerun the cell") from None
    if stored != cell:
        raise DataError(
            f"{path}: recorded for scenario file version {stored.digest}, the current one is "
            f"{cell.digest}; use a new --out directory (or delete the old cells)"
        )
    return record


def _exact(value: float) -> str:
    """``value`` as short as ``:g`` writes it where that is exact, else in full (two budget
    scales that ``:g`` writes alike would share a record)."""
    short = f"{value:g}"
    return short if float(short) == value else repr(float(value))


def _check_record(record: dict) -> None:
    """A ``TypeError`` unless ``record`` holds what the report reads: a row with a status and,
    for a completed run, its flags, numbers and per-cycle times."""
    row = record.get("row")
    if not isinstance(row, dict) or not isinstance(row.get("status"), str):
        raise TypeError("no row with a status")
    if row["status"] != "ok":
        return
    for name in ("success", "collision"):
        if not isinstance(row.get(name), bool):
            raise TypeError(f"row {name!r} is not true or false")
    for name in ("spec_robustness", "worst_cycle_share", "fallbacks"):
        if isinstance(row.get(name), bool) or not isinstance(row.get(name), int | float):
            raise TypeError(f"row {name!r} is not a number")
    times = record.get("cycle_times_s")
    if not isinstance(times, list) or not all(isinstance(t, int | float) for t in times):
        raise TypeError("cycle_times_s is not a list of numbers")


def _stop(results: Iterable[dict], *, joblib: bool) -> None:
    """Stop the cells in flight: close the result generator (joblib aborts its tasks, the Dask
    generator cancels its futures) and kill joblib's worker processes, which its reusable
    executor would otherwise keep busy with the abandoned cells."""
    close = getattr(results, "close", None)
    if close is not None:
        close()
    if not joblib:
        return
    try:
        from joblib.externals.loky import reusable_executor

        executor = reusable_executor._executor
    except (ImportError, AttributeError):  # pragma: no cover - another joblib layout
        return
    if executor is not None:
        executor.shutdown(wait=True, kill_workers=True)


def _joblib(todo: list[Cell], grid: Grid, jobs: int) -> Iterable[dict]:
    if not todo:
        return []
    parallel = Parallel(n_jobs=min(jobs, len(todo)), return_as="generator_unordered")
    with _workers_ignore_sigint():  # the call starts the worker processes
        return parallel(delayed(run_cell)(cell, grid.scenarios[cell.scenario]) for cell in todo)


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Start worker processes with SIGINT ignored (a process inherits an ignored signal and
    Python keeps it so): Ctrl-C in a terminal reaches the whole process group, and the study
    stops its workers itself (``_stop``), so a worker must not die of it with a traceback of
    its own, even while it is still importing."""
    if threading.current_thread() is not threading.main_thread():
        yield  # only the main thread may change signal handlers
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _dask(todo: list[Cell], grid: Grid, address: str) -> Iterator[dict]:
    """Records as the Dask cluster at ``address`` finishes them (same ``run_cell``)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ProblemError(
            "--dask needs dask.distributed: pip install 'mpc-stl[cluster]'"
        ) from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as err:
        raise ProblemError(f"--dask {address}: cannot connect to the scheduler: {err}") from None
    futures = []
    try:
        scenarios_on_cluster = {
            name: client.scatter(s, broadcast=True) for name, s in grid.scenarios.items()
        }
        futures = [
            client.submit(run_cell, cell, scenarios_on_cluster[cell.scenario], pure=False)
            for cell in todo
        ]
        for future in as_completed(futures):
            yield future.result()
    finally:
        if futures:  # stopped early: no cluster time for cells nobody waits for
            client.cancel(futures)
        client.close()


def _write_json(path: Path, record: dict) -> None:
    write_text(path, json.dumps(record, indent=1, sort_keys=True))


def write_results(records: Sequence[dict], path: Path) -> None:
    """``results.csv``: one row per cell in grid order, columns ``COLUMNS`` (empty = n/a)."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for record in records:
        writer.writerow({k: "" if v is None else v for k, v in record["row"].items()})
    write_text(path, text.getvalue())


@dataclass(frozen=True)
class Summary:
    """Aggregate of one (scenario, planner, solver): rates, pooled per-cycle planning times,
    and ratios to the baseline configuration of the same scenario (NaN when undefined)."""

    scenario: str
    config: str
    runs: int
    errors: int
    success_rate: float  # over all runs: an errored run did not succeed
    success_rate_excused: float  # the same with standing samples excused (NaN: not recorded)
    collision_rate: float  # over completed runs
    median_cycle_time_s: float  # pooled over every cycle of every completed run
    p95_cycle_time_s: float
    worst_cycle_share: float  # largest planning time / budget over all cycles
    median_spec_robustness: float
    fallbacks: int
    events: int = 0  # runtime-monitor events over completed runs
    emergency_stops: int = 0  # events answered by the brake
    time_ratio: float = float("nan")  # median cycle time / the baseline's
    success_ratio: float = float("nan")  # success rate / the baseline's


def aggregate(records: Sequence[dict], baseline: str) -> list[Summary]:
    """One ``Summary`` per (scenario, ``planner:solver``) in record order, with ratios to the
    ``baseline`` configuration (a ``planner:solver`` label) of the same scenario."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for record in records:
        row = record["row"]
        groups.setdefault((row["scenario"], f"{row['planner']}:{row['solver']}"), []).append(record)
    plain = {key: _summary(*key, group) for key, group in groups.items()}
    out = []
    for (scenario, _), summary in plain.items():
        base = plain.get((scenario, baseline))
        out.append(
            summary
            if base is None
            else replace(
                summary,
                time_ratio=_ratio(summary.median_cycle_time_s, base.median_cycle_time_s),
                success_ratio=_ratio(summary.success_rate, base.success_rate),
            )
        )
    return out


def _summary(scenario: str, config: str, group: list[dict]) -> Summary:
    completed = [r for r in group if r["row"]["status"] == "ok"]
    times = np.concatenate([r["cycle_times_s"] for r in completed] or [[]])
    shares = [r["row"]["worst_cycle_share"] for r in completed]
    robustness = [r["row"]["spec_robustness"] for r in completed]
    return Summary(
        scenario=scenario,
        config=config,
        runs=len(group),
        errors=len(group) - len(completed),
        success_rate=sum(bool(r["row"]["success"]) for r in completed) / len(group),
        success_rate_excused=(
            sum(bool(r["row"]["success_excused"]) for r in completed) / len(group)
            if all(r["row"].get("success_excused") is not None for r in completed)
            else float("nan")
        ),
        collision_rate=_mean([r["row"]["collision"] for r in completed]),
        median_cycle_time_s=float(np.median(times)) if times.size else float("nan"),
        p95_cycle_time_s=float(np.percentile(times, 95)) if times.size else float("nan"),
        worst_cycle_share=max(shares, default=float("nan")),
        median_spec_robustness=float(np.median(robustness)) if robustness else float("nan"),
        fallbacks=sum(r["row"]["fallbacks"] for r in completed),
        events=sum(r["row"].get("events") or 0 for r in completed),
        emergency_stops=sum(r["row"].get("emergency_stops") or 0 for r in completed),
    )


def _mean(values: Sequence) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _ratio(value: float, base: float) -> float:
    return value / base if base > 0 and np.isfinite(value) else float("nan")
