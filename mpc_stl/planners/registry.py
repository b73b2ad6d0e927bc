"""What the CLI, the studies and the reports know about planners: one ``PlannerEntry`` each.

An entry names the planner, its settings dataclass (the knobs ``--set key=value`` may change)
and whether it solves NLPs (then it takes a ``solver``; otherwise its runs record no solver).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from mpc_stl.errors import ProblemError
from mpc_stl.planners.base import Planner

RESERVED = ("solver", "seed")
"""Settings with their own option (``--solver``, ``--seed``), so ``--set`` does not take them."""


@dataclass(frozen=True)
class PlannerEntry:
    """A planner as the registry lists it; ``factory(scenario, model, settings)`` builds it."""

    name: str
    settings: type
    uses_solver: bool
    factory: Callable[..., Planner]

    def setting_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.settings) if f.name not in RESERVED)

    def make_settings(
        self, overrides: Mapping[str, str] | None = None, *, solver: str | None, seed: int
    ) -> Any:
        """The settings dataclass from its defaults, ``--set`` texts (typed by the field's
        annotation), ``solver`` (NLP planners) and ``seed``; a bad key or value is one line."""
        hints = typing.get_type_hints(self.settings)
        values: dict[str, Any] = {"seed": seed}
        if self.uses_solver and solver is not None:
            values["solver"] = solver
        for key, text in (overrides or {}).items():
            if key not in self.setting_names():
                hint = f" (it has its own option --{key})" if key in RESERVED else ""
                raise ProblemError(
                    f"--set {key}: not a setting of planner {self.name}{hint}; "
                    f"known: {', '.join(self.setting_names())}"
                )
            values[key] = parse_value(text, hints[key], f"--set {key}")
        return self.settings(**values)


def parse_value(text: str, kind: Any, where: str) -> Any:
    """``text`` as a value of type ``kind``: ``bool``, ``int``, ``float``, ``str`` or
    ``T | None`` (``none``)."""
    options = typing.get_args(kind) if isinstance(kind, types.UnionType) else (kind,)
    if type(None) in options and text.strip().lower() in ("none", "null"):
        return None
    kind = next(option for option in options if option is not type(None))
    word = text.strip().lower()
    try:
        if kind is bool:
            if word not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return word in ("true", "1", "yes")
        if kind is int:
            return int(word)
        if kind is float:
            value = float(word)
            if not math.isfinite(value):
                raise ValueError
            return value
    except ValueError:
        raise ProblemError(
            f"{where}: expected {'true or false' if kind is bool else f'a finite {kind.__name__}'}"
            f"{' or none' if type(None) in options else ''}, got {text!r:.40}"
        ) from None
    return text


def configuration(entry: PlannerEntry, settings: Any) -> dict:
    """``summary.json``'s ``config``: planner, solver (``None`` without NLP) and settings."""
    return {
        "planner": entry.name,
        "solver": settings.solver if entry.uses_solver else None,
        "settings": dataclasses.asdict(settings),
    }
