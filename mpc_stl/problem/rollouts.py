"""Many input sequences at once: batched rollouts through the model and their exact scores.

The global strategies (:mod:`mpc_stl.problem.strategies`) try hundreds of input sequences per
iteration; each is rolled out by one batched CasADi call (``mapaccum`` over the steps,
``map`` over the candidates, built once per size) and scored by
:class:`~mpc_stl.stl.semantics.BatchRobustness` in one vectorised pass.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from mpc_stl.problem.definition import Definition
from mpc_stl.problem.strategies import rate_limit
from mpc_stl.stl.semantics import BatchRobustness


class Rollouts:
    """Batched rollouts and scores of one problem's input sequences after a pinned history."""

    def __init__(self, problem: Definition) -> None:
        self.problem = problem
        self._fns: dict[tuple[str, int, int], ca.Function] = {}
        self._scorer: BatchRobustness | None = None

    def trajectories(
        self, fixed_x: np.ndarray, fixed_u: np.ndarray, u_prev: np.ndarray, u_free: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """States ``(B, N+1, nx)`` and inputs ``(B, N, nu)``: the pinned history (states
        ``fixed_x``, inputs ``fixed_u``) followed by the model's response to ``u_free``
        ``(B, N-m, nu)`` (rate-limited from ``u_prev`` or the last pinned input where bounded)."""
        pb = self.problem
        m = fixed_u.shape[0]
        b = u_free.shape[0]
        if pb.du_bounds is not None:
            u_free = rate_limit(u_free, fixed_u[-1] if m else u_prev, *pb.du_bounds)
        u_free = np.clip(u_free, *pb.u_bounds)
        nx, nu = pb.dynamics.nx, pb.dynamics.nu
        steps = pb.N - m
        fn = self._batched("rollout", steps, b)
        start = np.tile(fixed_x[-1][:, None], (1, b))
        xs_free = np.asarray(fn(start, u_free.reshape(b * steps, nu).T), dtype=float)
        xs_free = xs_free.T.reshape(b, steps, nx)
        xs = np.concatenate([np.broadcast_to(fixed_x, (b, m + 1, nx)), xs_free], axis=1)
        us = np.concatenate([np.broadcast_to(fixed_u, (b, m, nu)), u_free], axis=1)
        return xs, us

    def score(
        self, signals: Mapping[str, np.ndarray], xs: np.ndarray, us: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact robustness of ``B`` trajectories (for one that leaves the state bounds, at
        most minus its largest violation) and whether each stays inside them."""
        pb = self.problem
        values = dict(signals) | self.signals(xs, us)
        if self._scorer is None:
            self._scorer = BatchRobustness(pb.formula, pb.dt)
        return pb.penalised(self._scorer(values), xs)

    def signals(self, xs: np.ndarray, us: np.ndarray) -> dict[str, np.ndarray]:
        """``Definition.trajectory_signals`` of ``B`` trajectories at once, each ``(B, N+1)``."""
        dyn, pb = self.problem.dynamics, self.problem
        upad = np.concatenate([us, us[:, -1:]], axis=1)
        rows = {name: xs[:, :, i] for i, name in enumerate(dyn.state_names)}
        rows |= {name: upad[:, :, i] for i, name in enumerate(dyn.input_names)}
        if pb.outputs is not None:
            b, n1 = xs.shape[:2]
            fn = self._batched("outputs", n1, b)
            out = np.asarray(fn(xs.reshape(-1, dyn.nx).T, upad.reshape(-1, dyn.nu).T))
            rows |= {name: out[j].reshape(b, n1) for j, name in enumerate(pb.output_names)}
        return rows

    def _batched(self, what: str, steps: int, b: int) -> ca.Function:
        """The model's rollout over ``steps`` (``mapaccum``) or the outputs of ``steps``
        samples, mapped over ``b`` candidates; built once per size."""
        key = (what, steps, b)
        if key not in self._fns:
            if what == "rollout":
                fn = self.problem.dynamics.step.mapaccum("rollout", steps)
            else:
                fn = self.problem.outputs.map(steps)
            self._fns[key] = fn.map(b)
        return self._fns[key]
