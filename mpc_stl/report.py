"""``report.md`` of a comparison study: per-configuration table, ratios to a baseline, errors,
the exact command line and the machine, with the study figures embedded as relative links."""

from __future__ import annotations

import math
import os
import platform
import shlex
from collections.abc import Sequence
from pathlib import Path

from mpc_stl.atomic import write_text
from mpc_stl.plots.study import save_study_figures
from mpc_stl.study import Summary, aggregate

_CAPTIONS = {
    "success_rate": "Success rate (goal reached, no collision, spec robustness > 0)",
    "planning_time": "Planning time per cycle (log scale; dashed: cycle budget)",
    "robustness": "Whole-task spec robustness (space semantics; > 0: spec satisfied)",
}


def machine() -> str:
    """One line describing where the study ran: CPU model, cores, OS, Python."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            names = [
                line.split(":", 1)[1].strip() for line in info if line.startswith("model name")
            ]
        model = names[0] if names else model
    except OSError:
        pass
    return (
        f"{model}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}"
    )


def _num(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _pct(value: float) -> str:
    """A rate in whole percent, with as many decimals as it takes for a rate that is not 0 or
    1 not to read "0 %" or "100 %" (one collision in 300 runs is 0.3 %)."""
    if not math.isfinite(value):
        return "n/a"
    for digits in range(5):
        text = f"{100 * value:.{digits}f}"
        if value in (0.0, 1.0) or float(text) not in (0.0, 100.0):
            return f"{text} %"
    return f"{100 * value:g} %"


def _table(summaries: Sequence[Summary], baseline: str) -> list[str]:
    lines = [
        "| planner:solver | runs | errors | success | success, standing excused | collisions "
        "| median cycle time [s] "
        "| p95 cycle time [s] | worst cycle / budget | median robustness | fallbacks "
        f"| events (stops) | time / {baseline} | success / {baseline} |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summaries:
        lines.append(
            f"| {s.config} | {s.runs} | {s.errors} | {_pct(s.success_rate)} "
            f"| {_pct(s.success_rate_excused)} | {_pct(s.collision_rate)} | {_num(s.median_cycle_time_s)} "
            f"| {_num(s.p95_cycle_time_s)} | {_num(s.worst_cycle_share)} "
            f"| {_num(s.median_spec_robustness)} | {s.fallbacks} "
            f"| {s.events} ({s.emergency_stops}) | {_num(s.time_ratio, 2)} | {_num(s.success_ratio, 2)} |"
        )
    return lines


def _errors(records: Sequence[dict]) -> list[str]:
    failed = [r["row"] for r in records if r["row"]["status"] == "error"]
    if not failed:
        return []
    lines = ["## Errors", "", "Full tracebacks are in `cells/<cell>.json`.", ""]
    lines += [
        f"- {row['scenario']} {row['planner']}:{row['solver']} seed {row['seed']}: {row['error']}"
        for row in failed
    ]
    return [*lines, ""]


def write_report(
    out: Path,
    records: Sequence[dict],
    *,
    baseline: str,
    argv: Sequence[str],
    executor: str,
) -> Path:
    """Write ``OUT/report.md`` and ``OUT/figures/*.png`` for the study's ``records``.

    ``baseline`` is a ``planner:solver`` label, ``argv`` the command line (quoted verbatim),
    ``executor`` says how cells ran (e.g. "joblib, 4 processes").
    """
    out = Path(out)
    summaries = aggregate(records, baseline)
    figures = save_study_figures(records, out / "figures")
    modes = sorted({r["row"]["mode"] for r in records})
    seeds = sorted({r["row"]["seed"] for r in records})
    lines = [
        "# Comparison study",
        "",
        f"- command: `{shlex.join(argv)}`",
        f"- machine: {machine()}",
        f"- executor: {executor}",
        f"- mode: {', '.join(modes)}; seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}); "
        "seed 0 is the scenario as written, seed s > 0 its randomized variant s",
        f"- baseline for the ratios: `{baseline}` (same scenario)",
        "",
        "Success = goal reached, no collision (shapely check of the executed footprint) and "
        "whole-task spec robustness > 0; its rate counts errored runs as failures. *Success, "
        "standing excused* reads the spec with the samples excused where an obstacle came at "
        "the standing ego (`spec_robustness_excused`, docs/safety.md; n/a for cells recorded "
        "before it was kept). The other "
        "columns are over completed runs. Cycle times pool every planning cycle of every run; "
        "*worst cycle / budget* is the largest planning time over its cycle's budget "
        "(> 1: not real-time). Ratios: this configuration's median cycle time (success rate) "
        "over the baseline's; n/a when the baseline's is 0 or missing.",
        "",
    ]
    for scenario in dict.fromkeys(s.scenario for s in summaries):
        lines += [
            f"## {scenario}",
            "",
            *_table([s for s in summaries if s.scenario == scenario], baseline),
            "",
        ]
    lines += _errors(records)
    lines += ["## Figures", ""]
    for name, path in figures.items():
        lines += [f"![{_CAPTIONS[name]}]({path.relative_to(out).as_posix()})", ""]
    report = out / "report.md"
    write_text(report, "\n".join(lines))
    return report
