"""The STL trajectory optimisation problem: a CasADi NLP built once, solved many times.

Decision variables are the states ``X`` (N+1 samples), the inputs ``U`` (N samples), the STL
encoding's auxiliary variables and one robustness-margin variable ``s``. The objective is

    - w_rob * s  +  w_ref / (N+1) * sum_k (phi(x_k) - mu_k)' P_k (phi(x_k) - mu_k)
                 +  sum_k x_k' Q x_k + u_k' R u_k  +  sum_k du_k' S du_k

with ``s <= margin`` and ``s <= rho_encoded``: robustness is pushed up until it reaches the margin
(an exact penalty of ``rho >= margin``), after which the HSMM soft reference (means ``mu_k``,
precisions ``P_k``) and the effort terms decide. Everything that changes between planning cycles
is a parameter (known signals such as obstacle predictions, the reference, the previous input)
or a bound (the initial state and any executed prefix are fixed through ``lbx == ubx``), so the
graph is never rebuilt; solvers are cached per (solver, encoding).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.stl import Formula, parse
from mpc_stl.stl.encoding import encode
from mpc_stl.stl.rewrite import split_abs
from mpc_stl.stl.semantics import robustness as exact_robustness
from mpc_stl.validate import (
    MAX_STEPS,
    array,
    callables,
    describe,
    integer,
    is_real,
    number,
    psd,
)

SOLVERS = ("ipopt", "fatrop", "sqpmethod")
ENCODINGS = ("smooth", "bilinear")

_IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-6,
    "ipopt.acceptable_tol": 1e-4,
    "ipopt.acceptable_iter": 5,
    "ipopt.max_iter": 300,
    "ipopt.mu_strategy": "adaptive",
    "ipopt.nlp_scaling_method": "gradient-based",
    # IPOPT relaxes bounds by 1e-8 by default; a simplex weight of -1e-8 times an unbounded
    # epigraph variable would then let the bilinear max exceed the true max. Keep bounds exact.
    "ipopt.bound_relax_factor": 0.0,
}
# One IPOPT instance serves cold and warm starts (building one takes seconds on long
# horizons): it always reads the given multipliers, which are zero for a cold start. With
# IPOPT's default mu_init a warm re-solve takes a few iterations; a small mu_init would save
# one or two but makes cold starts from poor guesses several times slower (measured).
_IPOPT_WARM = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
}


@dataclass(frozen=True)
class Solution:
    """A solved (or best-effort) plan. ``robustness`` is recomputed with the exact semantics."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray
    robustness: float
    encoded_robustness: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    solver: str
    encoding: str
    objective: float
    tracking_cost: float
    z: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)

    @property
    def satisfied(self) -> bool:
        """The plan provably satisfies the spec (exact robustness > 0)."""
        return self.robustness > 0


@dataclass(frozen=True)
class _Layout:
    """Where each block lives in the decision and parameter vectors of one built NLP."""

    n_z: int
    n_aux: int
    p_signals: dict[str, slice]
    p_uprev: slice
    p_means: slice
    p_prec: slice


@dataclass(frozen=True)
class _Built:
    nlp: dict
    layout: _Layout
    lbz: np.ndarray
    ubz: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    aux_guess: ca.Function
    encoded: ca.Function
    tracking: ca.Function
    objective: ca.Function
    description: str


def _unicycle_features(x: ca.SX) -> ca.SX:
    return ca.vertcat(x[0], x[1], ca.cos(x[2]), ca.sin(x[2]))


class Problem:
    """Maximise STL robustness of a dynamics' trajectory, softly tracking a reference.

    Parameters
    ----------
    dynamics: the model (``Unicycle``, ``DoubleIntegrator`` or ``Dynamics.from_casadi``).
    spec: STL text or formula over the dynamics' state / input names and ``signals``.
    x0: initial state (``nx``).
    horizon: number of steps N; states live at t = 0..N dt, so the spec sees N + 1 samples.
    u_bounds, x_bounds: ``(lower, upper)`` arrays (``nu`` / ``nx``), may contain +-inf.
    du_bounds: per-step input change bounds (e.g. acceleration * dt), ``(lower, upper)``.
    Q, R, S: running state, input and input-rate weights (matrices or vectors of diagonals).
    reference: ``(means (N+1, D), precisions (N+1, D, D))`` Mahalanobis soft reference in the
        feature space ``features(x)`` (default: identity when D = nx, (x, y, cos, sin) for a
        unicycle when D = 4, (x, y) when D = 2).
    signals: known time series the spec reads, each N + 1 samples (values may change per solve).
    robustness_weight, margin: the robustness reward and where it saturates (see module doc).
    k: temperature of the smooth max / min encodings.
    solver_options: extra CasADi / solver options, merged over the tuned defaults.
    outputs: extra signals computed from each sample's state and input, ``name -> f(x, u)``
        (CasADi-traceable), e.g. the centres of the discs that cover a car's footprint.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        spec: str | Formula,
        x0: np.ndarray,
        horizon: int,
        *,
        u_bounds: tuple | None = None,
        x_bounds: tuple | None = None,
        du_bounds: tuple | None = None,
        Q: np.ndarray | None = None,
        R: np.ndarray | None = None,
        S: np.ndarray | None = None,
        reference: tuple[np.ndarray, np.ndarray] | None = None,
        features: Callable[[ca.SX], ca.SX] | None = None,
        reference_weight: float = 1.0,
        signals: Mapping[str, np.ndarray] | None = None,
        robustness_weight: float = 100.0,
        margin: float = 0.2,
        k: float = 10.0,
        solver_options: Mapping[str, object] | None = None,
        outputs: Mapping[str, Callable[[ca.SX, ca.SX], ca.SX]] | None = None,
    ) -> None:
        if not isinstance(dynamics, Dynamics):
            raise ProblemError(
                "dynamics must be a Dynamics (Unicycle, DoubleIntegrator or "
                f"Dynamics.from_casadi), got {type(dynamics).__name__}"
            )
        self.dynamics = dynamics
        self.outputs = self._check_outputs(callables(outputs, "outputs"))
        if solver_options is not None and not isinstance(solver_options, Mapping):
            raise ProblemError(
                f"solver_options must be a mapping of option names, got {describe(solver_options)}"
            )
        self.solver_options = dict(solver_options or {})
        if not isinstance(spec, str | Formula):
            raise ProblemError(f"spec must be STL text or a Formula, got {type(spec).__name__}")
        self.formula = parse(spec) if isinstance(spec, str) else spec
        self.N = integer(horizon, "horizon (steps)", minimum=1, maximum=MAX_STEPS)
        self.dt = dynamics.dt
        nx, nu = dynamics.nx, dynamics.nu
        self.x0 = as_vector(x0, nx, "x0")
        self.u_bounds = as_bounds(u_bounds, nu, "u_bounds")
        self.x_bounds = as_bounds(x_bounds, nx, "x_bounds")
        self.du_bounds = None if du_bounds is None else as_bounds(du_bounds, nu, "du_bounds")
        self._check_inside(self.x0, self.x_bounds, "x0", "x_bounds")
        self.Q = _weight(Q, nx, "Q")
        self.R = _weight(R, nu, "R", default=1e-3)
        self.S = _weight(S, nu, "S", default=1e-2)
        self.robustness_weight = number(robustness_weight, "robustness_weight", positive=True)
        if not (is_real(margin) and float(margin) > 0):  # NaN fails too; inf: no cap
            raise ProblemError(
                f"margin must be positive (use np.inf for no cap), got {describe(margin)}"
            )
        self.margin = float(margin)
        self.k = number(k, "k", positive=True)
        self.reference_weight = number(reference_weight, "reference_weight", nonnegative=True)
        if features is not None and not callable(features):
            raise ProblemError(
                f"features must be a function of the state, got {describe(features)}"
            )
        if signals is not None and not isinstance(signals, Mapping):
            raise ProblemError(f"signals must be a mapping name -> array, got {describe(signals)}")
        signals = {
            name: array(value, f"signal {name!r}") for name, value in (signals or {}).items()
        }

        needed = self.formula.signals
        own = set(dynamics.state_names) | set(dynamics.input_names) | set(self.output_names)
        self.signal_names = tuple(sorted(needed - own))
        self.signals = self._check_signals(signals)
        if self.formula.horizon > self.N * self.dt + 1e-9:
            raise ProblemError(
                f"the spec needs {self.formula.horizon:g} s of trajectory but the horizon covers "
                f"only {self.N} steps x {self.dt:g} s = {self.N * self.dt:g} s"
            )
        self.features = features
        self.reference = self._check_reference(reference) if reference is not None else None
        if self.reference is not None:
            psd(self.reference[1], "reference precisions", error=ProblemError)
        self.n_features = 0 if self.reference is None else self.reference[0].shape[1]
        if self.reference is not None and self.features is None:
            self.features = self._default_features(self.n_features)
        self._built: dict[str, _Built] = {}
        self._solvers: dict[tuple[str, str], ca.Function] = {}

    # ------------------------------------------------------------------ trajectory signals
    def _check_outputs(self, outputs: Mapping) -> ca.Function | None:
        dyn = self.dynamics
        self.output_names = tuple(outputs)
        clash = set(outputs) & (set(dyn.state_names) | set(dyn.input_names))
        if clash:
            raise ProblemError(f"outputs {sorted(clash)} clash with state / input names")
        if not outputs:
            return None
        x, u = ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu)
        try:
            values = [ca.SX(f(x, u)) for f in outputs.values()]
        except Exception as err:  # a user function that CasADi cannot trace
            raise ProblemError(f"outputs must be CasADi-traceable f(x, u): {err}") from None
        if any(v.shape != (1, 1) for v in values):
            raise ProblemError("every output must be a scalar expression of (x, u)")
        return ca.Function("outputs", [x, u], [ca.vertcat(*values)])

    def trajectory_signals(self, x, u) -> dict:
        """Signals of a trajectory: states ``(N+1, nx)``, inputs ``(N, nu)`` (the last input is
        repeated), outputs. Works on numpy arrays and, transposed, on CasADi SX matrices."""
        symbolic = isinstance(x, ca.SX)
        xt = x if symbolic else ca.DM(np.asarray(x, dtype=float).T)
        ut = u if symbolic else ca.DM(np.asarray(u, dtype=float).T)
        upad = ca.horzcat(ut, ut[:, -1])
        rows = {name: xt[i, :] for i, name in enumerate(self.dynamics.state_names)}
        rows |= {name: upad[i, :] for i, name in enumerate(self.dynamics.input_names)}
        if self.outputs is not None:
            out = self.outputs.map(xt.shape[1])(xt, upad)
            rows |= {name: out[j, :] for j, name in enumerate(self.output_names)}
        if symbolic:
            return {name: row.T for name, row in rows.items()}
        return {name: np.asarray(row, dtype=float).ravel() for name, row in rows.items()}

    # ------------------------------------------------------------------ validation helpers
    def _check_inside(self, x: np.ndarray, bounds: tuple, name: str, bname: str) -> None:
        lo, hi = bounds
        bad = np.flatnonzero((x < lo - 1e-9) | (x > hi + 1e-9))
        if bad.size:
            i = int(bad[0])
            raise ProblemError(
                f"{name}[{i}] ({self.dynamics.state_names[i]}) = {x[i]:g} lies outside "
                f"{bname} [{lo[i]:g}, {hi[i]:g}]"
            )

    def _check_signals(self, signals: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        missing = [n for n in self.signal_names if n not in signals]
        if missing:
            known = sorted(set(self.dynamics.state_names) | set(self.dynamics.input_names))
            raise ProblemError(
                f"the spec reads unknown signal(s) {missing}; known: states/inputs {known} "
                f"and given signals {sorted(signals)}"
            )
        out = {}
        for name in self.signal_names:
            arr = np.asarray(signals[name], dtype=float)
            if arr.ndim != 1 or arr.shape[0] != self.N + 1:
                raise ProblemError(
                    f"signal {name!r} must be 1-D with N + 1 = {self.N + 1} samples, "
                    f"got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ProblemError(f"signal {name!r} contains NaN or inf")
            out[name] = arr
        return out

    def _check_reference(self, reference: tuple) -> tuple[np.ndarray, np.ndarray]:
        try:
            means, prec = (np.asarray(a, dtype=float) for a in reference)
        except (TypeError, ValueError) as err:
            raise ProblemError(f"reference must be (means, precisions) arrays: {err}") from None
        n = self.N + 1
        if means.ndim != 2 or means.shape[0] != n:
            raise ProblemError(f"reference means must have shape ({n}, D), got {means.shape}")
        d = means.shape[1]
        if prec.shape != (n, d, d):
            raise ProblemError(
                f"reference precisions must have shape ({n}, {d}, {d}), got {prec.shape}"
            )
        if not (np.all(np.isfinite(means)) and np.all(np.isfinite(prec))):
            raise ProblemError("reference contains NaN or inf")
        if self.features is not None:
            out = self.features(ca.SX.sym("x", self.dynamics.nx))
            if out.shape != (d, 1):
                raise ProblemError(f"features(x) has shape {out.shape}, reference has D = {d}")
        return means, prec

    def _default_features(self, d: int) -> Callable[[ca.SX], ca.SX]:
        dyn = self.dynamics
        if d == dyn.nx:
            return lambda x: x
        if dyn.state_names[:3] == ("x", "y", "theta") and d == 4:
            return _unicycle_features
        if dyn.state_names[:2] == ("x", "y") and d == 2:
            return lambda x: x[:2]
        raise ProblemError(
            f"no default feature map from states {dyn.state_names} to a {d}-D reference; "
            "pass features=..."
        )

    # ------------------------------------------------------------------ building
    def _build(self, encoding: str) -> _Built:
        if encoding not in ENCODINGS:
            raise ProblemError(f"unknown encoding {encoding!r}; choose one of {ENCODINGS}")
        if encoding in self._built:
            return self._built[encoding]
        dyn, n = self.dynamics, self.N
        nx, nu = dyn.nx, dyn.nu
        X = ca.SX.sym("X", nx, n + 1)
        U = ca.SX.sym("U", nu, n)
        p_parts, p_slices, offset = [], {}, 0
        sig_syms = {}
        for name in self.signal_names:
            sym = ca.SX.sym(name, n + 1)
            sig_syms[name] = sym
            p_parts.append(sym)
            p_slices[name] = slice(offset, offset + n + 1)
            offset += n + 1
        u_prev = ca.SX.sym("u_prev", nu)
        p_parts.append(u_prev)
        p_uprev = slice(offset, offset + nu)
        offset += nu
        d = self.n_features
        means = ca.SX.sym("mu", d, n + 1)
        prec = ca.SX.sym("P", d * d, n + 1)
        p_parts += [ca.vec(means), ca.vec(prec)]
        p_means = slice(offset, offset + d * (n + 1))
        offset += d * (n + 1)
        p_prec = slice(offset, offset + d * d * (n + 1))

        signals = dict(sig_syms) | self.trajectory_signals(X, U)
        enc = encode(
            split_abs(self.formula),
            signals,
            self.dt,
            min_encoding="epigraph",
            max_encoding=encoding,
            k=self.k,
        )
        s = ca.SX.sym("s")
        z = ca.vertcat(ca.vec(X), ca.vec(U), enc.w, s)
        n_aux = enc.w.shape[0]

        # constraints: dynamics, input rates, STL encoding, s <= rho
        step = dyn.step.map(n)
        g = [ca.vec(X[:, 1:] - step(X[:, :-1], U))]
        lbg = [np.zeros(nx * n)]
        ubg = [np.zeros(nx * n)]
        if self.du_bounds is not None:
            du = ca.horzcat(U[:, 0] - u_prev, U[:, 1:] - U[:, :-1])
            g.append(ca.vec(du))
            lbg.append(np.tile(self.du_bounds[0], n))
            ubg.append(np.tile(self.du_bounds[1], n))
        g.append(enc.g)
        lbg.append(np.asarray(enc.lbg, dtype=float).ravel())
        ubg.append(np.asarray(enc.ubg, dtype=float).ravel())
        g.append(enc.robustness - s)
        lbg.append(np.zeros(1))
        ubg.append(np.full(1, np.inf))

        # objective
        tracking = ca.SX(0)
        if d:
            feats = ca.horzcat(*[self.features(X[:, j]) for j in range(n + 1)])
            err = feats - means
            for j in range(n + 1):
                pj = ca.reshape(prec[:, j], d, d)
                tracking += ca.mtimes([err[:, j].T, pj, err[:, j]])
            tracking = tracking * (self.reference_weight / (n + 1))
        effort = ca.sum2(ca.sum1(X * ca.mtimes(self.Q, X))) + ca.sum2(
            ca.sum1(U * ca.mtimes(self.R, U))
        )
        du_all = ca.horzcat(U[:, 0] - u_prev, U[:, 1:] - U[:, :-1])
        effort += ca.sum2(ca.sum1(du_all * ca.mtimes(self.S, du_all)))
        objective = -self.robustness_weight * s + tracking + effort

        p = ca.vertcat(*p_parts)
        nlp = {"x": z, "p": p, "f": objective, "g": ca.vertcat(*g)}
        lbz = np.concatenate(
            [
                np.tile(self.x_bounds[0], n + 1),
                np.tile(self.u_bounds[0], n),
                np.asarray(enc.lbw, dtype=float).ravel(),
                [-np.inf],
            ]
        )
        ubz = np.concatenate(
            [
                np.tile(self.x_bounds[1], n + 1),
                np.tile(self.u_bounds[1], n),
                np.asarray(enc.ubw, dtype=float).ravel(),
                [self.margin],
            ]
        )
        xu = ca.vertcat(ca.vec(X), ca.vec(U))
        built = _Built(
            nlp=nlp,
            layout=_Layout(z.shape[0], n_aux, p_slices, p_uprev, p_means, p_prec),
            lbz=lbz,
            ubz=ubz,
            lbg=np.concatenate(lbg),
            ubg=np.concatenate(ubg),
            aux_guess=ca.Function("aux_guess", [xu, p], [enc.w_guess]),
            encoded=ca.Function("encoded", [z, p], [enc.robustness]),
            tracking=ca.Function("tracking", [z, p], [tracking]),
            objective=ca.Function("objective", [z, p], [objective]),
            description=enc.describe(),
        )
        self._built[encoding] = built
        return built

    def _solver(self, built: _Built, encoding: str, solver: str) -> ca.Function:
        key = (solver, encoding)
        if key not in self._solvers:
            # NaN at a trial point (an exp overflowing far from the data) is handled by the
            # solver's line search; CasADi would print a warning for each one
            opts: dict = {"print_time": False, "show_eval_warnings": False}
            if solver == "ipopt":
                opts |= _IPOPT_OPTIONS | _IPOPT_WARM
            elif solver == "fatrop":
                opts |= {"fatrop.print_level": 0, "fatrop.max_iter": 300}
            elif solver == "sqpmethod":
                opts |= {
                    "qpsol": "qrqp",
                    "qpsol_options": {
                        "print_iter": False,
                        "print_header": False,
                        "print_info": False,
                        "error_on_fail": False,
                    },
                    "error_on_fail": False,
                    "print_header": False,
                    "print_iteration": False,
                    "print_status": False,
                    "max_iter": 100,
                    "convexify_strategy": "regularize",
                }
            opts |= self.solver_options
            try:
                self._solvers[key] = ca.nlpsol(f"stl_{solver}", solver, built.nlp, opts)
            except RuntimeError as err:
                raise ProblemError(
                    f"solver {solver!r} cannot be built for this problem: {err}"
                ) from None
        return self._solvers[key]

    def prepare(self, solver: str = "ipopt", encoding: str = "smooth") -> None:
        """Build the NLP and its cold and warm-start solvers now (seconds for long horizons),
        so that later solves only solve."""
        if solver not in SOLVERS:
            raise ProblemError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        built = self._build(encoding)
        self._solver(built, encoding, solver)

    # ------------------------------------------------------------------ solving
    def _param_vector(
        self, built: _Built, signals: Mapping[str, np.ndarray], reference, u_prev
    ) -> np.ndarray:
        lay = built.layout
        p = np.zeros(lay.p_prec.stop)
        for name, sl in lay.p_signals.items():
            p[sl] = signals[name]
        p[lay.p_uprev] = u_prev
        if self.n_features:
            means, prec = reference
            p[lay.p_means] = means.ravel()  # row j = sample j -> column-major (d, n+1) vec
            p[lay.p_prec] = np.transpose(prec, (0, 2, 1)).ravel()  # column-major blocks
        return p

    def solve(
        self,
        *,
        solver: str = "ipopt",
        encoding: str = "smooth",
        x0: np.ndarray | None = None,
        signals: Mapping[str, np.ndarray] | None = None,
        reference: tuple[np.ndarray, np.ndarray] | None = None,
        u_prev: np.ndarray | None = None,
        fixed_steps: int = 0,
        fixed_x: np.ndarray | None = None,
        fixed_u: np.ndarray | None = None,
        initial_guess: tuple[np.ndarray, np.ndarray] | None = None,
        warm_start: Solution | None = None,
        restarts: int = 0,
        seed: int = 0,
    ) -> Solution:
        """Solve with the given parameter values (defaults: those given at construction).

        ``fixed_steps = m`` pins states 0..m and inputs 0..m-1 to ``fixed_x`` / ``fixed_u`` (an
        executed history), so the spec is judged on history + plan. ``initial_guess`` is a
        state / input trajectory; ``warm_start`` a previous solution of this problem (primal and
        dual). Never raises for a solver failure: the status says so and the best verified
        point (the solver's iterate or the initial guess, whichever is more robust) is returned.
        ``restarts`` extra cold solves from seeded random input rollouts fight local optima
        (pass left / right of an obstacle): the most robust result wins, ties by objective.
        """
        if solver not in SOLVERS:
            raise ProblemError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
        built = self._build(encoding)
        dyn, n = self.dynamics, self.N
        x0 = self.x0 if x0 is None else as_vector(x0, dyn.nx, "x0")
        self._check_inside(x0, self.x_bounds, "x0", "x_bounds")
        sig = self.signals if signals is None else self._check_signals(signals)
        ref = self.reference if reference is None else self._check_reference(reference)
        if (ref is None) != (self.reference is None):
            raise ProblemError("a reference can only be given when the problem was built with one")
        u_prev = np.zeros(dyn.nu) if u_prev is None else as_vector(u_prev, dyn.nu, "u_prev")
        p = self._param_vector(built, sig, ref, u_prev)

        lbz, ubz = built.lbz.copy(), built.ubz.copy()
        lbg, ubg = built.lbg.copy(), built.ubg.copy()
        nxs = dyn.nx * (n + 1)
        lbz[: dyn.nx] = ubz[: dyn.nx] = x0
        if fixed_steps:
            fx, fu = self._check_fixed(fixed_steps, fixed_x, fixed_u, x0)
            lbz[: dyn.nx * (fixed_steps + 1)] = ubz[: dyn.nx * (fixed_steps + 1)] = fx.ravel()
            sl = slice(nxs, nxs + dyn.nu * fixed_steps)
            lbz[sl] = ubz[sl] = fu.ravel()
            # the history is data: its dynamics and rate rows have no free variable left, and
            # a 1e-15 mismatch of an executed step would make IPOPT declare them infeasible
            past = [slice(0, dyn.nx * fixed_steps)]
            if self.du_bounds is not None:
                past.append(slice(dyn.nx * n, dyn.nx * n + dyn.nu * fixed_steps))
            for rows in past:
                lbg[rows], ubg[rows] = -np.inf, np.inf

        if restarts < 0:
            raise ProblemError(f"restarts must be >= 0, got {restarts}")
        bounds = (lbz, ubz, lbg, ubg)
        best = self._attempt(built, p, sig, x0, bounds, solver, encoding, initial_guess, warm_start)
        rng = np.random.default_rng(seed)
        for _ in range(restarts):
            guess = self._random_guess(rng, x0, fixed_steps, fixed_u)
            other = self._attempt(built, p, sig, x0, bounds, solver, encoding, guess, None)
            total = best.solve_time + other.solve_time
            iters = best.iterations + other.iterations
            if self.rank(other) > self.rank(best):
                best = other
            best = replace(best, solve_time=total, iterations=iters)
        return best

    def rank(self, sol: Solution) -> tuple[float, float]:
        """Sort key of solutions, best largest: exact robustness up to the margin, then the
        lower objective (robustness beyond the margin is not worth tracking cost)."""
        return (min(sol.robustness, self.margin), -sol.objective)

    def _random_guess(self, rng, x0, fixed_steps, fixed_u) -> tuple[np.ndarray, np.ndarray]:
        """A smooth random input sequence inside the bounds, rolled out from ``x0``."""
        dyn, n = self.dynamics, self.N
        lo, hi = self.u_bounds
        lo = np.where(np.isfinite(lo), lo, -1.0)
        hi = np.where(np.isfinite(hi), hi, 1.0)
        knots = rng.uniform(lo, hi, size=(4, dyn.nu))
        grid = np.linspace(0, 1, n)
        u = np.column_stack(
            [np.interp(grid, np.linspace(0, 1, 4), knots[:, j]) for j in range(dyn.nu)]
        )
        if fixed_steps:
            u[:fixed_steps] = fixed_u
        return dyn.simulate(x0, u), u

    def _attempt(self, built, p, sig, x0, bounds, solver, encoding, initial_guess, warm_start):
        lbz, ubz, lbg, ubg = bounds
        z0, lam_x0, lam_g0 = self._initial_point(built, p, x0, initial_guess, warm_start)
        z0 = np.clip(z0, lbz, ubz)
        fn = self._solver(built, encoding, solver)
        args = {"x0": z0, "p": p, "lbx": lbz, "ubx": ubz, "lbg": lbg, "ubg": ubg}
        if solver == "ipopt":
            args |= {"lam_x0": lam_x0, "lam_g0": lam_g0}
        start = time.perf_counter()
        try:
            res = fn(**args)
            stats = fn.stats()
            status = stats.get("return_status", "unknown")
            if not isinstance(status, str):  # fatrop reports a bare return code
                status = f"{solver} return code {status}"
            success = bool(stats.get("success", False))
            iterations = int(stats.get("iter_count", -1))
            z = np.asarray(res["x"], dtype=float).ravel()
            lam_x = np.asarray(res["lam_x"], dtype=float).ravel()
            lam_g = np.asarray(res["lam_g"], dtype=float).ravel()
        except RuntimeError as err:  # evaluation errors inside the solver
            status, success, iterations = f"solver error: {err}".splitlines()[0], False, -1
            z, lam_x, lam_g = z0, lam_x0, lam_g0
        elapsed = time.perf_counter() - start
        info = {"status": status, "success": success, "iterations": iterations}
        info |= {"solve_time": elapsed, "solver": solver, "encoding": built.description}
        best = self._solution(built, p, sig, z, lam_x, lam_g, info)
        if not success or self._dynamics_residual(z) > 1e-6:
            # best verified point: roll the solver's and the initial inputs through the model
            candidates = [
                self._solution(built, p, sig, self._rollout(zc, x0, built, p), lx, lg, info)
                for zc, lx, lg in ((z, lam_x, lam_g), (z0, lam_x0, lam_g0))
            ]
            best = max(candidates, key=lambda c: c.robustness)
            best = replace(best, status=f"{status} (best verified rollout kept)")
        return best

    def _rollout(self, z: np.ndarray, x0: np.ndarray, built: _Built, p: np.ndarray) -> np.ndarray:
        """``z`` with its states replaced by the model's response to its (clipped) inputs."""
        dyn, n = self.dynamics, self.N
        nxs = dyn.nx * (n + 1)
        us = np.clip(
            z[nxs : nxs + dyn.nu * n].reshape(n, dyn.nu), self.u_bounds[0], self.u_bounds[1]
        )
        xs = dyn.simulate(x0, us)
        return self._point(built, p, xs, us)

    def _point(self, built: _Built, p: np.ndarray, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        """The decision vector of a trajectory: auxiliaries at their natural (feasible) values,
        the margin variable at ``min(encoded robustness, margin)``."""
        xu = np.concatenate([xs.ravel(), us.ravel()])
        w = np.asarray(built.aux_guess(xu, p), dtype=float).ravel()
        z = np.concatenate([xu, w, [0.0]])
        z[-1] = min(float(built.encoded(z, p)), self.margin)
        return z

    def _check_fixed(self, m, fixed_x, fixed_u, x0) -> tuple[np.ndarray, np.ndarray]:
        dyn = self.dynamics
        if not (0 < m <= self.N):
            raise ProblemError(f"fixed_steps must be in 1..{self.N}, got {m}")
        fx = np.asarray(fixed_x, dtype=float)
        fu = np.asarray(fixed_u, dtype=float)
        if fx.shape != (m + 1, dyn.nx) or fu.shape != (m, dyn.nu):
            raise ProblemError(
                f"fixed_x must be ({m + 1}, {dyn.nx}) and fixed_u ({m}, {dyn.nu}), "
                f"got {fx.shape} and {fu.shape}"
            )
        if not np.allclose(fx[0], x0):
            raise ProblemError("fixed_x[0] must equal x0")
        return fx, fu

    def _initial_point(self, built, p, x0, initial_guess, warm_start):
        dyn, n = self.dynamics, self.N
        lay = built.layout
        n_g = built.lbg.shape[0]
        if warm_start is not None:
            if warm_start.z.shape != (lay.n_z,) or warm_start.lam_g.shape != (n_g,):
                raise ProblemError("warm_start comes from a problem of a different structure")
            # the previous primal and dual. Epigraph variables keep their previous values where
            # these are still feasible under the new parameters and drop to their natural
            # value (the min of their children) where not: a newly seen obstacle moves its
            # margins by hundreds of metres. min(previous, natural) is feasible at every level.
            natural = self._point(built, p, warm_start.x, warm_start.u)
            z = warm_start.z.copy()
            aux = slice(z.size - 1 - lay.n_aux, z.size - 1)
            epigraph = np.isneginf(built.lbz[aux])
            z[aux] = np.where(epigraph, np.minimum(z[aux], natural[aux]), z[aux])
            z[: aux.start] = natural[: aux.start]
            z[-1] = min(z[-1], natural[-1])
            return z, warm_start.lam_x.copy(), warm_start.lam_g.copy()
        if initial_guess is None:
            u = np.zeros((n, dyn.nu))
            xs = np.tile(x0, (n + 1, 1))
        else:
            xs = np.asarray(initial_guess[0], dtype=float)
            u = np.asarray(initial_guess[1], dtype=float)
            if xs.shape != (n + 1, dyn.nx) or u.shape != (n, dyn.nu):
                raise ProblemError(
                    f"initial_guess must be states ({n + 1}, {dyn.nx}) and inputs "
                    f"({n}, {dyn.nu}), got {xs.shape} and {u.shape}"
                )
        return self._point(built, p, xs, u), np.zeros(lay.n_z), np.zeros(n_g)

    def _dynamics_residual(self, z: np.ndarray) -> float:
        dyn, n = self.dynamics, self.N
        xs = z[: dyn.nx * (n + 1)].reshape(n + 1, dyn.nx)
        us = z[dyn.nx * (n + 1) : dyn.nx * (n + 1) + dyn.nu * n].reshape(n, dyn.nu)
        nxt = np.asarray(dyn.step.map(n)(xs[:-1].T, us.T)).T
        return float(np.max(np.abs(nxt - xs[1:]))) if n else 0.0

    def _solution(self, built, p, sig, z, lam_x, lam_g, info: dict) -> Solution:
        dyn, n = self.dynamics, self.N
        nxs = dyn.nx * (n + 1)
        xs = z[:nxs].reshape(n + 1, dyn.nx)
        us = z[nxs : nxs + dyn.nu * n].reshape(n, dyn.nu)
        values = dict(sig) | self.trajectory_signals(xs, us)
        tracking = float(built.tracking(z, p))
        return Solution(
            x=xs,
            u=us,
            t=np.arange(n + 1) * self.dt,
            robustness=float(exact_robustness(self.formula, values, dt=self.dt)),
            encoded_robustness=float(built.encoded(z, p)),
            objective=float(built.objective(z, p)),
            tracking_cost=tracking,
            z=z,
            lam_x=lam_x,
            lam_g=lam_g,
            **info,
        )


# ---------------------------------------------------------------------- argument helpers
def as_vector(value, n: int, name: str) -> np.ndarray:
    arr = array(value, name, error=ProblemError).ravel()
    if arr.shape != (n,):
        raise ProblemError(f"{name} must have {n} entries, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} contains NaN or inf")
    return arr


def as_bounds(bounds, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    if isinstance(bounds, str | bytes):
        raise ProblemError(f"{name} must be a (lower, upper) pair, got {describe(bounds)}")
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ProblemError(f"{name} must be a (lower, upper) pair") from None
    lo = array(lo, f"{name} lower", error=ProblemError)
    hi = array(hi, f"{name} upper", error=ProblemError)
    lo = np.broadcast_to(lo, (n,)).copy() if lo.ndim == 0 else lo.ravel()
    hi = np.broadcast_to(hi, (n,)).copy() if hi.ndim == 0 else hi.ravel()
    if lo.shape != (n,) or hi.shape != (n,):
        raise ProblemError(f"{name} must be two arrays of {n} entries, got {lo.shape}, {hi.shape}")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ProblemError(f"{name} contains NaN")
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise ProblemError(
            f"{name} must satisfy lower <= upper: entry {i} has lower {lo[i]:g} > upper {hi[i]:g}"
        )
    return lo, hi


def _weight(w, n: int, name: str, default: float = 0.0) -> np.ndarray:
    if w is None:
        return default * np.eye(n)
    arr = array(w, name, error=ProblemError)
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} contains NaN or inf")
    if arr.ndim == 1 and arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ProblemError(f"{name} must be ({n}, {n}) or a diagonal of {n}, got {arr.shape}")
    psd(arr, name, error=ProblemError)
    return arr
