"""Planning time against the horizon: does the NLP grow linearly with N?

A unicycle drives past a box that moves across its path (a known, time-varying signal) to a goal
reached at the end; the horizon N = 50 ... 800 samples (dt = 0.1 s, so 5 ... 80 s of task, with
the distances scaled to match). For each N: the NLP build time, a cold solve, and a warm
re-solve after the obstacle prediction changed (the receding-horizon case). The log-log slope
of time against N is fitted by least squares (goal <= 1.2: about linear growth).

    python benchmarks/scaling.py [--horizons 50,100,200,400,800]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mpc_stl import Unicycle
from mpc_stl.problem import Problem

DT = 0.1
SPEED = 1.5  # m/s: the goal lies where a 1.5 m/s drive ends


def make_problem(n: int) -> tuple[Problem, dict]:
    t_end = n * DT
    length = SPEED * t_end
    spec = (
        f"always[0,{t_end:g}](not (x > ob_xlb and x < ob_xub and y > ob_ylb and y < ob_yub)) and "
        f"always[0,{t_end:g}](y < 2.5 and y > -2.5) and "
        f"eventually[{t_end - 1:g},{t_end:g}](x > {length - 1:g} and abs(y) < 0.5)"
    )
    signals = obstacle(n, length, 0.0)
    problem = Problem(
        Unicycle(DT),
        spec,
        [0.0, 0.0, 0.0],
        n,
        u_bounds=([0.0, -1.0], [3.0, 1.0]),
        du_bounds=([-0.2, -0.2], [0.2, 0.2]),
        signals=signals,
        margin=0.1,
    )
    return problem, signals


def obstacle(n: int, length: float, delay: float) -> dict[str, np.ndarray]:
    """A 1 x 1 m box crossing the road at half way, moving up at 0.6 m/s."""
    t = np.arange(n + 1) * DT
    y = -3.0 + 0.6 * np.maximum(t - 0.45 * n * DT - delay, 0.0)
    x0 = 0.5 * length
    return {
        "ob_xlb": np.full(n + 1, x0 - 0.5),
        "ob_xub": np.full(n + 1, x0 + 0.5),
        "ob_ylb": y - 0.5,
        "ob_yub": y + 0.5,
    }


def straight_guess(n: int, length: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.column_stack([np.linspace(0, length, n + 1), np.zeros(n + 1), np.zeros(n + 1)])
    u = np.column_stack([np.full(n, SPEED), np.zeros(n)])
    return x, u


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="50,100,200,400,800")
    args = parser.parse_args()
    horizons = [int(h) for h in args.horizons.split(",")]
    rows = []
    print(
        f"{'N':>5} {'build [s]':>10} {'cold [s]':>9} {'iters':>6} {'warm [s]':>9} "
        f"{'iters':>6} {'robustness':>11}"
    )
    for n in horizons:
        start = time.perf_counter()
        problem, _ = make_problem(n)
        problem.prepare()
        build = time.perf_counter() - start
        cold = problem.solve(initial_guess=straight_guess(n, SPEED * n * DT))
        moved = obstacle(n, SPEED * n * DT, delay=0.5)
        warm = problem.solve(signals=moved, warm_start=cold)
        rows.append((n, build, cold.solve_time, warm.solve_time))
        print(
            f"{n:>5} {build:>10.3f} {cold.solve_time:>9.3f} {cold.iterations:>6} "
            f"{warm.solve_time:>9.3f} {warm.iterations:>6} {warm.robustness:>11.3f}"
        )
    data = np.array(rows)
    log_n = np.log(data[:, 0])
    for label, column in (("build", 1), ("cold solve", 2), ("warm solve", 3)):
        slope = np.polyfit(log_n, np.log(data[:, column]), 1)[0]
        print(f"log-log slope of {label} time against N: {slope:.2f} (goal <= 1.2)")


if __name__ == "__main__":
    main()
