"""``mpc-stl robustness``: placeholder until its issue lands."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robustness", help="(not available yet)")
    p.set_defaults(func=execute)


def execute(args: argparse.Namespace) -> int:
    print("mpc-stl robustness: not available yet", file=sys.stderr)
    return 1
