"""The NLP with its per-sample smooth ors / ands of predicates computed by one small CasADi
Function mapped over the samples, and IPOPT's derivatives of it assembled from that
function's own per-sample derivatives.

The flat transcription writes every sample's smooth or of predicates (a scenario's "every
cover disc outside this obstacle's box": 3,618 of them on valet-a, each a Boltzmann max of four
margins) as its own SX expression, so the NLP's derivatives are graphs of millions of
instructions whose C no compiler digests in minutes (docs/realtime.md). Here the encoding
leaves those values as symbols (:class:`mpc_stl.stl.encoding.Outlined`); one *stage function*
computes all of them at one sample from that sample's state, input and known signals (the
vehicle's disc outputs included), called once per sample (never inlined), and the rest of the
NLP reads them. It is the flat NLP, formula by formula (equal at every point).

Its constraint Jacobian and Lagrangian Hessian are written by the chain rule through the
outlined values ``t(z)``: ``J = g_z + g_t T`` and ``H = L_zz + L_zt T + T' L_tz + T' L_tt T +
sum_k H_k``, with ``T = dt/dz`` from one call per sample of the stage function's Jacobian and
``H_k`` the Hessian of the outlined values at sample ``k`` weighted by ``dL/dt``, one call per
sample too. CasADi's own derivatives of the staged graph call the stage function's directional
derivatives once per direction (six calls per sample for the Jacobian, four for the Hessian),
each recomputing the values: the same functions (equal to rounding), compiled 2.1x faster for
the Jacobian and 1.7x for the Hessian on valet-b (docs/realtime.md). (Outlining the
predicates' margins, the dynamics step and the reference features as well made the graph
larger, not smaller: measured, not kept.)
"""

from __future__ import annotations

from collections import defaultdict

import casadi as ca

from mpc_stl.problem.definition import Definition
from mpc_stl.problem.transcription import Expressions, expressions
from mpc_stl.stl.encoding import sample_values


def staged_nlp(
    problem: Definition, encoding: str, k: float
) -> tuple[dict, dict[str, ca.Function], list[ca.Function]]:
    """``{"x", "p", "f", "g"}`` (SX): the NLP of
    :func:`~mpc_stl.problem.transcription.transcribe`, its per-sample values computed by one
    mapped stage function; IPOPT's derivatives of it (``nlpsol`` options ``jac_g`` and
    ``hess_lag``; none without outlined values); and its judges, staged the same way
    (``aux_guess``, ``encoded``, ``costs``, ``objective``: the
    :class:`~mpc_stl.problem.transcription.Built` functions of the same names)."""
    ex = expressions(problem, encoding, k, outline=True)
    stage = _Stage(problem, ex)
    costs = ca.vertcat(*ex.costs.values())
    rest = ca.Function(
        "rest", [ex.z, ex.p, stage.symbols], [ex.f, ex.g, ex.encoded, costs, ex.aux_guess]
    )
    f, g, encoded, costs, _ = rest(ex.z, ex.p, stage.table(ex.z))
    xu = ca.SX.sym("xu", ex.xu.shape[0])
    z_of_xu = ca.vertcat(xu, ca.SX(ex.z.shape[0] - xu.shape[0], 1))  # the rest unread
    aux_guess = rest(z_of_xu, ex.p, stage.table(z_of_xu))[4]
    judges = [
        ca.Function("aux_guess", [xu, ex.p], [aux_guess]),
        ca.Function("encoded", [ex.z, ex.p], [encoded]),
        ca.Function("costs", [ex.z, ex.p], [costs]),
        ca.Function("objective", [ex.z, ex.p], [f]),
    ]
    derivatives = stage.derivatives() if stage.symbols.numel() else {}
    return {"x": ex.z, "p": ex.p, "f": f, "g": g}, derivatives, judges


class _Stage:
    """The outlined values of one NLP: the stage function that computes one sample's, where
    each outlined symbol comes from (``sources``: output and sample of each), and the
    derivatives of the NLP through them."""

    def __init__(self, problem: Definition, ex: Expressions) -> None:
        self.problem, self.ex = problem, ex
        outlined = ex.encoding.outlined
        self.symbols = ca.vertcat(ca.SX(0, 1), *[item.values for item in outlined])
        self.sources = [(q, k) for q, item in enumerate(outlined) for k in item.rows]
        n = problem.N
        self.per_sample = [
            name for name in problem.signal_names if problem.signal_sizes[name] == n + 1
        ]
        dyn = problem.dynamics
        self.x, self.u = ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu)
        self.known = ca.SX.sym("known", len(self.per_sample))
        columns = {name: self.known[i] for i, name in enumerate(self.per_sample)}
        self.xu = ca.vertcat(self.x, self.u)  # a sample's stage arguments: state, input
        columns |= problem.sample_signals(self.x, self.u)
        enc = ex.encoding
        self.values = sample_values(enc.outlined, columns, enc.k, enc.smooth_max)
        # a separate function in the graph (never inlined), so that derivatives call its own
        self.function = ca.Function(
            "stage", [self.x, self.u, self.known], [self.values], {"never_inline": True}
        )

    def _inputs(self, z: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """The stage function's arguments at every sample: states, inputs (the last sample
        reads the last input) and known signals."""
        lay, dyn, n = self.ex.layout, self.problem.dynamics, self.problem.N
        X = ca.reshape(z[lay.states], dyn.nx, n + 1)
        U = ca.reshape(z[lay.inputs], dyn.nu, n)
        p = self.ex.p
        known = ca.horzcat(ca.SX(n + 1, 0), *[p[lay.p_signals[name]] for name in self.per_sample])
        return X, ca.horzcat(U, U[:, -1]), known.T

    def table(self, z: ca.SX) -> ca.SX:
        """The values behind the outlined symbols, in their order, at the decision vector
        ``z``, from one mapped call of the stage function."""
        if not self.symbols.numel():
            return ca.SX(0, 1)
        table = self.function.map(self.problem.N + 1)(*self._inputs(z))
        return self._pick(table)

    def _pick(self, per_sample: ca.SX) -> ca.SX:
        """The outlined symbols' entries of a (values x samples) matrix."""
        return ca.vertcat(*[per_sample[q, k] for q, k in self.sources])

    def _column(self, k: int, j: int) -> int:
        """The decision-vector index of the stage argument ``j`` (state, then input) at
        sample ``k``."""
        lay, nx = self.ex.layout, self.problem.dynamics.nx
        if j < nx:
            return lay.states.start + k * nx + j
        return lay.inputs.start + min(k, self.problem.N - 1) * self.problem.dynamics.nu + j - nx

    def derivatives(self) -> dict[str, ca.Function]:
        """``jac_g`` and ``hess_lag`` of the staged NLP by the chain rule through the
        outlined values (module docstring)."""
        inputs = self._inputs(self.ex.z)
        t_of_z, T = self._values_and_jacobian(inputs)
        return {"jac_g": self._jac_g(t_of_z, T), "hess_lag": self._hess_lag(inputs, t_of_z, T)}

    def _values_and_jacobian(self, inputs: tuple) -> tuple[ca.SX, ca.SX]:
        """The outlined values ``t(z)`` and ``T = dt/dz`` (sparse: row i holds the stage
        Jacobian's row of symbol i at its sample's arguments), from one call per sample of
        the stage function's values and Jacobian together."""
        nxu = self.xu.shape[0]
        jacobian = ca.jacobian(self.values, self.xu)
        stage_jac = ca.Function(
            "stage_jac",
            [self.x, self.u, self.known],
            [self.values, jacobian],
            {"never_inline": True},
        )
        values, jacobians = stage_jac.map(self.problem.N + 1)(*inputs)
        by_output = defaultdict(list)
        for r, c in zip(*jacobian.sparsity().get_triplet(), strict=True):
            by_output[r].append(c)
        entries = {
            (i, self._column(k, j)): jacobians[q, k * nxu + j]
            for i, (q, k) in enumerate(self.sources)
            for j in by_output[q]
        }
        T = _triplet(entries, self.symbols.shape[0], self.ex.z.shape[0])
        return self._pick(values), T

    def _jac_g(self, t_of_z: ca.SX, T: ca.SX) -> ca.Function:
        """``J = g_z + g_t T``."""
        z, p, t, g = self.ex.z, self.ex.p, self.symbols, self.ex.g
        g_rest = ca.Function("g_rest", [z, p, t], [g, ca.jacobian(g, z), ca.jacobian(g, t)])
        g, g_z, g_t = g_rest(z, p, t_of_z)
        jac = g_z + ca.mtimes(g_t, T)
        return ca.Function("nlp_jac_g", [z, p], [g, jac], ["x", "p"], ["g", "jac_g_x"])

    def _hess_lag(self, inputs: tuple, t_of_z: ca.SX, T: ca.SX) -> ca.Function:
        """``H = L_zz + L_zt T + T' L_tz + T' L_tt T + sum_k H_k`` (its upper triangle)."""
        ex, n, z, t = self.ex, self.problem.N, self.ex.z, self.symbols
        nz = z.shape[0]
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ex.g.shape[0])
        h, grad = ca.hessian(lam_f * ex.f + ca.dot(lam_g, ex.g), ca.vertcat(z, t))
        l_rest = ca.Function(
            "l_rest",
            [z, ex.p, lam_f, lam_g, t],
            [h[:nz, :nz], h[:nz, nz:], h[nz:, nz:], grad[nz:]],
        )
        l_zz, l_zt, l_tt, l_t = l_rest(z, ex.p, lam_f, lam_g, t_of_z)
        # H_k: the Hessian at sample k of its outlined values weighted by dL/dt (a symbol
        # read twice: summed), one call per sample
        weight = defaultdict(lambda: ca.SX(0))
        for i, (q, k) in enumerate(self.sources):
            weight[q, k] = weight[q, k] + l_t[i]
        W = _triplet(weight, self.values.shape[0], n + 1)
        nxu = self.xu.shape[0]
        weights = ca.SX.sym("weights", self.values.shape[0])
        hessian = ca.triu(ca.hessian(ca.dot(weights, self.values), self.xu)[0])
        stage_hess = ca.Function(
            "stage_hess",
            [self.x, self.u, self.known, weights],
            [hessian],
            {"never_inline": True},
        )
        blocks = stage_hess.map(n + 1)(*inputs, W)
        # the blocks' upper triangles land in H's (states before inputs in z); summed where
        # the last two samples share the last input
        upper = defaultdict(lambda: ca.SX(0))
        for k in range(n + 1):
            for r, c in zip(*hessian.sparsity().get_triplet(), strict=True):
                a, b = self._column(k, r), self._column(k, c)
                upper[a, b] = upper[a, b] + blocks[r, k * nxu + c]
        zt_T = ca.mtimes(l_zt, T)
        H = l_zz + zt_T + zt_T.T + ca.mtimes(T.T, ca.mtimes(l_tt, T)) + _triplet(upper, nz, nz)
        return ca.Function(
            "nlp_hess_l",
            [z, ex.p, lam_f, lam_g],
            [ca.triu(H)],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )


def _triplet(entries: dict[tuple[int, int], ca.SX], n_rows: int, n_cols: int) -> ca.SX:
    """A sparse SX matrix of ``{(row, column): entry}`` (``SX.triplet`` keeps one entry of a
    repeated position: sum them first)."""
    keys = list(entries)
    rows, cols = [r for r, _ in keys], [c for _, c in keys]
    return ca.SX.triplet(rows, cols, ca.vertcat(ca.SX(0, 1), *entries.values()), n_rows, n_cols)
