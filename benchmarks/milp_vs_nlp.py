"""MILP (exact, HiGHS) against the NLP (local, IPOPT) on growing horizons.

Double-integrator reach-avoid and either-or tasks (the shapes of tests/test_problem.py) with
N = 10 .. 160 steps at a fixed dt. The task is scaled with the horizon T = N dt: the geometry
stays, the spec's time bounds are fractions of T, and the input / velocity bounds shrink as
(T0 / T)^2 and T0 / T (T0 = 6 s), which is the same task in rescaled time, so the best
robustness stays comparable (0.5 m, half the goal box) across N.

For each N: MILP wall time (build + solve) and optimum, or "timeout" at the time limit; NLP wall
time (build + solve with restarts) and exact robustness; the time ratio MILP / NLP and the
robustness gap MILP - NLP (>= 0 up to solver tolerance when the MILP is optimal). Then the fitted
log-log growth exponent of each time with N (MILP timeouts left out of the fit).

    python benchmarks/milp_vs_nlp.py [--horizons 10 20 40 80 160] [--time-limit 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpc_stl import DoubleIntegrator
from mpc_stl.milp import MILPProblem
from mpc_stl.problem import Problem

T0 = 6.0  # the unscaled task's duration (tests/test_problem.py)
U_MAX0, V_MAX0 = 2.0, 3.0


def _box(xmin: float, xmax: float, ymin: float, ymax: float) -> str:
    return f"(x > {xmin} and x < {xmax} and y > {ymin} and y < {ymax})"


def spec(task: str, n: int, dt: float) -> str:
    """The task's spec with time bounds at fractions of T = n dt (whole samples)."""
    end = f"{n * dt:.10g}"
    two_thirds = f"{(2 * n // 3) * dt:.10g}"
    text = (
        f"always[0,{end}](not {_box(2, 3, 1.5, 3.5)}) and "
        f"eventually[{two_thirds},{end}]({_box(4, 5, 4, 5)})"
    )
    if task == "either-or":
        text += (
            f" and (eventually[0,{two_thirds}]({_box(0, 1, 3.5, 4.5)}) or "
            f"eventually[0,{two_thirds}]({_box(3.5, 4.5, 0, 1)}))"
        )
    return text


def bounds(n: int, dt: float) -> tuple[tuple, tuple]:
    scale = T0 / (n * dt)
    u, v = U_MAX0 * scale**2, V_MAX0 * scale
    return ([-u, -u], [u, u]), ([-1, -1, -v, -v], [6, 6, v, v])


def run(task: str, n: int, dt: float, time_limit: float, restarts: int, nlp_encoding: str):
    text = spec(task, n, dt)
    u_bounds, x_bounds = bounds(n, dt)
    dyn = DoubleIntegrator(2, dt=dt)
    start = time.perf_counter()
    milp = MILPProblem(
        dyn, text, np.zeros(4), n, u_bounds=u_bounds, x_bounds=x_bounds, time_limit=time_limit
    ).solve()
    milp_time = time.perf_counter() - start
    start = time.perf_counter()
    nlp = Problem(
        dyn, text, np.zeros(4), n, u_bounds=u_bounds, x_bounds=x_bounds, margin=np.inf
    ).solve(encoding=nlp_encoding, restarts=restarts)
    nlp_time = time.perf_counter() - start
    return milp, milp_time, nlp, nlp_time


def growth(ns: list[int], times: list[float]) -> str:
    if len(ns) < 2:
        return "n/a (fewer than 2 points)"
    slope = np.polyfit(np.log(ns), np.log(times), 1)[0]
    return f"time ~ N^{slope:.2f} (fit over N = {ns[0]}..{ns[-1]}, {len(ns)} points)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40, 80, 160])
    parser.add_argument("--dt", type=float, default=0.2)
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--restarts", type=int, default=3)
    parser.add_argument("--nlp-encoding", default="smooth", choices=["smooth", "bilinear"])
    args = parser.parse_args()
    print(
        f"dt = {args.dt:g} s, MILP time limit {args.time_limit:g} s (HiGHS, one-sided big-M), "
        f"NLP: ipopt, {args.nlp_encoding} max, {args.restarts} restarts; times are wall "
        "seconds including the build"
    )
    for task in ("reach-avoid", "either-or"):
        print(f"\n{task}")
        header = (
            f"{'N':>5} {'binaries':>9} {'MILP s':>8} {'MILP rho':>10} {'NLP s':>8} "
            f"{'NLP rho':>10} {'MILP/NLP':>9} {'gap':>9}  MILP status"
        )
        print(header)
        fits: dict[str, tuple[list[int], list[float]]] = {"MILP": ([], []), "NLP": ([], [])}
        for n in args.horizons:
            milp, mt, nlp, nt = run(
                task, n, args.dt, args.time_limit, args.restarts, args.nlp_encoding
            )
            binaries = milp.encoding.split(", ")[1].split()[0]
            optimal = milp.success
            rho = f"{milp.robustness:10.4f}" if np.isfinite(milp.robustness) else f"{'-':>10}"
            shown_time = f"{mt:8.2f}" if optimal else f"{'timeout':>8}"
            gap = milp.robustness - nlp.robustness
            gap_text = f"{gap:9.4f}" if np.isfinite(gap) else f"{'-':>9}"
            ratio = f"{mt / nt:.1f}" if optimal else f">{mt / nt:.1f}"  # timeout: a lower bound
            print(
                f"{n:>5} {binaries:>9} {shown_time} {rho} {nt:8.2f} {nlp.robustness:10.4f} "
                f"{ratio:>9} {gap_text}  {milp.status}"
            )
            if optimal:
                fits["MILP"][0].append(n)
                fits["MILP"][1].append(mt)
            fits["NLP"][0].append(n)
            fits["NLP"][1].append(nt)
        for name, (ns, times) in fits.items():
            print(f"  {name} growth: {growth(ns, times)}")


if __name__ == "__main__":
    main()
