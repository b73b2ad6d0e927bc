"""The staged NLP's constraint Jacobian and Lagrangian Hessian by the chain rule through its
outlined values (``mpc_stl.problem.stages``) against CasADi's own derivatives of the same
graph, per scenario, in one run.

Both are evaluated in CasADi's virtual machine (no compiler needed; the compiled library's
calls are measured in docs/realtime.md): the same sparsity, the largest difference at random
points and multipliers (relative to the largest entry), and the median time per call of each,
interleaved. Ratios: CasADi's own / the chain rule's.

    python benchmarks/staged_derivatives.py [--scenarios valet-a,valet-b] [--calls 30]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

import scenarios
from mpc_stl.planners import NLPPlanner
from mpc_stl.problem.stages import staged_nlp
from mpc_stl.references import fit_demonstrations


@dataclass(frozen=True)
class Comparison:
    """One problem's two derivative pairs, measured."""

    same_sparsity: bool
    largest_difference: float  # over both functions and every point, relative
    own_ms: tuple[float, float]  # CasADi's own: Jacobian, Hessian (median per call)
    ours_ms: tuple[float, float]  # the chain rule's


def compare(problem, encoding: str = "smooth", calls: int = 30, seed: int = 0) -> Comparison:
    """CasADi's own derivatives of ``problem``'s staged NLP against the chain rule's."""
    nlp, derivatives, _ = staged_nlp(problem, encoding, problem.k)
    if not derivatives:
        raise ValueError("this problem has no outlined values: both derivatives are CasADi's")
    solver = ca.nlpsol("own", "ipopt", nlp, {"print_time": False})
    own = (solver.get_function("nlp_jac_g"), solver.get_function("nlp_hess_l"))
    ours = (derivatives["jac_g"], derivatives["hess_lag"])
    same = own[0].sparsity_out(1) == ours[0].sparsity_out(1)
    same = same and own[1].sparsity_out(0) == ours[1].sparsity_out(0)
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(3):
        z, p = rng.normal(size=nlp["x"].numel()), rng.normal(size=nlp["p"].numel())
        points.append((z, p, rng.normal(), rng.normal(size=nlp["g"].numel())))
    largest = 0.0
    for z, p, lam_f, lam_g in points:
        pairs = [(own[0](z, p)[1], ours[0](z, p)[1])]
        pairs.append((own[1](z, p, lam_f, lam_g), ours[1](z, p, lam_f, lam_g)))
        for a, b in pairs:
            a, b = np.asarray(a.full()), np.asarray(b.full())
            largest = max(largest, float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300)))
    z, p, lam_f, lam_g = points[0]
    times: dict[str, list[float]] = {name: [] for name in ("oj", "uj", "oh", "uh")}
    for _ in range(calls):  # interleaved, so that drifts of the machine hit both alike
        for name, function, args in (
            ("oj", own[0], (z, p)),
            ("uj", ours[0], (z, p)),
            ("oh", own[1], (z, p, lam_f, lam_g)),
            ("uh", ours[1], (z, p, lam_f, lam_g)),
        ):
            start = time.perf_counter()
            function(*args)
            times[name].append(1e3 * (time.perf_counter() - start))
    median = {name: float(np.median(values)) for name, values in times.items()}
    return Comparison(same, largest, (median["oj"], median["oh"]), (median["uj"], median["uh"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="valet-a,valet-b")
    parser.add_argument("--calls", type=int, default=30, help="timed calls of each function")
    args = parser.parse_args()
    for name in args.scenarios.split(","):
        scenario = scenarios.load(name)
        model = fit_demonstrations(scenario.demonstrations(seed=0), 8, seed=0)
        problem = NLPPlanner(scenario, model).problem
        c = compare(problem, calls=args.calls)
        print(
            f"== {name}: same sparsity {c.same_sparsity}, largest difference "
            f"{c.largest_difference:.1e} (relative to the largest entry)\n"
            f"   Jacobian: CasADi's own {c.own_ms[0]:.2f} ms, chain rule {c.ours_ms[0]:.2f} ms "
            f"per call ({c.own_ms[0] / c.ours_ms[0]:.2f}x)\n"
            f"   Hessian:  CasADi's own {c.own_ms[1]:.2f} ms, chain rule {c.ours_ms[1]:.2f} ms "
            f"per call ({c.own_ms[1] / c.ours_ms[1]:.2f}x)"
        )


if __name__ == "__main__":
    main()
