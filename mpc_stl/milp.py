"""The exact mixed-integer baseline: big-M MILP encoding of STL, solved by HiGHS.

For LINEAR dynamics (``Dynamics`` with ``A``, ``B``) and predicates affine in the states, inputs
and known signals, the best space robustness over all input sequences is a mixed-integer linear
program (Raman et al. 2014; Belta & Sadraddini 2019). Every node of the negation normal form read
at sample ``i`` gets one continuous robustness variable ``r`` (memoised on node and sample):

- predicate: ``r = margin`` (an equality row, affine in the trajectory);
- min-node (``and``, ``always``, until's inner min, release's outer min) over ``r_1..r_m``:
  ``r <= r_i`` and ``r >= r_i - M_i (1 - b_i)``, ``sum b_i = 1``;
- max-node (``or``, ``eventually``, until's outer max, release's inner max):
  ``r >= r_i`` and ``r <= r_i + M_i (1 - b_i)``, ``sum b_i = 1``;

so ``r`` equals the exact min / max at every feasible point ("two-sided"). All NNF nodes are
monotone in their children and the root is maximised, so only the upper bounds matter at the
optimum: ``encoding="one-sided"`` keeps ``r <= r_i`` for min-nodes (no binaries) and the binary
upper bounds of max-nodes (Kurtz & Lin 2022). Its root is <= the exact robustness everywhere and
equal to it at the optimum, with far fewer binaries.

``M_i`` is the tightest valid constant from interval bounds: the states' bounds are the box
reachable from ``x0`` under ``u_bounds`` (propagated through ``A``, ``B``), intersected with
``x_bounds``; predicate bounds follow by interval arithmetic on their affine form, and node
bounds by min / max. ``M_i = hi(r_i) - lo(r)`` for a min-node, ``hi(r) - lo(r_i)`` for a
max-node; all are finite because ``u_bounds`` must be. ``big_m`` replaces them by one constant
(the textbook choice, for studies of its effect), rejected where it is smaller than needed.

Solver: ``scipy.optimize.milp`` (HiGHS). It takes the sparse matrix directly (no symbolic graph
to build), honours a time limit, and reports node count, dual bound and gap; CasADi's HiGHS
plugin would add an SX graph of a problem that is linear anyway.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Mapping
from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import MpcStlError, ProblemError
from mpc_stl.problem import Solution, as_bounds, as_vector
from mpc_stl.stl import Formula, parse
from mpc_stl.stl.ast import Always, And, Eventually, Or, Predicate, Release, Until
from mpc_stl.stl.indexing import SampleTree
from mpc_stl.stl.rewrite import split_abs
from mpc_stl.stl.semantics import robustness as exact_robustness
from mpc_stl.validate import MAX_STEPS, integer

ENCODINGS = ("two-sided", "one-sided")
MIP_REL_GAP = 1e-6  # HiGHS's default 1e-4 would stop short of the optimum


class _Val(NamedTuple):
    """A node's robustness: variable ``index`` (None for a constant ``lo == hi``) and bounds."""

    index: int | None
    lo: float
    hi: float


class _Rows:
    """Sparse constraint rows ``lb <= sum coef * z[col] <= ub``, collected one at a time."""

    def __init__(self) -> None:
        self.rows: list[int] = []
        self.cols: list[int] = []
        self.vals: list[float] = []
        self.lb: list[float] = []
        self.ub: list[float] = []

    def add(self, terms: list[tuple[int, float]], lb: float, ub: float) -> None:
        row = len(self.lb)
        for col, val in terms:
            self.rows.append(row)
            self.cols.append(col)
            self.vals.append(val)
        self.lb.append(lb)
        self.ub.append(ub)

    def matrix(self, n_cols: int) -> sp.csr_matrix:
        return sp.csr_matrix((self.vals, (self.rows, self.cols)), shape=(len(self.lb), n_cols))


class MILPProblem:
    """Maximise the exact space robustness of a linear system's trajectory (a big-M MILP).

    Parameters
    ----------
    dynamics: a linear model (``A`` and ``B`` set, e.g. ``DoubleIntegrator``).
    spec: STL text or formula; predicates must be affine in states / inputs (``abs(e) < c`` is
        split exactly into two linear predicates, ``abs(e) > c`` into a disjunction).
    x0: initial state; horizon: number of steps N (the spec sees N + 1 samples).
    u_bounds: finite ``(lower, upper)`` input bounds (they bound the reachable states).
    x_bounds: ``(lower, upper)`` state bounds (may contain +-inf); they are constraints and
        tighten big-M.
    signals: known time series the spec reads, N + 1 samples each.
    big_m: one M for every big-M row instead of the bound-derived ones (see module doc).
    time_limit: seconds for HiGHS (None: no limit); the best incumbent is returned on timeout.
    encoding: ``"one-sided"`` (default: binaries only for max-nodes, exact at the optimum) or
        ``"two-sided"`` (every node variable exact at every feasible point; slower).
    input_cost: weight of an L1 input cost subtracted from the robustness to break ties; 0 keeps
        the optimum exactly the best robustness (> 0 may trade up to ``input_cost * sum |u|``).
    """

    def __init__(
        self,
        dynamics: Dynamics,
        spec: str | Formula,
        x0: np.ndarray,
        horizon: int,
        *,
        u_bounds: tuple,
        x_bounds: tuple | None = None,
        signals: Mapping[str, np.ndarray] | None = None,
        big_m: float | None = None,
        time_limit: float | None = None,
        encoding: str = "one-sided",
        input_cost: float = 0.0,
    ) -> None:
        if not isinstance(dynamics, Dynamics):
            raise ProblemError(f"dynamics must be a Dynamics, got {type(dynamics).__name__}")
        if dynamics.A is None or dynamics.B is None:
            raise ProblemError(
                "the MILP baseline needs linear dynamics (a Dynamics with A and B, e.g. "
                "DoubleIntegrator); use mpc_stl.problem.Problem for non-linear models"
            )
        self.formula = parse(spec) if isinstance(spec, str) else spec
        if not isinstance(self.formula, Formula):
            raise ProblemError(f"spec must be STL text or a Formula, got {type(spec).__name__}")
        integer(horizon, "horizon (steps)", minimum=1, maximum=MAX_STEPS)
        if encoding not in ENCODINGS:
            raise ProblemError(f"unknown MILP encoding {encoding!r}; choose one of {ENCODINGS}")
        for name, value in (("big_m", big_m), ("time_limit", time_limit)):
            if value is not None and not (_is_real(value) and math.isfinite(value) and value > 0):
                raise ProblemError(f"{name} must be a finite number > 0 or None, got {value!r}")
        if not (_is_real(input_cost) and math.isfinite(input_cost) and input_cost >= 0):
            raise ProblemError(f"input_cost must be a finite number >= 0, got {input_cost!r}")
        self.dynamics = dynamics
        self.N = int(horizon)
        self.dt = dynamics.dt
        self.x0 = as_vector(x0, dynamics.nx, "x0")
        self.u_bounds = as_bounds(u_bounds, dynamics.nu, "u_bounds")
        if not np.all(np.isfinite(self.u_bounds)):
            raise ProblemError(f"u_bounds must be finite for the MILP, got {self.u_bounds}")
        self.x_bounds = as_bounds(x_bounds, dynamics.nx, "x_bounds")
        outside = np.flatnonzero((self.x0 < self.x_bounds[0]) | (self.x0 > self.x_bounds[1]))
        if outside.size:
            i = int(outside[0])
            raise ProblemError(
                f"x0[{i}] ({dynamics.state_names[i]}) = {self.x0[i]:g} lies outside x_bounds "
                f"[{self.x_bounds[0][i]:g}, {self.x_bounds[1][i]:g}]"
            )
        if self.formula.horizon > self.N * self.dt + 1e-9:
            raise ProblemError(
                f"the spec needs {self.formula.horizon:g} s of trajectory but the horizon covers "
                f"only {self.N} steps x {self.dt:g} s = {self.N * self.dt:g} s"
            )
        self.signals = self._check_signals(signals or {})
        self.big_m = big_m
        self.time_limit = time_limit
        self.encoding = encoding
        self.input_cost = float(input_cost)

    def _check_signals(self, signals: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        own = set(self.dynamics.state_names) | set(self.dynamics.input_names)
        needed = sorted(self.formula.signals - own)
        missing = [name for name in needed if name not in signals]
        if missing:
            raise ProblemError(
                f"the spec reads unknown signal(s) {missing}; known: states/inputs "
                f"{sorted(own)} and given signals {sorted(signals)}"
            )
        out = {}
        for name in needed:
            arr = np.asarray(signals[name], dtype=float)
            if arr.shape != (self.N + 1,) or not np.all(np.isfinite(arr)):
                raise ProblemError(
                    f"signal {name!r} must be 1-D, finite, with N + 1 = {self.N + 1} samples, "
                    f"got shape {arr.shape}"
                )
            out[name] = arr
        return out

    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample state bounds ``(N+1, nx)``: the interval hull of the states reachable from
        ``x0`` under ``u_bounds``, intersected with ``x_bounds`` step by step."""
        a, b = self.dynamics.A, self.dynamics.B
        ulo, uhi = self.u_bounds
        ap, an, bp, bn = np.maximum(a, 0), np.minimum(a, 0), np.maximum(b, 0), np.minimum(b, 0)
        lo = np.empty((self.N + 1, self.dynamics.nx))
        hi = np.empty_like(lo)
        lo[0] = hi[0] = self.x0
        for k in range(self.N):  # finite throughout: x0 and u_bounds are
            nlo = ap @ lo[k] + an @ hi[k] + bp @ ulo + bn @ uhi
            nhi = ap @ hi[k] + an @ lo[k] + bp @ uhi + bn @ ulo
            lo[k + 1] = np.maximum(nlo, self.x_bounds[0])
            hi[k + 1] = np.minimum(nhi, self.x_bounds[1])
        return lo, hi

    def solve(self) -> Solution:
        """Build and solve the MILP; the exact robustness is recomputed on the trajectory."""
        start = time.perf_counter()
        model = _Model(self)
        root = model.value(model.root, 0)
        result = model.solve(root)
        elapsed = time.perf_counter() - start
        return self._solution(model, root, result, elapsed)

    def _solution(self, model: _Model, root: _Val, result, elapsed: float) -> Solution:
        dyn, n = self.dynamics, self.N
        status = _status(result)
        nodes = getattr(result, "mip_node_count", None)
        common = {
            "t": np.arange(n + 1) * self.dt,
            "status": status,
            "success": result.status == 0,
            "iterations": -1 if nodes is None else int(nodes),
            "solve_time": elapsed,
            "solver": "highs",
            "encoding": f"big-M MILP ({self.encoding}; {model.describe()})",
            "tracking_cost": 0.0,
            "z": np.zeros(0),
            "lam_x": np.zeros(0),
            "lam_g": np.zeros(0),
        }
        if result.x is None:  # infeasible, or no incumbent before the time limit
            nan = math.nan
            return Solution(
                x=np.full((n + 1, dyn.nx), nan),
                u=np.full((n, dyn.nu), nan),
                robustness=nan,
                encoded_robustness=nan,
                objective=nan,
                **common,
            )
        z = np.asarray(result.x, dtype=float)
        xs = z[model.x_slice].reshape(n + 1, dyn.nx)
        us = z[model.u_slice].reshape(n, dyn.nu)
        upad = np.vstack([us, us[-1:]])
        values = dict(self.signals)
        values |= {name: xs[:, j] for j, name in enumerate(dyn.state_names)}
        values |= {name: upad[:, j] for j, name in enumerate(dyn.input_names)}
        encoded = root.lo if root.index is None else float(z[root.index])
        return Solution(
            x=xs,
            u=us,
            robustness=float(exact_robustness(self.formula, values, dt=self.dt)),
            encoded_robustness=encoded,
            objective=float(result.fun),
            **common,
        )


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _status(result) -> str:
    """A short status line from scipy's HiGHS result."""
    message = str(result.message).split("(")[0].strip().rstrip(".")
    if result.status == 0:
        return "optimal"
    if result.status == 1:
        what = "time limit reached" if "time" in message.lower() else message.lower()
        if result.x is None:
            return f"{what} (no feasible point found)"
        return f"{what} (incumbent kept, relative gap {result.mip_gap:.3g})"
    return {2: "infeasible", 3: "unbounded"}.get(result.status, f"solver error: {message}")


class _Model(SampleTree):
    """The MILP of one problem: variables ``[X (N+1, nx), U (N, nu), r..., b..., |u|...]``."""

    def __init__(self, prob: MILPProblem) -> None:
        self.root = split_abs(prob.formula)
        super().__init__(self.root, prob.dt)
        self.n = prob.N + 1
        self.prob = prob
        self.two_sided = prob.encoding == "two-sided"
        dyn, n = prob.dynamics, prob.N
        n_x, n_u = dyn.nx * (n + 1), dyn.nu * n
        self.x_slice = slice(0, n_x)
        self.u_slice = slice(n_x, n_x + n_u)
        xlo, xhi = prob.state_box()
        self._traj_lo = np.concatenate([xlo.ravel(), np.tile(prob.u_bounds[0], n)])
        self._traj_hi = np.concatenate([xhi.ravel(), np.tile(prob.u_bounds[1], n)])
        self.lo = self._traj_lo.tolist()
        self.hi = self._traj_hi.tolist()
        self.integer = [0] * (n_x + n_u)
        self.rows = _Rows()
        self.n_binaries = 0
        self._margins: dict[int, tuple[sp.csr_matrix, np.ndarray]] = {}
        self._trajectory = self._symbolic_signals()

    # --- node values

    def _build(self, node: Formula, i: int) -> _Val:
        if isinstance(node, Predicate):
            return self._predicate(node, i)
        if isinstance(node, And | Or):
            kind = "min" if isinstance(node, And) else "max"
            return self.reduce([self.value(c, i) for c in node.operands], kind, node)
        if isinstance(node, Always | Eventually):
            kind = "min" if isinstance(node, Always) else "max"
            window = self._window(node, i)
            return self.reduce([self.value(node.child, j) for j in window], kind, node)
        if isinstance(node, Until | Release):
            return self._until(node, i)
        raise TypeError(f"unexpected node in negation normal form: {node!r}")

    def _until(self, node: Until | Release, i: int) -> _Val:
        """``outer_{j in window} inner(right(j), left(i), ..., left(j-1))`` (until: max of
        mins; release: min of maxes), the inner prefix kept as a chain of binary nodes."""
        outer, inner = ("max", "min") if isinstance(node, Until) else ("min", "max")
        window = self._window(node, i)
        terms, prefix = [], None
        for j in range(i, window.stop):
            if j >= window.start:
                right = self.value(node.right, j)
                terms.append(right if prefix is None else self.reduce([right, prefix], inner, node))
            if j + 1 < window.stop:
                left = self.value(node.left, j)
                prefix = left if prefix is None else self.reduce([prefix, left], inner, node)
        return self.reduce(terms, outer, node)

    def _symbolic_signals(self) -> dict[str, ca.SX]:
        prob, n = self.prob, self.prob.N
        dyn = prob.dynamics
        xs = ca.SX.sym("X", dyn.nx, n + 1)
        us = ca.SX.sym("U", dyn.nu, n)
        self._z = ca.vertcat(ca.vec(xs), ca.vec(us))
        upad = ca.horzcat(us, us[:, -1])
        out = {name: xs[j, :].T for j, name in enumerate(dyn.state_names)}
        out |= {name: upad[j, :].T for j, name in enumerate(dyn.input_names)}
        out |= {name: ca.DM(arr) for name, arr in prob.signals.items()}
        return out

    def _margin(self, node: Predicate) -> tuple[sp.csr_matrix, np.ndarray]:
        """The predicate's margin per sample as ``J z + c`` (ProblemError unless affine)."""
        key = self._key[id(node)]
        if key not in self._margins:
            margin = ca.SX(node.margin(self._trajectory, ca.fabs))
            if not ca.is_linear(margin, self._z):
                raise ProblemError(
                    f"predicate '{node}' is not affine in the states and inputs; the MILP "
                    "baseline needs linear predicates (abs(e) < c and abs(e) > c are split "
                    "exactly, other abs(...), products or quotients of states are not)"
                )
            fn = ca.Function("margin", [self._z], [ca.jacobian(margin, self._z), margin])
            jac, const = fn(np.zeros(self._z.numel()))
            const = np.asarray(const, dtype=float).ravel()
            jac = sp.csr_matrix(jac.sparse())
            if const.size == 1:  # a predicate of constants only
                const = np.full(self.prob.N + 1, const[0])
                jac = sp.csr_matrix((self.prob.N + 1, self._z.numel()))
            self._margins[key] = (jac, const)
        return self._margins[key]

    def _predicate(self, node: Predicate, i: int) -> _Val:
        jac, const = self._margin(node)
        row = jac.getrow(i)
        row.eliminate_zeros()
        if row.nnz == 0:
            return _Val(None, float(const[i]), float(const[i]))
        lo, hi = self._traj_lo[row.indices], self._traj_hi[row.indices]
        coef = row.data
        bound_lo = const[i] + np.sum(np.where(coef > 0, coef * lo, coef * hi))
        bound_hi = const[i] + np.sum(np.where(coef > 0, coef * hi, coef * lo))
        r = self._var(float(bound_lo), float(bound_hi))
        terms = [(r, 1.0), *zip(row.indices.tolist(), (-coef).tolist(), strict=True)]
        self.rows.add(terms, float(const[i]), float(const[i]))  # r - J z = c
        return _Val(r, float(bound_lo), float(bound_hi))

    # --- min / max nodes

    def reduce(self, parts: list[_Val], kind: str, node: Formula) -> _Val:
        """The exact min (``kind="min"``) or max of ``parts`` as a new variable (see module)."""
        if len(parts) == 1:
            return parts[0]
        pick = min if kind == "min" else max
        consts = [p.lo for p in parts if p.index is None]
        syms = [p for p in parts if p.index is not None]
        if consts:
            c = pick(consts)
            syms.append(_Val(None, c, c))
        if len(syms) == 1:
            return syms[0]
        lo, hi = pick(p.lo for p in syms), pick(p.hi for p in syms)
        r = self._var(lo, hi)
        sign = 1.0 if kind == "min" else -1.0  # min: r <= r_i, max: -r <= -r_i
        if kind == "min" or self.two_sided:  # the bound constraints (constants: in lo / hi)
            for p in syms:
                if p.index is not None:
                    self.rows.add([(r, sign), (p.index, -sign)], -math.inf, 0.0)
        if kind == "max" or self.two_sided:  # the selection: r reaches the picked part
            binaries = [self._var(0.0, 1.0, integer=True) for _ in syms]
            self.rows.add([(b, 1.0) for b in binaries], 1.0, 1.0)
            for p, b in zip(syms, binaries, strict=True):
                big = self._big_m(p.hi - lo if kind == "min" else hi - p.lo, node)
                # min: r - r_i - M b >= -M;  max: -(r - r_i) - M b >= -M
                terms = [(r, sign), (b, -big)]
                if p.index is None:
                    self.rows.add(terms, sign * p.lo - big, math.inf)
                else:
                    self.rows.add([*terms, (p.index, -sign)], -big, math.inf)
        return _Val(r, lo, hi)

    def _big_m(self, needed: float, node: Formula) -> float:
        """``needed`` (from the bounds), or the user's ``big_m`` if it is at least as large."""
        big_m = self.prob.big_m
        if big_m is None:
            return max(needed, 0.0)
        if big_m < needed:
            text = str(node)
            text = text if len(text) <= 70 else text[:67] + "..."
            raise ProblemError(
                f"big_m = {big_m:g} is below the M = {needed:g} that the bounds require for "
                f"'{text}'; it would cut off feasible trajectories (use big_m=None)"
            )
        return big_m

    def _var(self, lo: float, hi: float, integer: bool = False) -> int:
        self.lo.append(lo)
        self.hi.append(hi)
        self.integer.append(int(integer))
        self.n_binaries += int(integer)
        return len(self.lo) - 1

    # --- the program

    def _dynamics_rows(self, n_cols: int) -> sp.csr_matrix:
        """``x_{k+1} - A x_k - B u_k = 0`` for k = 0..N-1, as one sparse block."""
        dyn, n = self.prob.dynamics, self.prob.N
        block = sp.hstack(
            [
                sp.kron(sp.eye(n, n + 1, k=1), sp.eye(dyn.nx))
                - sp.kron(sp.eye(n, n + 1), sp.csr_matrix(dyn.A)),
                -sp.kron(sp.eye(n), sp.csr_matrix(dyn.B)),
            ]
        )
        return sp.hstack([block, sp.csr_matrix((block.shape[0], n_cols - block.shape[1]))])

    def solve(self, root: _Val):
        """Maximise the root robustness (minus the L1 input cost) with HiGHS."""
        u_cols = range(self.u_slice.start, self.u_slice.stop)
        cost = self.prob.input_cost
        abs_u = []
        if cost > 0:
            for u in u_cols:  # a >= |u|
                abs_u.append(a := self._var(0.0, math.inf))
                self.rows.add([(a, 1.0), (u, -1.0)], 0.0, math.inf)
                self.rows.add([(a, 1.0), (u, 1.0)], 0.0, math.inf)
        n_cols = len(self.lo)
        c = np.zeros(n_cols)
        if root.index is not None:
            c[root.index] = -1.0
        c[abs_u] = cost
        dyn_rows = self._dynamics_rows(n_cols)
        stl_rows = self.rows.matrix(n_cols)
        matrix = sp.vstack([dyn_rows, stl_rows], format="csr")
        lb = np.concatenate([np.zeros(dyn_rows.shape[0]), self.rows.lb])
        ub = np.concatenate([np.zeros(dyn_rows.shape[0]), self.rows.ub])
        self.n_rows = matrix.shape[0]
        options = {"disp": False, "mip_rel_gap": MIP_REL_GAP}
        if self.prob.time_limit is not None:
            options["time_limit"] = self.prob.time_limit
        try:
            return milp(
                c,
                constraints=LinearConstraint(matrix, lb, ub),
                integrality=np.asarray(self.integer),
                bounds=Bounds(np.asarray(self.lo), np.asarray(self.hi)),
                options=options,
            )
        except (ValueError, MpcStlError) as err:  # scipy's own input checks
            raise ProblemError(f"HiGHS rejected the MILP: {err}") from None

    def describe(self) -> str:
        return f"{len(self.lo)} variables, {self.n_binaries} binary, {self.n_rows} rows"
