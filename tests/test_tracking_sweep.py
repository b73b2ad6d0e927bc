"""The compiled Riccati sweep of ``mpc_stl.tracking`` equals the numpy reference sweep kept in
``benchmarks/tracking_bench.py`` (the library's sweep before it was compiled): gains, predicted
cost terms and the "regularised Q_uu not positive definite" failure, on random well- and
ill-conditioned inputs with every pattern of clamped inputs; a whole iLQR run with either; and
concurrent tracks, which evaluate on buffers of their own."""

from __future__ import annotations

import itertools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from mpc_stl import Unicycle, tracking
from tests.scripts import load

bench = load("benchmarks/tracking_bench.py")

RTOL = 1e-9


def _library_layout(a, b, lx, lxx, lu, luu, at_lb, at_ub, mu):
    """Horizon-major arrays (``numpy_backward``'s layout) in the compiled sweep's."""
    n, nx, nu = b.shape
    return (
        a.transpose(1, 0, 2).reshape(nx, n * nx),
        b.transpose(1, 0, 2).reshape(nx, n * nu),
        lx.T,
        lxx.transpose(1, 0, 2).reshape(nx, (n + 1) * nx),
        lu.T,
        luu,
        at_lb.T,
        at_ub.T,
        mu,
    )


def _clamping(n: int, nu: int, rng: np.random.Generator):
    """Masks cycling over every pattern of (free, held either way, at one bound) per input.

    An input at both bounds (``lb == ub``) is held whatever its gradient's sign; one at a single
    bound is held or solved depending on that sign, which the sweep computes."""
    patterns = list(itertools.product(("free", "held", "one"), repeat=nu))
    at_lb, at_ub = np.zeros((n, nu), bool), np.zeros((n, nu), bool)
    for k in range(n):
        for i, kind in enumerate(patterns[k % len(patterns)]):
            if kind == "held":
                at_lb[k, i] = at_ub[k, i] = True
            elif kind == "one":
                (at_lb if rng.random() < 0.5 else at_ub)[k, i] = True
    return at_lb, at_ub


def _problem(nx: int, nu: int, n: int, ill: bool, seed: int):
    rng = np.random.default_rng(seed)
    if ill:  # state scales over 4 decades, Q_uu close to singular, tiny regularisation
        scale = np.logspace(-1, 1, nx)
        a = np.eye(nx) + 0.3 * rng.normal(size=(n, nx, nx)) * scale[:, None] / scale[None, :]
        b = rng.normal(size=(n, nx, nu)) * scale[:, None]
        q = np.linalg.qr(rng.normal(size=(n + 1, nx, nx)))[0]
        lxx = q @ (np.logspace(-6, 6, nx)[:, None] * np.swapaxes(q, 1, 2))
        luu = np.diag(np.logspace(-2, 0, nu))
        mu = 1e-9
    else:
        a = np.eye(nx) + 0.1 * rng.normal(size=(n, nx, nx))
        b = rng.normal(size=(n, nx, nu))
        m = rng.normal(size=(n + 1, nx, nx))
        lxx = m @ np.swapaxes(m, 1, 2)
        luu = 0.2 * np.eye(nu)
        mu = 1e-6
    lx = rng.normal(size=(n + 1, nx))
    lu = rng.normal(size=(n, nu))
    at_lb, at_ub = _clamping(n, nu, rng)
    return a, b, lx, lxx, lu, luu, at_lb, at_ub, mu


def _assert_same(mine, reference, rtol=RTOL):
    assert (mine is None) == (reference is None)
    for m, r in zip(mine or (), reference or (), strict=True):
        m, r = np.asarray(m), np.asarray(r)
        assert m.shape == r.shape
        np.testing.assert_allclose(m, r, rtol=0, atol=rtol * max(np.abs(r).max(), 1e-300))


def _reference_and_condition(args, monkeypatch):
    """The reference sweep and the largest condition number of the ``Q_uu`` it solved with."""
    solve, conditions = np.linalg.solve, [1.0]

    def recording(m, rhs):
        conditions.append(np.linalg.cond(m))
        return solve(m, rhs)

    with monkeypatch.context() as patch:
        patch.setattr(np.linalg, "solve", recording)
        return bench.numpy_in_library_layout(*args), max(conditions)


@pytest.mark.parametrize(
    ("nx", "nu", "n", "ill"),
    [(3, 1, 30, False), (5, 2, 40, False), (4, 3, 60, False), (5, 2, 12, True), (4, 3, 15, True)],
)
def test_compiled_sweep_equals_reference(nx, nu, n, ill, monkeypatch):
    """Equal to 1e-9 relative, or to rounding amplified by ``Q_uu``'s condition number
    (``100 eps cond``: the reference solves by LU, the compiled sweep by Cholesky; measured
    differences are 2e-17 - 3e-15 cond) when that is larger; the ill-conditioned inputs give
    condition numbers of 1e4 - 3e6."""
    one_sided_outcomes = set()
    for seed in range(3):
        numpy_args = _problem(nx, nu, n, ill, seed)
        args = _library_layout(*numpy_args)
        mine = tracking._backward(*args)
        reference, condition = _reference_and_condition(args, monkeypatch)
        assert (condition > 1e4) == ill
        _assert_same(mine, reference, max(RTOL, 100 * np.finfo(float).eps * condition))
        kff = mine[0]
        held = numpy_args[6].T & numpy_args[7].T
        assert held.any() and (kff[held] == 0).all() and (kff[~held] != 0).any()
        one_sided_outcomes |= set(kff[numpy_args[6].T ^ numpy_args[7].T] == 0)
    assert one_sided_outcomes == {True, False}  # the sign rule both holds and frees an input


def test_compiled_sweep_fails_where_reference_fails():
    """A regularised Q_uu with a negative pivot fails the sweep; the same direction held at its
    bounds, or enough regularisation, does not."""
    nx, nu, n = 4, 2, 20
    a, b, lx, lxx, lu = _problem(nx, nu, n, False, 7)[:5]
    b = 1e-3 * b  # Q_uu is about l_uu
    luu = np.diag([1.0, -1.0])
    no = np.zeros((n, nu), bool)
    second = no.copy()
    second[:, 1] = True
    cases = [(no, no, 1e-6, True), (second, second, 1e-6, False), (no, no, 2.0, False)]
    for lower, upper, mu, fails in cases:
        args = _library_layout(a, b, lx, lxx, lu, luu, lower, upper, mu)
        mine = tracking._backward(*args)
        _assert_same(mine, bench.numpy_in_library_layout(*args))
        assert (mine is None) == fails
    # a state cost that is negative at step 6 only: the sweep fails at step 5, its 15th of 20
    # (the earlier stages' values must not hide the flag)
    lxx_bad = lxx.copy()
    lxx_bad[6] = -1e4 * np.eye(nx)
    args = _library_layout(a, 1e3 * b, lx, lxx_bad, lu, np.eye(nu), no, no, 1e-6)
    assert tracking._backward(*args) is None
    assert bench.numpy_in_library_layout(*args) is None
    lxx_bad[6] = 0.0
    args = _library_layout(a, 1e3 * b, lx, lxx_bad, lu, np.eye(nu), no, no, 1e-6)
    mine = tracking._backward(*args)
    assert mine is not None
    _assert_same(mine, bench.numpy_in_library_layout(*args))


def test_track_with_reference_sweep_is_unchanged(monkeypatch):
    """A rate-aware iLQR run (clamped boxes, several iterations) gives the same result with the
    compiled sweep and with the reference."""
    dyn, n = Unicycle(0.1), 50
    along = 0.3 * np.arange(n + 1)  # an S-bend at 3 m/s: the rate boxes are active
    heading = np.arctan(0.8 * np.cos(along / 2.0))
    means = np.column_stack([along, 1.6 * np.sin(along / 2.0), np.cos(heading), np.sin(heading)])
    prec = np.broadcast_to(np.diag([50.0, 50.0, 5.0, 5.0]), (n + 1, 4, 4))
    kwargs = {
        "R": 1e-2,
        "u_bounds": ([0.0, -1.0], [4.0, 1.0]),
        "du_bounds": ([-0.3, -0.2], [0.2, 0.2]),
        "u_prev": [0.5, 0.0],
        "n_iter": 40,
    }
    compiled = tracking.track(dyn, np.zeros(3), means, prec, **kwargs)
    monkeypatch.setattr(tracking, "_backward", bench.numpy_in_library_layout)
    reference = tracking.track(dyn, np.zeros(3), means, prec, **kwargs)
    assert compiled.iterations == reference.iterations == 40
    assert compiled.cost == pytest.approx(reference.cost, rel=RTOL)
    # 40 iterations (the cap; 67 rate and 29 input bounds active) carry the sweeps' rounding
    # along: 1.5e-10 measured here
    np.testing.assert_allclose(compiled.u, reference.u, rtol=0, atol=1e-8)
    np.testing.assert_allclose(compiled.x, reference.x, rtol=0, atol=1e-8)


def test_threads_evaluate_on_their_own_buffers():
    """The compiled functions' numpy buffers are per thread: concurrent tracks give the
    sequential results exactly."""
    dyn, n = Unicycle(0.1), 60
    along = 0.25 * np.arange(n + 1)
    heading = np.full(n + 1, 0.2)
    means = np.column_stack([along, 0.2 * along, np.cos(heading), np.sin(heading)])
    prec = np.broadcast_to(np.diag([10.0, 10.0, 1.0, 1.0]), (n + 1, 4, 4))
    starts = [np.array([0.0, offset, 0.0]) for offset in np.linspace(-1.0, 1.0, 6)]

    def solve(x0):
        return tracking.track(dyn, x0, means, prec, u_bounds=([0.0, -0.5], [3.0, 0.5])).u

    expected = [solve(x0) for x0 in starts]
    with ThreadPoolExecutor(3) as pool:
        got = list(pool.map(solve, starts * 3))
    for k, u in enumerate(got):
        np.testing.assert_array_equal(u, expected[k % len(starts)])
