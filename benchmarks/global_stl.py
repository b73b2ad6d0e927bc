"""Global solving of disjunctive STL problems: Problem.solve() per strategy against stlpy and
the exact MILP, in one run.

Rows: stlpy's five benchmarks (mpc_stl.examples, stlpy's geometry and initial states,
DoubleIntegrator(2, dt=1), inputs in [-2, 2], Q = 0.1 diag(0, 0, 1, 1), R = 0.1 I) and seeded
random double-integrator problems (reach-avoid, either-or with dwell, tight inputs; horizons
10..40) whose optimum the MILP proves positive. Columns:

- for every strategy in mpc_stl.problem.strategies.STRATEGIES: the exact robustness of
  ``Problem(...).solve(strategy=name)`` with default settings and its wall time (build + solve),
  and the exact robustness with ``margin=np.inf`` as a share of the MILP optimum;
- stlpy's ScipyGradientSolver (same Q, R; it has no input bounds) on the stlpy rows, timed here,
  its plan judged by stlpy's own ``robustness`` on y = (states, inputs);
- the MILP's optimum (``*``: time limit, incumbent not proven) and wall time.

Then: share satisfied per method, median / worst ratio robustness / MILP optimum (margin=inf),
geometric-mean speed-up against stlpy's scipy solver, and the log-log slope of time against
the horizon per method.

    python benchmarks/global_stl.py [--quick] [--count 50] [--time-limit 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpc_stl.examples import (
    KINDS,
    Certificate,
    Example,
    certified_problems,
    certify,
    either_or,
    reach_avoid,
    stlpy_benchmarks,
)
from mpc_stl.problem import Problem, Solution
from mpc_stl.problem.strategies import STRATEGIES

RANDOM_HORIZONS = [10, 15, 20, 25, 30, 35, 40]


def solve(problem: Problem, strategy: str) -> tuple[Solution, float]:
    """One default-settings solve with ``strategy``, timed including the build."""
    start = time.perf_counter()
    sol = problem.solve(strategy=strategy)
    return sol, time.perf_counter() - start


def stlpy_scipy(example: Example) -> tuple[float, float, float]:
    """stlpy's ScipyGradientSolver on a stlpy benchmark: (robustness by stlpy's judge, wall
    seconds, largest |u|); NaN robustness when scipy reports failure (stlpy keeps no plan)."""
    import stlpy.benchmarks
    from stlpy.solvers import ScipyGradientSolver
    from stlpy.systems import DoubleIntegrator

    name, args = example.stlpy
    spec = getattr(stlpy.benchmarks, name)(*args).GetSpecification()
    solver = ScipyGradientSolver(
        spec, DoubleIntegrator(2), example.x0, example.horizon, verbose=False
    )
    solver.AddQuadraticCost(example.problem().Q, example.problem().R)
    start = time.perf_counter()
    x, u, _, _ = solver.Solve()
    elapsed = time.perf_counter() - start
    if x is None:
        return float("nan"), elapsed, float("nan")
    # judged on the true rollout: stlpy's own rollout copies an earlier sample into the last one
    rho = float(spec.robustness(np.vstack([x, u]), 0)[0])
    return rho, elapsed, float(np.max(np.abs(u)))


def slope(horizons: list[int], times: list[float]) -> str:
    if len(set(horizons)) < 2:
        return "n/a"
    return f"N^{np.polyfit(np.log(horizons), np.log(times), 1)[0]:.2f}"


def geomean(values: list[float]) -> float:
    return float(np.exp(np.mean(np.log(values)))) if values else float("nan")


class Table:
    """Rows printed as they are measured; the measurements kept for the summary."""

    def __init__(self) -> None:
        self.rows: list[dict] = []
        cols = [f"{s + ' rho':>14} {'s':>6} {'inf/opt':>7}" for s in STRATEGIES]
        print(
            f"{'problem':<28} {'N':>3} " + " ".join(cols) + f" {'scipy rho':>9} {'s':>7}"
            f" {'|u|max':>6} {'MILP opt':>9} {'s':>6}",
            flush=True,
        )

    def add(self, example: Example, cert: Certificate, with_scipy: bool) -> None:
        row = {"name": example.name, "N": example.horizon, "cert": cert, "strategies": {}}
        texts = []
        for name in STRATEGIES:
            sol, seconds = solve(example.problem(), name)
            best, _ = solve(example.problem(margin=np.inf), name)
            ratio = best.robustness / cert.optimum if cert.positive else float("nan")
            row["strategies"][name] = (sol.robustness, seconds, ratio)
            texts.append(f"{sol.robustness:+14.3f} {seconds:6.2f} {ratio:7.2f}")
        scipy_text = f"{'-':>9} {'-':>7} {'-':>6}"
        if with_scipy:
            row["scipy"] = rho, seconds, umax = stlpy_scipy(example)
            scipy_text = f"{rho:+9.3f} {seconds:7.2f} {umax:6.2f}"
        mark = " " if cert.proven else "*"
        print(
            f"{example.name:<28} {example.horizon:>3} " + " ".join(texts) + f" {scipy_text}"
            f" {cert.optimum:+8.3f}{mark} {cert.solve_time:6.2f}",
            flush=True,
        )
        self.rows.append(row)

    def summary(self) -> None:
        print("\nsummary (exact space robustness; wall seconds including the build)")
        rows = self.rows
        stl = [r for r in rows if "scipy" in r]
        rnd = [r for r in rows if "scipy" not in r]
        for name in STRATEGIES:
            values = [r["strategies"][name] for r in rows]
            satisfied = sum(v[0] > 0 for v in values)
            ratios = [v[2] for v in values if np.isfinite(v[2])]
            speedups = [r["scipy"][1] / r["strategies"][name][1] for r in stl]
            times = [r["strategies"][name][1] for r in rnd]
            print(
                f"  {name}: satisfied {satisfied}/{len(rows)} "
                f"(stlpy {sum(r['strategies'][name][0] > 0 for r in stl)}/{len(stl)}, "
                f"random {sum(r['strategies'][name][0] > 0 for r in rnd)}/{len(rnd)}); "
                f"margin=inf robustness / MILP optimum: median {np.median(ratios):.2f}, "
                f"worst {min(ratios):.2f} over {len(ratios)} certified; "
                f"speed-up vs stlpy scipy (geometric mean over {len(stl)}): "
                f"{geomean(speedups):.1f}x; time vs horizon {slope([r['N'] for r in rnd], times)}"
            )
        if stl:
            sat = sum(r["scipy"][0] > 0 for r in stl)
            print(f"  stlpy ScipyGradientSolver: satisfied {sat}/{len(stl)} (no input bounds)")
        proven = [r for r in rnd if r["cert"].proven]
        print(
            f"  MILP (HiGHS): time vs horizon "
            f"{slope([r['N'] for r in proven], [r['cert'].solve_time for r in proven])}, "
            f"median {np.median([r['cert'].solve_time for r in rows]):.2f} s per problem"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 stlpy rows, 6 random N=10..15")
    parser.add_argument("--count", type=int, default=50, help="random certified problems")
    parser.add_argument("--time-limit", type=float, default=60.0, help="MILP seconds")
    args = parser.parse_args()
    if args.quick:
        benchmarks, count, horizons = [reach_avoid(), either_or()], 6, [10, 15]
    else:
        benchmarks, count, horizons = stlpy_benchmarks(), args.count, RANDOM_HORIZONS
    print(
        f"strategies {', '.join(STRATEGIES)}; MILP time limit {args.time_limit:g} s; "
        f"random kinds {', '.join(KINDS)}, horizons {horizons}\n"
    )
    table = Table()
    for example in benchmarks:
        table.add(example, certify(example, args.time_limit), with_scipy=True)

    def report(example: Example, cert: Certificate) -> None:
        verdict = "certified" if cert.positive else "skipped"
        print(
            f"  MILP {verdict:<9} {example.name:<28} {cert.optimum:+.3f} "
            f"{cert.solve_time:6.2f} s  {cert.status}",
            flush=True,
        )

    print(f"\ncertifying random problems until {count} are positive:")
    problems = certified_problems(count, horizons, time_limit=args.time_limit, progress=report)
    print()
    for example, cert in problems:
        table.add(example, cert, with_scipy=False)
    table.summary()


if __name__ == "__main__":
    main()
