"""The NLP with its per-sample smooth ors / ands of predicates computed by one small CasADi
Function mapped over the samples.

The flat transcription writes every sample's smooth or of predicates (a scenario's "every
cover disc outside this obstacle's box": 3,618 of them on valet-a, each a Boltzmann max of four
margins) as its own SX expression, so the NLP's derivatives are graphs of millions of
instructions whose C no compiler digests in minutes (docs/realtime.md). Here the encoding
leaves those values as symbols (:class:`mpc_stl.stl.encoding.Outlined`); one *stage function*
computes all of them at one sample from that sample's state, input and known signals (the
vehicle's disc outputs included), called once per sample (never inlined), and the rest of the
NLP reads them. It is the flat NLP, formula by formula (equal at every point), and its
derivatives call the stage function's: the Hessian shrinks from 1.46 M to 0.11 M
instructions on valet-a, small enough for :mod:`mpc_stl.problem.compiled` to compile.
(Outlining the predicates' margins, the dynamics step and the reference features as well
made the graph larger, not smaller: measured, not kept.)
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_stl.problem.definition import Definition
from mpc_stl.problem.transcription import Expressions, expressions
from mpc_stl.stl.encoding import sample_values


def staged_nlp(problem: Definition, encoding: str, k: float) -> tuple[dict, list[ca.Function]]:
    """``{"x", "p", "f", "g"}`` (SX): the NLP of
    :func:`~mpc_stl.problem.transcription.transcribe`, its per-sample values computed by one
    mapped stage function; and its judges, staged the same way (``aux_guess``, ``encoded``,
    ``costs``, ``objective``: the :class:`~mpc_stl.problem.transcription.Built` functions of
    the same names)."""
    ex = expressions(problem, encoding, k, outline=True)
    outlined = ex.encoding.outlined
    symbols = ca.vertcat(ca.SX(0, 1), *[item.values for item in outlined])
    costs = ca.vertcat(*ex.costs.values())
    rest = ca.Function("rest", [ex.z, ex.p, symbols], [ex.f, ex.g, ex.encoded, costs, ex.aux_guess])
    f, g, encoded, costs, _ = rest(ex.z, ex.p, _stage_table(problem, ex, ex.z))
    xu = ca.SX.sym("xu", ex.xu.shape[0])
    z_of_xu = ca.vertcat(xu, ca.SX(ex.z.shape[0] - xu.shape[0], 1))  # the rest unread
    aux_guess = rest(z_of_xu, ex.p, _stage_table(problem, ex, z_of_xu))[4]
    judges = [
        ca.Function("aux_guess", [xu, ex.p], [aux_guess]),
        ca.Function("encoded", [ex.z, ex.p], [encoded]),
        ca.Function("costs", [ex.z, ex.p], [costs]),
        ca.Function("objective", [ex.z, ex.p], [f]),
    ]
    return {"x": ex.z, "p": ex.p, "f": f, "g": g}, judges


def _stage_table(problem: Definition, ex: Expressions, z: ca.SX) -> ca.SX:
    """The values behind the outlined symbols of :func:`staged_nlp`, in its order, at the
    decision vector ``z``, from one mapped call of the stage function."""
    lay, dyn, n = ex.layout, problem.dynamics, problem.N
    outlined = ex.encoding.outlined
    if not outlined:
        return ca.SX(0, 1)
    per_sample = [name for name in problem.signal_names if problem.signal_sizes[name] == n + 1]
    stage = stage_function(problem, ex, per_sample)
    X = ca.reshape(z[lay.states], dyn.nx, n + 1)
    U = ca.reshape(z[lay.inputs], dyn.nu, n)
    known = ca.horzcat(ca.SX(n + 1, 0), *[ex.p[lay.p_signals[name]] for name in per_sample]).T
    table = ca.vec(stage.map(n + 1)(X, ca.horzcat(U, U[:, -1]), known))
    where = [np.asarray(item.rows) * len(outlined) + q for q, item in enumerate(outlined)]
    return table[np.concatenate(where).astype(int).tolist()]


def stage_function(problem: Definition, ex: Expressions, per_sample: list[str]) -> ca.Function:
    """``stage(x, u, known) -> outlined values`` at one sample
    (``known``: that sample of each signal in ``per_sample``); a separate function in the
    graph (never inlined), so that derivatives call its derivatives."""
    x = ca.SX.sym("x", problem.dynamics.nx)
    u = ca.SX.sym("u", problem.dynamics.nu)
    known = ca.SX.sym("known", len(per_sample))
    columns = {name: known[i] for i, name in enumerate(per_sample)}
    columns |= problem.sample_signals(x, u)
    enc = ex.encoding
    values = sample_values(enc.outlined, columns, enc.k, enc.smooth_max)
    return ca.Function("stage", [x, u, known], [values], {"never_inline": True})
