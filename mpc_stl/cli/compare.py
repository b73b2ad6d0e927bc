"""mpc-stl compare: a comparison study over scenarios x planners x solvers x seeds.

Seed 0 is the scenario as written, seed s > 0 its randomized variant s (the scenario file's
[randomize] ranges). Cells run in parallel (joblib processes, or a Dask cluster with --dask);
each finished cell is saved under OUT/cells, so rerunning the same command with the same --out
resumes the study. Writes OUT/results.csv, OUT/report.md and OUT/figures/*.png. SIGINT or
SIGTERM stops the workers and keeps the finished cells (exit status 130 / 143).
"""

from __future__ import annotations

import argparse
import os

from mpc_stl.cli import options
from mpc_stl.errors import ProblemError
from mpc_stl.planners import SOLVER_FREE
from mpc_stl.report import write_report
from mpc_stl.study import NO_SOLVER, make_grid, run_study
from mpc_stl.validate import MAX_CELLS, MAX_JOBS, MAX_SEED


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="run a comparison study (scenarios x planners x solvers x seeds) in parallel",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenarios", required=True, type=_names, metavar="A,B", help="scenarios")
    p.add_argument("--planners", type=_names, default=["nlp"], metavar="P,Q", help="(nlp)")
    p.add_argument("--solvers", type=_names, default=["ipopt"], metavar="S,T", help="(ipopt)")
    p.add_argument(
        "--seeds",
        type=options.integer(1, MAX_CELLS),
        required=True,
        metavar="N",
        help="seeds per configuration",
    )
    p.add_argument(
        "--seed-offset",
        type=options.integer(0, MAX_SEED),
        default=0,
        metavar="S",
        help="first seed (0: the scenario as written; 1: its first randomized variant)",
    )
    options.add_schedule(p)
    options.add_timing(p)
    options.add_monitor(p)
    p.add_argument(
        "--jobs",
        type=options.integer(1, MAX_JOBS),
        default=os.cpu_count() or 1,
        metavar="J",
        help="processes (default: all cores)",
    )
    p.add_argument("--dask", metavar="ADDRESS", help="run the cells on this Dask scheduler")
    p.add_argument(
        "--baseline", metavar="PLANNER:SOLVER", help="ratio reference (first configuration)"
    )
    p.add_argument("--retry-errors", action="store_true", help="rerun cells that raised")
    p.add_argument("--out", required=True, metavar="DIR", help="study directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    options.add_settings(p)
    p.set_defaults(func=execute)


def _baseline(text: str | None, configs: list[str]) -> str:
    if text is None:
        return configs[0]
    planner, _, solver = text.partition(":")
    label = f"{planner}:{NO_SOLVER if planner in SOLVER_FREE else solver}"
    if label not in configs:
        raise ProblemError(
            f"--baseline {text}: not in the grid; choose one of {', '.join(configs)}"
        )
    return label


def command(args: argparse.Namespace, baseline: str) -> list[str]:
    """The study's command line with every option explicit (what report.md quotes)."""
    argv = ["mpc-stl", "compare", "--scenarios", ",".join(args.scenarios)]
    argv += ["--planners", ",".join(args.planners), "--solvers", ",".join(args.solvers)]
    argv += ["--seeds", str(args.seeds), "--seed-offset", str(args.seed_offset)]
    argv += ["--mode", args.mode] + (["--cycles", str(args.cycles)] if args.cycles else [])
    argv += ["--period", f"{args.period:g}"] if args.mode == "periodic" else []
    argv += ["--untimed"] if args.untimed else []
    argv += ["--no-monitor"] if args.no_monitor else []
    argv += [] if args.budget == "cycle" else ["--budget", args.budget]
    argv += [] if args.budget_scale == 1 else ["--budget-scale", f"{args.budget_scale:g}"]
    argv += [f"--set={key}={value}" for key, value in args.overrides]
    argv += ["--dask", args.dask] if args.dask else ["--jobs", str(args.jobs)]
    return [*argv, "--baseline", baseline, "--out", str(args.out)]


def execute(args: argparse.Namespace) -> int:
    grid = make_grid(
        args.scenarios,
        args.planners,
        args.solvers,
        args.seeds,
        seed_offset=args.seed_offset,
        mode=args.mode,
        cycles=args.cycles,
        period=args.period,
        timed=not args.untimed,
        monitor=not args.no_monitor,
        overrides=dict(args.overrides),
        budget=args.budget,
        budget_scale=args.budget_scale,
    )
    baseline = _baseline(args.baseline, grid.configs())
    outcome = run_study(
        grid,
        args.out,
        jobs=args.jobs,
        dask_address=args.dask,
        progress=not args.quiet,
        retry_errors=args.retry_errors,
    )
    executor = f"dask scheduler {args.dask}" if args.dask else f"joblib, {args.jobs} processes"
    report = write_report(
        args.out,
        outcome.records,
        baseline=baseline,
        argv=command(args, baseline),
        executor=executor,
    )
    if not args.quiet:
        errors = sum(r["row"]["status"] == "error" for r in outcome.records)
        print(
            f"{outcome.ran} cells run, {outcome.skipped} already done, {errors} errors; "
            f"wrote {outcome.results_csv} and {report}"
        )
    return 0
