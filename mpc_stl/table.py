"""The paper's Table 1 ("Runtime measurements for continuous multi-cycle path planning") and
the verdict of a run, as plain text for the terminal.

Every planning step is a row: its time span, the exact robustness before and after this step's
optimisation, the planning wall time, the step's duration (the paper's "simulation time", the
budget the planning must fit in), the share of that budget used, and what the solver said /
what the loop did with the plan (why it was rejected and what ran instead). The robustness
after optimisation is that of the executed plan. Nothing is rounded away silently: non-finite
robustness prints as ``-inf``, a planner stopped by its budget says ``budget hit`` (the
budget is a hard wall-clock limit for the ``nlp`` planner), and over-budget steps are flagged
``OVER`` (the first plan, made at t = 0 before the car moves, is marked ``pre-start`` instead:
nothing waits for it).
"""

from __future__ import annotations

from collections.abc import Sequence

from mpc_stl.receding import CycleLog, RunResult

HEADER = (
    "Cycle",
    "t [s]",
    "Initial robustness",
    "Optimized robustness",
    "Optimization time [s]",
    "Cycle duration [s]",
    "Share of budget",
    "Status / fallback",
)
_RIGHT = 7  # the first seven columns are right-aligned numbers


def _cells(cycle: CycleLog) -> tuple[str, ...]:
    share = cycle.share
    status = cycle.solver_status
    if cycle.timed_out:
        status = f"budget hit: {status}"
    if cycle.trigger is not None:
        status = f"event: {cycle.trigger}; {status}"
    if cycle.rejected is not None:
        status += f"; rejected: {cycle.rejected.reason}; fallback: {cycle.fallback}"
        if cycle.stop_verified is not None:
            status += " (stop verified)" if cycle.stop_verified else " (stop NOT verified)"
    # the first plan is made at t = 0, before the car moves: nothing waits for it, so a long
    # first plan is no overrun (every later plan is made while the car drives)
    over = " OVER" if share > 1 and cycle.t_start > 0 else (" pre-start" if share > 1 else "")
    return (
        str(cycle.cycle),
        f"{cycle.t_start:g}-{cycle.t_end:g}",
        f"{cycle.initial_robustness:+.3f}",
        f"{cycle.optimized_robustness:+.3f}",
        f"{cycle.optimization_time_s:.3f}",
        f"{cycle.cycle_duration_s:.3f}",
        budget_share(share) + over,
        status,
    )


def budget_share(share: float) -> str:
    """A planning time's share of its budget, to 0.1 % (a 5.2 % plan against a 5 % goal
    does not read "5%")."""
    return f"{100 * share:.1f}%"


def cycle_table(cycles: Sequence[CycleLog]) -> str:
    """Table 1 as aligned text: a header, a rule and one line per planning step."""
    rows = [HEADER, *(_cells(c) for c in cycles)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]

    def line(row: tuple[str, ...]) -> str:
        cells = [
            cell.rjust(width) if i < _RIGHT else cell.ljust(width)
            for i, (cell, width) in enumerate(zip(row, widths, strict=True))
        ]
        return "  ".join(cells).rstrip()

    rule = "  ".join("-" * width for width in widths)
    return "\n".join([line(HEADER), rule, *(line(row) for row in rows[1:])])


def _spans(entries: dict[str, list[tuple[float, float]]]) -> str:
    parts = [
        f"{name} at " + ", ".join(f"{a:g}-{b:g} s" for a, b in spans)
        for name, spans in entries.items()
        if spans
    ]
    return "; ".join(parts) if parts else "none"


def result_block(result: RunResult) -> str:
    """The verdict: goal, collision, clearance, whole-task spec, entries, worst budget share."""
    geometry = result.geometry
    ego = result.scenario.ego
    collision = (
        f"yes, with {geometry.collision_obstacle} at {geometry.collision_time:g} s"
        if geometry.collision
        else "no"
    )
    verdict = "satisfied" if result.spec_satisfied else "VIOLATED"
    lines = [
        ("goal reached", geometry.goal_verdict(ego.heading_tolerance, ego.goal_region)),
        ("collision", collision),
        ("min clearance", f"{geometry.min_clearance_m:.3f} m"),
        ("spec robustness", f"{result.spec_robustness:+.3f} ({verdict}, whole task, executed)"),
        *_excused_line(result),
        ("forbidden entries", _spans(geometry.forbidden_entries)),
        ("red-light entries", _spans(geometry.red_entries)),
        (
            "worst planning share",
            f"{budget_share(result.worst_cycle_share)} of the budget "
            f"(cycle {result.worst_cycle.cycle})",
        ),
    ]
    width = max(len(key) for key, _ in lines)
    return "\n".join(f"  {key.ljust(width)}  {value}" for key, value in lines)


def _excused_line(result: RunResult) -> list[tuple[str, str]]:
    """The excused spec robustness, when it differs from the strict one (an obstacle came at
    the ego while it stood still; docs/safety.md)."""
    excused = result.spec_robustness_excused
    if excused is None or excused == result.spec_robustness:
        return []
    return [
        (
            "spec, standing excused",
            f"{excused:+.3f} (obstacle approaches to the standing ego removed)",
        )
    ]
