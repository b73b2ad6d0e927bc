"""State skips: remove states from a semi-Markov chain and route their transitions around them."""

from __future__ import annotations

import numpy as np

from hsmm.errors import HSMMError


def bypass(
    transmat: np.ndarray, startprob: np.ndarray, skipped: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Transition and start probabilities with the ``skipped`` states jumped over.

    A path ``i -> s1 -> ... -> j`` through skipped states becomes ``i -> j`` with its total
    probability (``T_NN + T_NS (I - T_SS)^-1 T_SN``). Returns into the same state are dropped (no
    self-transitions in a semi-Markov chain) and rows are renormalised; a row whose every exit led
    to skipped dead ends becomes a terminal (all-zero) row. Skipped states get zero rows/columns.
    """
    keep = ~skipped
    if not keep.any():
        raise HSMMError("skip: cannot skip every state")
    t_ss = transmat[np.ix_(skipped, skipped)]
    try:
        through = np.linalg.solve(np.eye(t_ss.shape[0]) - t_ss, transmat[np.ix_(skipped, keep)])
    except np.linalg.LinAlgError as err:
        raise HSMMError("skip: the skipped states form a closed loop that cannot be left") from err
    t_nn = transmat[np.ix_(keep, keep)] + transmat[np.ix_(keep, skipped)] @ through
    np.fill_diagonal(t_nn, 0.0)
    start_n = startprob[keep] + startprob[skipped] @ through
    if not start_n.sum() > 0:
        raise HSMMError("skip: no start state is left (every start leads into skipped states only)")
    rows = t_nn.sum(axis=1, keepdims=True)
    new_trans = np.zeros_like(transmat)
    new_trans[np.ix_(keep, keep)] = np.divide(
        t_nn, rows, out=np.zeros_like(t_nn), where=rows > 1e-12
    )
    new_start = np.zeros_like(startprob)
    new_start[keep] = start_n / start_n.sum()
    return new_trans, new_start
