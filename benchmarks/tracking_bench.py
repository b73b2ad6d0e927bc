"""iLQR tracker timings: one reproduction of valet-a's HSMM reference and its Riccati sweeps.

The reproduction is the paper planner's (``references.reproduce`` with the ``paper`` settings:
rate-aware, input weight 10, at most 30 iterations, tolerance 1e-4) from valet-a's start. Every
backward sweep that reproduction makes is recorded and re-run twice: by ``numpy_backward`` below
(the library's sweep before it was compiled: a Python loop over the steps with small numpy
operations; kept here as the reference that ``tests/test_tracking_sweep.py`` checks the compiled
sweep against) and by the library's compiled sweep (``mpc_stl.tracking._backward``). Times are
CPU seconds (``time.process_time``, the median of ``--repeat`` runs), measured in the same run;
the ratio is what to compare across machines. Run: ``python benchmarks/tracking_bench.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator

import numpy as np

import scenarios
from mpc_stl import tracking
from mpc_stl.planners.paper import PaperSettings
from mpc_stl.references import fit_demonstrations, reproduce


def numpy_backward(a, b, lx, lxx, lu, luu, at_lb, at_ub, mu):
    """The reference Riccati sweep in the horizon-major layout (``a`` (N, nx, nx), ``b``
    (N, nx, nu), ``lx`` (N+1, nx), ``lxx`` (N+1, nx, nx), ``lu``, ``at_lb``, ``at_ub`` (N, nu));
    returns ``kff (N, nu)``, ``kfb (N, nu, nx)``, ``d1``, ``d2`` or ``None`` when a regularised
    ``Q_uu`` is not positive definite."""
    n, nx, nu = b.shape
    kff = np.zeros((n, nu))
    kfb = np.zeros((n, nu, nx))
    vx, vxx = lx[-1], lxx[-1]
    d1 = d2 = 0.0
    reg = mu * np.eye(nu)
    for k in range(n - 1, -1, -1):
        ak, bk = a[k], b[k]
        qx = lx[k] + ak.T @ vx
        qu = lu[k] + bk.T @ vx
        vxx_a = vxx @ ak
        qxx = lxx[k] + ak.T @ vxx_a
        quu = luu + bk.T @ vxx @ bk
        qux = bk.T @ vxx_a
        free = ~((at_lb[k] & (qu > 0)) | (at_ub[k] & (qu < 0)))
        if free.any():
            f = slice(None) if free.all() else np.flatnonzero(free)
            q_ff = (quu + reg) if free.all() else (quu + reg)[f][:, f]
            try:
                np.linalg.cholesky(q_ff)
            except np.linalg.LinAlgError:
                return None
            sol = np.linalg.solve(q_ff, np.concatenate([qu[f, None], qux[f]], axis=1))
            kff[k, f] = -sol[:, 0]
            kfb[k, f] = -sol[:, 1:]
        kk, kk_fb = kff[k], kfb[k]
        d1 += kk @ qu
        d2 += 0.5 * kk @ quu @ kk
        vx = qx + kk_fb.T @ (quu @ kk) + kk_fb.T @ qu + qux.T @ kk
        vxx = qxx + kk_fb.T @ quu @ kk_fb + kk_fb.T @ qux + qux.T @ kk_fb
        vxx = 0.5 * (vxx + vxx.T)
    return kff, kfb, d1, d2


def to_numpy_layout(a, b, lx, lxx, lu, luu, at_lb, at_ub, mu):
    """A recorded call of the compiled sweep (the library's layout) in ``numpy_backward``'s."""
    nx, n = b.shape[0], lu.shape[1]
    nu = lu.shape[0]
    return (
        a.reshape(nx, n, nx).transpose(1, 0, 2),
        b.reshape(nx, n, nu).transpose(1, 0, 2),
        lx.T,
        lxx.reshape(nx, n + 1, nx).transpose(1, 0, 2),
        lu.T,
        luu,
        at_lb.T,
        at_ub.T,
        mu,
    )


def numpy_in_library_layout(*call):
    """``numpy_backward`` as a drop-in for the library's sweep (its layout in and out)."""
    out = numpy_backward(*to_numpy_layout(*call))
    if out is None:
        return None
    kff, kfb, d1, d2 = out
    n, nu, nx = kfb.shape
    return kff.T, kfb.transpose(0, 2, 1).reshape(n, nu * nx).T, d1, d2


@contextlib.contextmanager
def _sweep(fn: Callable) -> Iterator[None]:
    """The tracker runs with ``fn`` as its backward sweep inside the block."""
    compiled = tracking._backward
    tracking._backward = fn
    try:
        yield
    finally:
        tracking._backward = compiled


def _cpu(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per timing (median)")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    sc = scenarios.load("valet-a")
    model = fit_demonstrations(sc.demonstrations(seed=0), 8, seed=0)
    s = PaperSettings()

    def reproduction() -> np.ndarray:
        return reproduce(
            model,
            sc.ego.vehicle,
            sc.ego.start,
            sc.n_samples,
            min_std=s.min_std,
            input_weight=s.input_weight,
            n_iter=s.track_iterations,
            tol=s.track_tol,
        )[0]

    compiled, calls = tracking._backward, []

    def recording(*call):
        calls.append(call)
        return compiled(*call)

    with _sweep(recording):
        x_compiled = reproduction()
    with _sweep(numpy_in_library_layout):
        x_numpy = reproduction()
        t_repro_numpy = _cpu(reproduction, args.repeat)
    t_repro = _cpu(reproduction, args.repeat)
    worst = 0.0
    for call in calls:
        mine, theirs = compiled(*call), numpy_in_library_layout(*call)
        if (mine is None) != (theirs is None):
            raise SystemExit("the compiled sweep and the reference disagree on failure")
        for m, t in zip(mine or (), theirs or (), strict=True):
            scale = max(float(np.max(np.abs(t))), 1e-300)
            worst = max(worst, float(np.max(np.abs(np.asarray(m) - t))) / scale)
    reference = [to_numpy_layout(*call) for call in calls]
    t_numpy = _cpu(lambda: [numpy_backward(*ref) for ref in reference], args.repeat)
    t_compiled = _cpu(lambda: [compiled(*call) for call in calls], args.repeat)
    n, nx, nu = reference[0][1].shape
    print(f"valet-a reproduction: {len(calls)} backward sweeps of N = {n}, nx = {nx}, nu = {nu}")
    print(f"one reproduction, numpy sweep:    {t_repro_numpy * 1e3:8.1f} ms CPU")
    print(f"one reproduction, compiled sweep: {t_repro * 1e3:8.1f} ms CPU")
    print(f"  ratio:                          {t_repro_numpy / t_repro:8.1f}x")
    print(f"one sweep, numpy reference:       {t_numpy / len(calls) * 1e3:8.3f} ms CPU")
    print(f"one sweep, compiled:              {t_compiled / len(calls) * 1e3:8.3f} ms CPU")
    print(f"  ratio:                          {t_numpy / t_compiled:8.1f}x")
    print(f"largest relative difference of the sweeps (gains, d1, d2): {worst:.1e}")
    print(
        f"largest difference of the reproductions' states: {np.abs(x_numpy - x_compiled).max():.1e}"
    )


if __name__ == "__main__":
    main()
