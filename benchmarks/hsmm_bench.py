"""HSMM timings: fit (4 demos x 200 steps, D = 4, K = 10), reproduction (200 steps) and the outer
search's ``with_timing(...)`` + ``reference(...)``. Goal: <= 2 ms per reproduction.

Ratios are against baselines measured in the same run: the textbook forward recursion that
shifts the whole residual-duration table every step, and hmmlearn's GaussianHMM fit with the
same number of EM iterations (if installed). Run: ``python benchmarks/hsmm_bench.py``.
"""

from __future__ import annotations

import time

import numpy as np

from hsmm import HSMM, pose_to_features
from hsmm.forward import forward_variable


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _shift_forward(initial, transmat, pmf, n_steps):
    a = initial.copy()
    terminal = transmat.sum(axis=1) == 0
    out = np.empty((n_steps, len(a)))
    out[0] = a.sum(axis=1)
    for t in range(1, n_steps):
        end = a[:, 0].copy()
        a = (
            np.concatenate([a[:, 1:], np.zeros((len(a), 1))], axis=1)
            + (transmat.T @ end)[:, None] * pmf
        )
        a[terminal, 0] += end[terminal]
        out[t] = a.sum(axis=1)
    return out


def _demos(rng: np.random.Generator) -> list[np.ndarray]:
    t = np.linspace(0, 20, 200)
    out = []
    for _ in range(4):
        theta = 0.6 * np.sin(2 * np.pi * t / 20 + 0.1 * rng.standard_normal())
        xy = np.cumsum(3 * 0.1 * np.column_stack([np.cos(theta), np.sin(theta)]), axis=0)
        poses = np.column_stack([xy + 0.3 * rng.standard_normal(2), theta])
        out.append(pose_to_features(poses + rng.normal(scale=[0.05, 0.05, 0.01], size=poses.shape)))
    return out


def main() -> None:
    rng = np.random.default_rng(0)
    demos = _demos(rng)
    model = HSMM(10, reg_covar=1e-3)
    fit = _best(lambda: model.fit(demos), 5)
    print(f"fit (4 x 200 x D=4, K=10): {fit * 1e3:8.2f} ms  ({model.n_iter_} EM iterations)")
    try:
        from hmmlearn.hmm import GaussianHMM

        lengths = [len(d) for d in demos]
        base = _best(
            lambda: GaussianHMM(
                10, covariance_type="full", n_iter=model.n_iter_, tol=0.0, random_state=0
            ).fit(np.concatenate(demos), lengths),
            5,
        )
        print(
            f"  hmmlearn GaussianHMM fit, same iterations: {base * 1e3:8.2f} ms  (ratio ours/hmmlearn {fit / base:.2f})"
        )
    except ImportError:
        print("  hmmlearn not installed: no fit baseline")

    pmf = model.duration_pmf()
    initial = model.startprob_[:, None] * pmf
    ours = _best(lambda: forward_variable(initial, model.transmat_, pmf, 200), 200)
    naive = _best(lambda: _shift_forward(initial, model.transmat_, pmf, 200), 200)
    print(f"max_duration used: {model.max_duration_} steps")
    print(
        f"forward recursion (200 steps): {ours * 1e3:6.3f} ms; shifting-table baseline {naive * 1e3:6.3f} ms (speed-up {naive / ours:.2f}x)"
    )
    rep = _best(lambda: model.reference(200), 200)
    start = demos[0][60]
    rep_start = _best(lambda: model.reference(200, start=start), 200)
    shifts = rng.integers(-3, 4, size=10)
    knobs = _best(
        lambda: model.with_timing(duration_shifts=shifts, skip=[4]).reference(200, start=start), 200
    )
    print(f"reference(200):                               {rep * 1e3:6.3f} ms")
    print(f"reference(200, start=obs):                    {rep_start * 1e3:6.3f} ms")
    print(
        f"with_timing(shifts, skip) + reference(200, start): {knobs * 1e3:6.3f} ms  (goal <= 2 ms: {'met' if knobs <= 2e-3 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
