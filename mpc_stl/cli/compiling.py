"""``mpc-stl compile``: compile the ``nlp`` planner's NLP of scenarios into the user cache.

Generating and compiling the C of one scenario's NLP takes minutes (valet-a: about 5 min on
a 2-core machine), once per problem structure; afterwards every run, study cell and variant
of that scenario loads the library in milliseconds and solves 1.6 - 1.9x faster
(``--set compiled=auto``, the default; docs/realtime.md). The cache is
``$MPC_STL_CACHE``, else ``$XDG_CACHE_HOME/mpc-stl``, else ``~/.cache/mpc-stl``.
"""

from __future__ import annotations

import argparse
import time

from mpc_stl.cli.options import add_settings
from mpc_stl.errors import DependencyError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compile",
        help="compile the nlp planner's NLP of scenarios into the user cache",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", nargs="+", help="built-in scenario name or scenario TOML file")
    add_settings(p)
    p.set_defaults(func=execute)


def execute(args: argparse.Namespace) -> int:
    import scenarios
    from mpc_stl.pipeline import learn_planner
    from mpc_stl.problem.compiled import cache_dir, compiler
    from mpc_stl.receding import RunSettings

    if compiler() is None:
        raise DependencyError("mpc-stl compile needs a C compiler ($CC, cc or gcc); none found")
    overrides = dict(args.overrides) | {"compiled": "yes"}
    loaded = [scenarios.load(name) for name in args.scenario]  # bad names: before work
    print(f"compiling into {cache_dir()} (minutes per scenario the first time)", flush=True)
    for scenario in loaded:
        start = time.perf_counter()
        _, config = learn_planner(scenario, settings=RunSettings(), overrides=overrides)
        took = time.perf_counter() - start
        library = config["nlp_library"] or "not compiled"
        print(f"{scenario.name}: {library} ({took:.1f} s)", flush=True)
    return 0
