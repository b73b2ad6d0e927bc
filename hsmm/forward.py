"""The explicit-duration (Yu / Levinson) forward recursion used for reproduction.

Input is the residual-duration table of step 0, ``initial[i, d-1] = P(z_0 = i, the visit lasts
d more steps including step 0)``. A visit of state ``i`` entered at step ``s`` with duration
``d ~ pmf[i]`` ends at ``s + d - 1``; the mass ending at ``t`` re-enters the chain at ``t + 1``
through the transition matrix. Only the renewal equation is iterated: the masses entering each
state, pushed forward over its duration distribution. A chain whose transitions all go to later
states (a left-to-right HSMM, skips included) is solved state by state: a state's entering
mass is complete once every earlier state's is, and its ending mass is one convolution with
its duration distribution (K convolutions instead of a loop over the steps, 7x faster for one
chain). Any other chain runs the loop over the steps (one K x K product and one
``(max_duration, K)`` update a step). The occupancy ``P(z_t = i)`` is then a vectorised
convolution of the entering masses with the survival functions ``P(D > j)``. Terminal states
(all-zero transition rows) keep their mass, so each row sums to 1 without renormalisation.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def forward_variable(
    initial: np.ndarray, transmat: np.ndarray, pmf: np.ndarray, n_steps: int
) -> np.ndarray:
    """``(n_steps, K)`` state probabilities from ``initial`` ``(K, Dmax)`` and ``pmf`` ``(K, Dmax)``."""
    return forward_variables(initial[None], transmat[None], pmf[None], n_steps)[0]


def forward_variables(
    initial: np.ndarray, transmat: np.ndarray, pmf: np.ndarray, n_steps: int
) -> np.ndarray:
    """``(B, n_steps, K)``: :func:`forward_variable` of ``B`` chains at once, from ``initial``
    and ``pmf`` ``(B, K, Dmax)`` and ``transmat`` ``(B, K, K)``, in one pass for all of them
    (a planner screens tens of timings of one model). A chain whose durations are shorter is
    padded with zero probabilities: the same chain."""
    b, k, d_max = pmf.shape
    terminal = transmat.sum(axis=2) == 0.0  # (B, K)
    m = min(n_steps, d_max)
    forward_only = not np.any(np.tril(transmat))
    entering = (_entering_by_state if forward_only else _entering_by_step)(
        initial, transmat, pmf, n_steps
    )
    # P(D > j) for j = 0..Dmax-1; terminal visits never end and are added as cumulative sums.
    survival = np.concatenate([np.ones((b, k, 1)), 1.0 - np.cumsum(pmf, axis=2)[:, :, :-1]], axis=2)
    survival = np.maximum(survival, 0.0)
    survival[terminal] = 0.0
    padded = np.concatenate([np.zeros((b, d_max - 1, k)), entering], axis=1)
    occupancy = np.einsum(
        "btkj,bkj->btk", sliding_window_view(padded, d_max, axis=1), survival[:, :, ::-1]
    )
    occupancy += np.cumsum(entering, axis=1) * terminal[:, None, :]
    remaining = np.cumsum(initial[:, :, ::-1], axis=2)[:, :, ::-1]  # P(visit covers step j)
    occupancy[:, :m] += remaining[:, :, :m].transpose(0, 2, 1) * ~terminal[:, None, :]
    occupancy += (initial.sum(axis=2) * terminal)[:, None, :]
    return occupancy


def _entering_by_step(
    initial: np.ndarray, transmat: np.ndarray, pmf: np.ndarray, n_steps: int
) -> np.ndarray:
    """``(B, n_steps, K)``: the mass entering each state at each step (none at step 0), one
    step at a time: any chain."""
    b, k, d_max = pmf.shape
    trans_t = np.ascontiguousarray(transmat.transpose(0, 2, 1))
    # time-major, so that each step's update of the next d_max steps is one contiguous block
    pmf_t = np.ascontiguousarray(pmf.transpose(2, 0, 1))  # (Dmax, B, K)
    m = min(n_steps, d_max)
    ending = np.zeros((n_steps + d_max, b, k))  # ending[t]: mass whose visit ends at step t
    ending[:m] = initial[:, :, :m].transpose(2, 0, 1)
    steps = np.zeros((n_steps, b, k))
    push = np.empty((d_max, b, k))
    for t in range(n_steps - 1):
        e = np.matmul(trans_t, ending[t, :, :, None])[:, :, 0]
        steps[t + 1] = e
        np.multiply(pmf_t, e, out=push)
        ending[t + 1 : t + 1 + d_max] += push
    return np.ascontiguousarray(steps.transpose(1, 0, 2))


def _entering_by_state(
    initial: np.ndarray, transmat: np.ndarray, pmf: np.ndarray, n_steps: int
) -> np.ndarray:
    """:func:`_entering_by_step` of chains whose transitions all go to later states, one
    state at a time: state ``j`` enters from the ending masses of states ``i < j`` one step
    later, and its own ending mass is its initial visit plus its entering mass convolved with
    its duration distribution."""
    b, k, d_max = pmf.shape
    m = min(n_steps, d_max)
    entering = np.zeros((b, n_steps, k))
    ending = np.zeros((b, n_steps, k))
    ending[:, :m] = initial[:, :, :m].transpose(0, 2, 1)
    for j in range(k):
        if j:
            entering[:, 1:, j] = np.einsum("bti,bi->bt", ending[:, :-1, :j], transmat[:, :j, j])
        for chain in range(b):
            ending[chain, :, j] += np.convolve(entering[chain, :, j], pmf[chain, j])[:n_steps]
    return entering
