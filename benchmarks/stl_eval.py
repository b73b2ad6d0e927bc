"""Evaluation time of a nested STL formula: mpc_stl's numpy semantics against rtamt.

Both compute the offline discrete-time robustness of the same formula on the same seeded
signals (the values are checked to agree at t = 0). rtamt is timed on a short signal first;
the full length runs only if the linear extrapolation stays under ``--rtamt-budget`` seconds,
otherwise the ratio is reported at the short length (and said so).

    python benchmarks/stl_eval.py [--n 100000] [--dt 0.1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import rtamt

from mpc_stl.stl import parse, trace

SPEC = (
    "always[0,10]((x > 0) implies eventually[0,2](y > 0.5)) "
    "and ((abs(x) < 2) until[0,1] (y > -1) or eventually[0,5](x + y > 1)) "
    "and (x > -3) until (not (y < -3.5))"
)


def signals(n: int, dt: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Smooth random signals: a few sines with seeded frequencies plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    out = {}
    for name in ("x", "y"):
        freqs = rng.uniform(0.05, 1.0, 3)
        out[name] = sum(np.sin(f * t + rng.uniform(0, 6)) for f in freqs) + 0.1 * rng.normal(size=n)
    return out


def best_time(fn, repeats: int) -> tuple[float, object]:
    best, value = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    return best, value


def rtamt_eval(text: str, data: dict[str, np.ndarray], dt: float) -> float:
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in data:
        spec.declare_var(name, "float")
    spec.spec = text
    spec.set_sampling_period(dt, "s", 0.1)
    spec.parse()
    n = len(next(iter(data.values())))
    dataset = {"time": list(np.arange(n) * dt), **{k: list(v) for k, v in data.items()}}
    return float(spec.evaluate(dataset)[0][1])


def compare(formula, n: int, dt: float, repeats: int) -> tuple[float, float]:
    data = signals(n, dt)
    ours, value = best_time(lambda: trace(formula, data, dt)[0], repeats)
    theirs, reference = best_time(lambda: rtamt_eval(str(formula), data, dt), 1)
    if abs(value - reference) > 1e-9:
        raise SystemExit(f"values disagree at n={n}: mpc_stl {value!r}, rtamt {reference!r}")
    return ours, theirs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="samples of the full signal")
    parser.add_argument("--dt", type=float, default=0.1)
    parser.add_argument("--short", type=int, default=10_000, help="samples of the short run")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the numpy timing")
    parser.add_argument("--rtamt-budget", type=float, default=300.0, help="seconds for rtamt")
    args = parser.parse_args()

    formula = parse(SPEC)
    print(f"formula: {formula}")
    print(f"horizon {formula.horizon:g} s, dt {args.dt:g} s")
    bounded = parse(SPEC.rsplit(" and ", 1)[0])
    data = signals(args.n, args.dt)
    smooth, _ = best_time(lambda: trace(bounded, data, args.dt, semantics="smooth"), 1)
    print(f"mpc_stl smooth trace of the bounded part, n={args.n}: {smooth * 1e3:.1f} ms")

    ours, theirs = compare(formula, args.short, args.dt, args.repeats)
    print(
        f"n={args.short}: mpc_stl {ours * 1e3:.2f} ms, rtamt {theirs:.2f} s, ratio {theirs / ours:.0f}x"
    )
    estimate = theirs * args.n / args.short
    if estimate > args.rtamt_budget:
        print(
            f"n={args.n}: rtamt estimated at {estimate:.0f} s > budget {args.rtamt_budget:g} s; "
            f"not run. The ratio above is measured at n={args.short}."
        )
        return
    ours, theirs = compare(formula, args.n, args.dt, args.repeats)
    print(
        f"n={args.n}: mpc_stl {ours * 1e3:.2f} ms, rtamt {theirs:.2f} s, ratio {theirs / ours:.0f}x"
    )


if __name__ == "__main__":
    main()
