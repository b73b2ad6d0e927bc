"""The shared Bayesian-optimisation set-up: seeded, and BLAS single-threaded while it suggests."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from mpc_stl.bayesopt import make_optimizer, register


def _fitted(seed: int, own_register: bool = False):
    optimizer = make_optimizer({"a": (-1.0, 1.0), "k": (0, 4, int)}, seed, samples=200)
    for params in optimizer.random_sample(6):
        target = -((params["a"] - 0.3) ** 2) - params["k"]
        if own_register:
            register(optimizer, params, target)
        else:
            optimizer.register(params=params, target=target)
    return optimizer


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_register_observes_like_bayes_opts_own():
    ours, theirs = _fitted(5, own_register=True), _fitted(5)
    assert len(ours.space) == len(theirs.space) == 6
    np.testing.assert_array_equal(ours.space.params, theirs.space.params)
    np.testing.assert_array_equal(ours.space.target, theirs.space.target)
    assert ours.max == theirs.max
    assert ours.suggest() == theirs.suggest()


def test_suggestions_run_with_one_blas_thread(monkeypatch):
    optimizer = _fitted(0)
    seen = []
    fit = optimizer._gp.fit

    def recording(*args, **kwargs):
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
        return fit(*args, **kwargs)

    monkeypatch.setattr(optimizer._gp, "fit", recording)
    with threadpool_limits(limits=2):  # what a caller may have set; a 1-core machine has 1
        before = _blas_threads()
        suggestion = optimizer.suggest()
        after = _blas_threads()  # restored for the caller
    assert seen and set(seen) == {1}
    assert after == before
    assert -1.0 <= suggestion["a"] <= 1.0 and suggestion["k"] in range(5)


def test_suggestions_are_seeded():
    assert _fitted(3).suggest() == _fitted(3).suggest()
