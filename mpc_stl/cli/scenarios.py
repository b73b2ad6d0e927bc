"""``mpc-stl scenarios``: list the built-in scenarios; ``show`` validates one and draws it;
``export`` writes one as an IR-SIM world file and its sidecar (docs/irsim.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mpc_stl.atomic import save_figure
from mpc_stl.errors import ScenarioError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios, or validate and draw one",
        description="Without arguments: list the built-in scenarios. 'show NAME|FILE': validate "
        "the scenario, print a summary and write scenario_NAME.png (map, regions, obstacles, "
        "start, goal, demonstrations) to --out (default: runs, the folder of run outputs). "
        "'export NAME|FILE --format irsim': write NAME.yaml (an IR-SIM world: irsim.make "
        "loads it) and NAME.toml (spec, regions, lights, timing) to --out.",
    )
    p.add_argument(
        "action", nargs="?", choices=["show", "export"], help="show or export one scenario"
    )
    p.add_argument("scenario", nargs="?", metavar="NAME|FILE", help="built-in name or TOML file")
    p.add_argument(
        "--out", type=Path, default=Path("runs"), help="folder for the figure (default: runs)"
    )
    p.add_argument(
        "--format", choices=["irsim"], default="irsim", help="export format (default: irsim)"
    )
    p.set_defaults(func=execute)


def _summary(scenario, demos) -> str:
    from mpc_stl.stl import robustness as stl_robustness
    from mpc_stl.world import ego_signals, true_signals

    ego = scenario.ego
    lines = [
        f"{scenario.name}: {scenario.description}",
        f"  file      {scenario.path}",
        f"  timing    T = {scenario.duration:g} s, dt = {scenario.dt:g} s, "
        f"{scenario.n_samples} samples, {scenario.cycles} cycles; sensor range {scenario.sensor_range:g} m",
        f"  ego       {ego.length:g} x {ego.width:g} m (covered by {ego.discs} discs of radius {ego.disc_radius:.3f} m), "
        f"{ego.vehicle.describe()}, "
        f"goal in {ego.goal_region!r}",
        "  regions   " + ", ".join(f"{n} ({k})" for n, k in scenario.region_kinds.items()),
        "  obstacles " + ", ".join(f"{o.id} ({o.motion.kind})" for o in scenario.obstacles),
    ]
    if scenario.lights:
        lines.append(
            "  lights    "
            + ", ".join(f"{lt.id} on {lt.region}, red {list(lt.red)}" for lt in scenario.lights)
        )
    lines.append(f"  spec      {scenario.spec_text}")
    signals = true_signals(scenario)
    formula = scenario.formula()
    rob = [stl_robustness(formula, {**signals, **ego_signals(d, ego)}, scenario.dt) for d in demos]
    lines.append(
        f"  demos     {len(demos)}, spec robustness with true signals: "
        + ", ".join(f"{r:+.3f}" for r in np.asarray(rob, dtype=float))
    )
    return "\n".join(lines)


def execute(args: argparse.Namespace) -> int:
    import scenarios

    if args.action is None:
        if args.scenario is not None:
            raise ScenarioError(
                f"unexpected argument {args.scenario!r}; did you mean 'show {args.scenario}'?"
            )
        for name in scenarios.names():
            print(f"{name:<12} {scenarios.load(name).description}")
        return 0
    if args.scenario is None:
        raise ScenarioError(f"'scenarios {args.action}' needs a built-in name or a scenario file")
    if args.action == "export":
        from mpc_stl.irsim.export import export

        for path in export(args.scenario, args.out):
            print(path)
        return 0
    scenario = scenarios.load(args.scenario)
    demos = scenario.demonstrations()
    print(_summary(scenario, demos))

    from mpc_stl.plots import scenario_figure

    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ScenarioError(f"--out {args.out}: cannot create the directory: {err}") from None
    target = args.out / f"scenario_{scenario.name}.png"
    if target.resolve().parent != args.out.resolve():  # names are checked on load; twice is safe
        raise ScenarioError(f"the figure {target} would lie outside --out {args.out}")
    fig = scenario_figure(scenario, demos)
    try:
        save_figure(fig, target, dpi=130)
    except OSError as err:
        raise ScenarioError(f"--out {args.out}: cannot write the figure: {err}") from None
    print(f"  figure    {target}")
    return 0
