"""``mpc-stl run``: a receding-horizon simulation of a scenario (not available yet)."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="simulate a scenario with the receding-horizon planner")
    p.add_argument("scenario", help="built-in scenario name or path to a scenario TOML file")
    p.set_defaults(func=execute)


def execute(args: argparse.Namespace) -> int:
    print(
        "mpc-stl run: the receding-horizon planner is not available yet in this version; "
        "see README.md for what works today (mpc-stl robustness, mpc-stl scenarios).",
        file=sys.stderr,
    )
    return 1
