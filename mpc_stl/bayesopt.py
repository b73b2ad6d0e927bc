"""Bayesian optimisation set-up shared by the planners' outer searches (bayes_opt).

The library maximises its acquisition on mixed integer spaces with a differential evolution
that takes seconds to minutes per suggestion in 15-30 dimensions; maximising on random samples
respects the integer dimensions and takes ~0.05 s, which is what a planning cycle can afford.
``gp_restarts`` sets how many extra L-BFGS starts fit the Gaussian process's hyperparameters
per suggestion (bayes_opt's default: 5); the fit is ~90 % of a suggestion's time, so the
``nlp`` planner, which screens against a cycle budget, fits once (``gp_restarts=0``).
Observations go straight to the optimiser's target space (:func:`register`): bayes_opt's own
``register`` also rebuilds the list of all results for its logger on every call, quadratic in
the observations (0.07 s of a 31-observation screening, measured).

A suggestion runs with BLAS limited to one thread: the fit's Cholesky factorisations are of a
few hundred rows, where OpenBLAS's threads only wait for each other, and on a loaded 2-core
machine they waited so long that a 160 x 160 factorisation took 54 ms instead of 0.16 ms
(measured: a 160-reproduction search of the ``paper`` planner spent 120 of its 220 s there).
"""

from __future__ import annotations

import warnings
from functools import cache

from bayes_opt import BayesianOptimization, acquisition
from threadpoolctl import ThreadpoolController


class SampledUCB(acquisition.UpperConfidenceBound):
    """Upper confidence bound maximised on ``n_random`` random samples only."""

    def __init__(self, n_random: int = 2000, kappa: float = 2.576) -> None:
        super().__init__(kappa=kappa)
        self.n_random = n_random

    def suggest(self, gp, target_space, n_random=None, n_smart=0, fit_gp=True, random_state=None):
        with _threadpools().limit(limits=1, user_api="blas"):
            return super().suggest(
                gp, target_space, self.n_random, 0, fit_gp=fit_gp, random_state=random_state
            )


@cache
def _threadpools() -> ThreadpoolController:
    """The process's thread pools, found once: ``threadpool_limits`` searches the loaded
    libraries on every call (3 ms, a fifth of a screening's suggestions, measured)."""
    return ThreadpoolController()


def make_optimizer(
    bounds: dict, seed: int, samples: int = 2000, gp_restarts: int = 5
) -> BayesianOptimization:
    """A quiet, seeded optimiser over ``bounds`` (``(low, high)`` or ``(low, high, int)``)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optimizer = BayesianOptimization(
            f=None,
            pbounds=bounds,
            acquisition_function=SampledUCB(samples),
            random_state=seed,
            verbose=0,
            allow_duplicate_points=True,
        )
    optimizer.set_gp_params(n_restarts_optimizer=gp_restarts)
    return optimizer


def register(optimizer: BayesianOptimization, params: dict, target: float) -> None:
    """Add one observation of ``target`` at ``params`` to ``optimizer``, quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optimizer.space.register(params, target)
