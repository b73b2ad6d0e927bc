"""Option types of the command line: every number is checked where argparse reads it, so a bad
value is one line naming the option (``argument --period: must be ...``) and exit status 2."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from mpc_stl.receding import BUDGETS, MODES, RunSettings
from mpc_stl.validate import MAX_STEPS


def integer(minimum: int, maximum: int) -> Callable[[str], int]:
    """An integer in ``[minimum, maximum]``."""

    def convert(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {_show(text)}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {_show(text)}")
        if value > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum}, got {_show(text)}")
        return value

    convert.__name__ = "integer"
    return convert


def real(*, positive: bool = False, unit: str = "") -> Callable[[str], float]:
    """A finite float (``positive``: > 0); NaN, inf and overflowing text are refused."""
    suffix = f" {unit}" if unit else ""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a number{suffix}, got {_show(text)}"
            ) from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number{suffix}, got {_show(text)}")
        if positive and value <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {_show(text)}")
        return value

    convert.__name__ = "number"
    return convert


def setting(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` of ``--set`` (the planner's settings class types and checks the value)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {_show(text)}")
    return key.strip(), value.strip()


def add_schedule(parser: argparse.ArgumentParser) -> None:
    """When ``run`` and ``compare`` plan: ``--mode``, ``--cycles``, ``--period``."""
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="cycles",
        help="cycles: the task cut into --cycles planning cycles; periodic: replan every "
        "--period seconds; single: one plan at t = 0 with the obstacles' true motion, executed "
        "open loop (the paper's single-cycle planning) (default: %(default)s)",
    )
    parser.add_argument(
        "--cycles",
        type=integer(1, MAX_STEPS),
        metavar="M",
        help="planning cycles (default: the scenario's)",
    )
    parser.add_argument(
        "--period",
        type=real(positive=True, unit="s"),
        default=RunSettings.period,
        metavar="S",
        help="replanning period in seconds, periodic mode (default: %(default)s)",
    )


def add_timing(parser: argparse.ArgumentParser) -> None:
    """The wall-clock options of ``run`` and ``compare``: ``--budget``, ``--budget-scale``,
    ``--untimed``."""
    parser.add_argument(
        "--budget",
        choices=BUDGETS,
        default="cycle",
        help="cycle: each plan may take its step's duration; paper: the paper's Table 1 timing "
        "for 4 cycles (no limit for cycle 1, then 7.65, 8.172, 9.412 s) (default: %(default)s)",
    )
    parser.add_argument(
        "--budget-scale",
        type=real(positive=True),
        default=1.0,
        metavar="F",
        help="multiply the wall-clock budgets by F (default: %(default)s)",
    )
    parser.add_argument(
        "--untimed",
        action="store_true",
        help="give planners no wall-clock budget, so results do not depend on machine load",
    )


def add_monitor(parser: argparse.ArgumentParser) -> None:
    """``--no-monitor``, shared by ``run`` and ``compare``."""
    parser.add_argument(
        "--no-monitor",
        action="store_true",
        help="drive each plan to the next planning step without the runtime monitor's "
        "per-step checks (no event-triggered replans or emergency stops, no retries while "
        "braking: the paper's loop; docs/safety.md)",
    )


def add_settings(parser: argparse.ArgumentParser) -> None:
    """The repeatable ``--set KEY=VALUE`` option of ``run`` and ``compare``."""
    parser.add_argument(
        "--set",
        dest="overrides",
        type=setting,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a planner setting (repeatable), e.g. --set k=5 --set solve_budget=2; "
        "see docs/planners.md",
    )


def _show(text: str, width: int = 40) -> str:
    return repr(text if len(text) <= width else text[: width - 3] + "...")
