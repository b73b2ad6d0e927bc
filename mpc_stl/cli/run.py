"""mpc-stl run: simulate a scenario in receding horizon, print the paper's Table 1 and the
verdict, and write summary.json, trajectory.csv, obstacles.csv and figures to --out.

Exit status 0 when the run completed (also when the spec was violated: the numbers say so),
2 on bad input (unknown scenario, options out of range, output folder not usable), 130 / 143
when stopped by SIGINT / SIGTERM (nothing is left half written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpc_stl.cli import options
from mpc_stl.errors import DataError, ProblemError
from mpc_stl.pipeline import WORLDS, check_run, run_scenario, world_factory
from mpc_stl.planners import PLANNERS, planner_entry
from mpc_stl.problem.backends import SOLVERS
from mpc_stl.receding import RunSettings
from mpc_stl.results import check_output, write_run
from mpc_stl.table import cycle_table, result_block
from mpc_stl.validate import MAX_SEED

RUNS = Path("runs")
"""Where runs go by default: RUNS/SCENARIO-PLANNER-seedN."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="simulate a scenario with the receding-horizon planner",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "scenario",
        help="built-in scenario name, path to a scenario TOML file, or an IR-SIM world YAML "
        "(with --spec)",
    )
    p.add_argument(
        "--spec",
        type=Path,
        metavar="FILE",
        help="spec file of an IR-SIM world YAML (default: the one its custom.mpc_stl.spec "
        "names, as 'mpc-stl scenarios export' writes it); docs/irsim.md",
    )
    p.add_argument(
        "--world",
        choices=WORLDS,
        default="builtin",
        help="the simulator: builtin, or irsim (IR-SIM, the paper's simulator; needs the "
        "[irsim] extra) (default: %(default)s)",
    )
    p.add_argument(
        "--render",
        action="store_true",
        help="with --world irsim: record IR-SIM's own view into irsim.gif and irsim.png",
    )
    p.add_argument(
        "--planner",
        choices=list(PLANNERS),
        default="nlp",
        help="nlp: this project's NLP planner; paper: the paper's baseline (default: %(default)s)",
    )
    p.add_argument(
        "--solver",
        choices=SOLVERS,
        default="ipopt",
        help="NLP solver of the nlp planner (default: %(default)s)",
    )
    options.add_schedule(p)
    p.add_argument(
        "--seed",
        type=options.integer(0, MAX_SEED),
        default=0,
        help="0: the scenario as written; N > 0: its randomized variant N, as in compare "
        "(default: %(default)s)",
    )
    options.add_timing(p)
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help=f"output folder (default: {RUNS}/SCENARIO-PLANNER-seedN)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing output folder (only one that mpc-stl run wrote)",
    )
    options.add_monitor(p)
    p.add_argument(
        "--strict-history",
        action="store_true",
        help="verify plans on the whole executed history, also where an obstacle came at the "
        "ego while it stood still (by default those samples are excused; docs/safety.md)",
    )
    p.add_argument("--animate", action="store_true", help="also write run.gif")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    options.add_settings(p)
    p.set_defaults(func=execute)


def default_out(scenario: str, planner: str, seed: int) -> Path:
    """``runs/SCENARIO-PLANNER-seedN``; :class:`DataError` if it would resolve outside
    ``runs/`` (scenario names are checked when loaded; this is the second line of defence)."""
    out = RUNS / f"{scenario}-{planner}-seed{seed}"
    root = RUNS.resolve()
    if out.resolve().parent != root:
        raise DataError(f"the default output folder {out} would lie outside {root}; give --out")
    return out


def _progress(quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm

    return lambda steps: tqdm(steps, desc="simulating", unit="step", file=sys.stderr)


def execute(args: argparse.Namespace) -> int:
    import scenarios

    settings = RunSettings(
        mode=args.mode,
        cycles=args.cycles,
        period=args.period,
        seed=args.seed,
        timed=not args.untimed,
        monitor=not args.no_monitor,
        excuse_standing=not args.strict_history,
        budget=args.budget,
        budget_scale=args.budget_scale,
    )
    entry = planner_entry(args.planner)
    overrides = dict(args.overrides)
    check_run(args.planner, args.solver, settings, overrides)  # bad settings: before work
    world_factory(args.world, render=args.render)  # a missing extra: before work
    if args.scenario.endswith((".yaml", ".yml")):
        from mpc_stl.irsim.scenario import load_world

        scenario = load_world(Path(args.scenario), args.spec)
    elif args.spec is not None:
        raise ProblemError("--spec goes with an IR-SIM world file (.yaml)")
    else:
        scenario = scenarios.load(args.scenario)
    out = args.out or default_out(scenario.name, args.planner, args.seed)
    if args.seed:
        scenario = scenario.variant(args.seed)
    check_output(out, overwrite=args.overwrite)
    if not args.quiet:
        print(f"{scenario.name}: learning from demonstrations ...", file=sys.stderr)
    result = run_scenario(
        scenario,
        planner=args.planner,
        solver=args.solver,
        settings=settings,
        progress=_progress(args.quiet),
        overrides=overrides,
        world=args.world,
        render=args.render,
    )
    files = write_run(result, out, overwrite=args.overwrite, animate=args.animate)
    timing = "" if settings.timed else ", untimed"
    timing += "" if settings.monitor else ", monitor off"
    timing += "" if settings.excuse_standing else ", strict history"
    if settings.budget != "cycle" or settings.budget_scale != 1:
        timing += f", budget {settings.budget} x {settings.budget_scale:g}"
    solver = f", solver {args.solver}" if entry.uses_solver else ""
    print(
        f"{scenario.name}, world {args.world}, planner {args.planner}{solver}, mode {args.mode}, "
        f"seed {args.seed}{timing}: {len(result.cycles)} planning steps "
        f"({len(result.events)} triggered by the monitor)"
    )
    print(cycle_table(result.cycles))
    print()
    print("result")
    print(result_block(result))
    print()
    print(f"files in {out}: " + ", ".join(path.name for path in files))
    return 0
