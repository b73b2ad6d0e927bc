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

from mpc_stl.backends import Backend, check_solver
from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.global_search import (
    SearchSettings,
    check_strategy,
    cross_entropy,
    knot_inputs,
    rate_limit,
)
from mpc_stl.stl import Formula, parse
from mpc_stl.stl.encoding import encode
from mpc_stl.stl.rewrite import split_abs
from mpc_stl.stl.semantics import BatchRobustness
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
from mpc_stl.vehicles.base import pose_features_casadi

ENCODINGS = ("smooth", "bilinear")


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
    k: float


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
        feature space ``features(x)`` (default: identity when D = nx, the pose features
        (x, y, cos, sin) when D = 4, (x, y) when D = 2).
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
        self._built: dict[tuple[str, float], _Built] = {}
        self._solvers: dict[tuple[str, str, float], Backend] = {}
        self._batch_fns: dict[tuple[str, int, int], ca.Function] = {}
        self._scorer: BatchRobustness | None = None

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
            return pose_features_casadi
        if dyn.state_names[:2] == ("x", "y") and d == 2:
            return lambda x: x[:2]
        raise ProblemError(
            f"no default feature map from states {dyn.state_names} to a {d}-D reference; "
            "pass features=..."
        )

    # ------------------------------------------------------------------ building
    def _build(self, encoding: str, k: float | None = None) -> _Built:
        """The NLP of this problem for ``encoding`` at smooth temperature ``k`` (default: the
        problem's), built once and cached."""
        if encoding not in ENCODINGS:
            raise ProblemError(f"unknown encoding {encoding!r}; choose one of {ENCODINGS}")
        k = self.k if k is None else float(k)
        if (encoding, k) in self._built:
            return self._built[(encoding, k)]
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
            k=k,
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
            k=k,
        )
        self._built[(encoding, k)] = built
        return built

    def _solver(self, built: _Built, encoding: str, solver: str) -> Backend:
        key = (solver, encoding, built.k)
        if key not in self._solvers:
            self._solvers[key] = Backend(solver, built.nlp, self.solver_options)
        return self._solvers[key]

    def prepare(self, solver: str = "ipopt", encoding: str = "smooth") -> None:
        """Build the NLP and its cold and warm-start solvers now (seconds for long horizons),
        so that later solves only solve."""
        check_solver(solver)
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
        strategy: str = "auto",
        time_limit: float | None = None,
        search: SearchSettings | None = None,
        restarts: int = 0,
        seed: int = 0,
    ) -> Solution:
        """Solve with the given parameter values (defaults: those given at construction).

        ``fixed_steps = m`` pins states 0..m and inputs 0..m-1 to ``fixed_x`` / ``fixed_u`` (an
        executed history), so the spec is judged on history + plan. ``initial_guess`` is a
        state / input trajectory; ``warm_start`` a previous solution of this problem (primal and
        dual). ``strategy`` chooses how start points are found (:mod:`mpc_stl.global_search`:
        ``auto`` = a local solve from the given guess or warm start, then cross-entropy sampling
        if it misses the margin; without either, sampling first; ``local``, ``sampling``,
        ``continuation``), tuned by ``search``. ``time_limit`` (seconds) bounds the
        whole solve, search and NLP. ``restarts`` adds cold solves from seeded random input
        rollouts. Never raises for a solver failure: the status says so, and the best verified
        trajectory found (exact robustness, dynamically exact) is returned.
        """
        check_strategy(strategy)
        search = SearchSettings() if search is None else search
        if not isinstance(search, SearchSettings):
            raise ProblemError(f"search must be a SearchSettings, got {type(search).__name__}")
        deadline = _deadline(time_limit)
        check_solver(solver, timed=time_limit is not None)
        integer(restarts, "restarts", minimum=0, maximum=1000)
        integer(seed, "seed", minimum=0)
        start = time.perf_counter()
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
        fx, fu = np.asarray([x0]), np.zeros((0, dyn.nu))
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
        bounds = (lbz, ubz, lbg, ubg)
        run = _Run(built, p, sig, x0, bounds, solver, encoding, deadline, fx, fu, u_prev)

        given = initial_guess is not None or warm_start is not None
        if strategy == "continuation":
            best = self._continuation(run, search, initial_guess, warm_start)
        elif strategy == "local" or (strategy == "auto" and given):
            best = self._attempt(run, initial_guess, warm_start)
            if strategy == "auto" and not self._reached(best) and not run.out_of_time():
                best = self._sampling(run, search, seed, best)
        else:  # sampling first; in auto mode the default start point gets its solve last
            best = self._sampling(run, search, seed, None)
            if strategy == "auto" and not self._reached(best) and not run.out_of_time():
                best = self._better(best, self._attempt(run, None, None))
        rng = np.random.default_rng(seed)
        for _ in range(restarts):
            if run.out_of_time():
                break
            other = self._attempt(run, self._random_guess(rng, run), None)
            best = self._better(best, other)
        return replace(best, solve_time=time.perf_counter() - start, iterations=run.iterations)

    def rank(self, sol: Solution) -> tuple[float, float]:
        """Sort key of solutions, best largest: exact robustness up to the margin, then the
        lower objective (robustness beyond the margin is not worth tracking cost)."""
        return (min(sol.robustness, self.margin), -sol.objective)

    def _reached(self, sol: Solution | None) -> bool:
        """The solution's exact robustness reaches the margin (no search can rank higher on
        robustness)."""
        return sol is not None and sol.robustness >= self.margin - 1e-6 * max(1.0, self.margin)

    def _better(self, best: Solution | None, other: Solution) -> Solution:
        return other if best is None or self.rank(other) > self.rank(best) else best

    # ------------------------------------------------------------------ global strategies
    def _sampling(
        self, run: _Run, search: SearchSettings, seed: int, local: Solution | None
    ) -> Solution:
        """Cross-entropy rounds scored by exact robustness, each best rollout refined by the NLP
        (module doc of :mod:`mpc_stl.global_search`). The first population holds the inputs of
        ``local`` (a solution so far), else zero inputs."""
        m = run.fixed_u.shape[0]
        low, high = self._sample_box()
        start = np.zeros((self.N - m, self.dynamics.nu)) if local is None else local.u[m:]
        seeds = (np.clip(start, low, high),)
        rng = np.random.default_rng(seed)
        best = local
        for _ in range(search.rounds):
            top = cross_entropy(
                lambda u: self._score(run, u),
                low,
                high,
                self.N - m,
                search,
                rng,
                target=self.margin,
                out_of_time=run.out_of_time,
                seeds=seeds,
            )
            seeds = ()
            xs, us = (a[0] for a in self._full_trajectory(run, top.inputs[None]))
            if top.feasible:
                info = {"status": "sampled rollout (ranked above its NLP refinements)"}
                info |= {"success": False, "iterations": 0, "solve_time": 0.0}
                best = self._better(best, self._trajectory_solution(run, xs, us, info))
            if run.out_of_time():
                break
            # polished by the NLP even when the rollout reaches the margin: it minimises the cost
            best = self._better(best, self._attempt(run, (xs, us), None))
            if self._reached(best) or run.out_of_time():
                break
        return best

    def _continuation(
        self, run: _Run, search: SearchSettings, initial_guess, warm_start
    ) -> Solution:
        """NLP solves at rising smooth temperatures, each started from the previous one."""
        stages = [*sorted({k for k in search.continuation if k < self.k}), self.k]
        best, guess, warm = None, initial_guess, warm_start
        for k in stages:
            if best is not None and run.out_of_time():
                break
            stage = replace(run, built=self._build(run.encoding, k), iterations=0)
            sol = self._attempt(stage, guess, warm)
            run.iterations += stage.iterations
            guess, warm = (sol.x, sol.u), None
            if k == self.k or best is None:
                best = self._better(best, self._rescore(run, sol))
        return best

    def _rescore(self, run: _Run, sol: Solution) -> Solution:
        """A stage's solution judged by the problem's own NLP (its objective and encoding)."""
        if sol.encoding == run.built.description:
            return sol
        info = {k: getattr(sol, k) for k in ("status", "success", "iterations", "solve_time")}
        return self._trajectory_solution(run, sol.x, sol.u, info, sol.lam_x, sol.lam_g)

    def _sample_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Where sampled inputs live: the input bounds, +-1 where unbounded."""
        lo, hi = self.u_bounds
        return np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)

    def _full_trajectory(self, run: _Run, u_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States ``(B, N+1, nx)`` and inputs ``(B, N, nu)``: the pinned history followed by the
        model's response to ``u_free`` ``(B, N-m, nu)`` (rate-limited where bounded)."""
        m = run.fixed_u.shape[0]
        b = u_free.shape[0]
        if self.du_bounds is not None:
            last = run.fixed_u[-1] if m else run.u_prev
            u_free = rate_limit(u_free, last, *self.du_bounds)
        u_free = np.clip(u_free, *self.u_bounds)
        nx, nu = self.dynamics.nx, self.dynamics.nu
        steps = self.N - m
        fn = self._batched("rollout", steps, b)
        start = np.tile(run.fixed_x[-1][:, None], (1, b))
        xs_free = np.asarray(fn(start, u_free.reshape(b * steps, nu).T), dtype=float)
        xs_free = xs_free.T.reshape(b, steps, nx)
        xs = np.concatenate([np.broadcast_to(run.fixed_x, (b, m + 1, nx)), xs_free], axis=1)
        us = np.concatenate([np.broadcast_to(run.fixed_u, (b, m, nu)), u_free], axis=1)
        return xs, us

    def _score(self, run: _Run, u_free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact robustness of many input sequences' rollouts (for one that leaves the state
        bounds, at most minus its largest violation) and whether each stays inside them."""
        xs, us = self._full_trajectory(run, u_free)
        values = dict(run.sig) | self._batch_signals(xs, us)
        if self._scorer is None:
            self._scorer = BatchRobustness(self.formula, self.dt)
        rho = self._scorer(values)
        lo, hi = self.x_bounds
        violation = np.maximum(np.maximum(lo - xs, xs - hi), 0.0).max(axis=(1, 2))
        feasible = violation <= 1e-9
        return np.where(feasible, rho, np.minimum(rho, -violation)), feasible

    def _batched(self, what: str, steps: int, b: int) -> ca.Function:
        """The model's rollout over ``steps`` (``mapaccum``) or the outputs of ``steps``
        samples, mapped over ``b`` candidates; built once per size."""
        key = (what, steps, b)
        if key not in self._batch_fns:
            if what == "rollout":
                fn = self.dynamics.step.mapaccum("rollout", steps)
            else:
                fn = self.outputs.map(steps)
            self._batch_fns[key] = fn.map(b)
        return self._batch_fns[key]

    def _batch_signals(self, xs: np.ndarray, us: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`trajectory_signals` of ``B`` trajectories at once, each ``(B, N+1)``."""
        dyn = self.dynamics
        upad = np.concatenate([us, us[:, -1:]], axis=1)
        rows = {name: xs[:, :, i] for i, name in enumerate(dyn.state_names)}
        rows |= {name: upad[:, :, i] for i, name in enumerate(dyn.input_names)}
        if self.outputs is not None:
            b, n1 = xs.shape[:2]
            fn = self._batched("outputs", n1, b)
            out = np.asarray(fn(xs.reshape(-1, dyn.nx).T, upad.reshape(-1, dyn.nu).T))
            rows |= {name: out[j].reshape(b, n1) for j, name in enumerate(self.output_names)}
        return rows

    def _trajectory_solution(
        self, run: _Run, xs: np.ndarray, us: np.ndarray, info: dict, lam_x=None, lam_g=None
    ) -> Solution:
        """A trajectory as a solution of this run's NLP, judged by the exact semantics (its
        auxiliaries at their natural values; zero multipliers unless given)."""
        built = run.built
        z = self._point(built, run.p, xs, us)
        lam_x = np.zeros(built.layout.n_z) if lam_x is None else lam_x
        lam_g = np.zeros(built.lbg.shape[0]) if lam_g is None else lam_g
        info = info | {"solver": run.solver, "encoding": built.description}
        return self._solution(built, run.p, run.sig, z, lam_x, lam_g, info)

    def _random_guess(self, rng, run: _Run) -> tuple[np.ndarray, np.ndarray]:
        """A smooth random input sequence inside the bounds, rolled out from ``x0``."""
        m = run.fixed_u.shape[0]
        low, high = self._sample_box()
        knots = rng.uniform(low, high, size=(1, 4, self.dynamics.nu))
        xs, us = self._full_trajectory(run, knot_inputs(knots, self.N - m))
        return xs[0], us[0]

    def _attempt(self, run: _Run, initial_guess, warm_start) -> Solution:
        built = run.built
        lbz, ubz, lbg, ubg = run.bounds
        z0, lam_x0, lam_g0 = self._initial_point(built, run.p, run.x0, initial_guess, warm_start)
        z0 = np.clip(z0, lbz, ubz)
        args = {"x0": z0, "p": run.p, "lbx": lbz, "ubx": ubz, "lbg": lbg, "ubg": ubg}
        args |= {"lam_x0": lam_x0, "lam_g0": lam_g0}
        start = time.perf_counter()
        raw = self._solver(built, run.encoding, run.solver).solve(args, run.deadline)
        elapsed = time.perf_counter() - start
        run.iterations += max(raw.iterations, 0)
        z, lam_x, lam_g = raw.z, raw.lam_x, raw.lam_g
        if raw.iterations < 0:  # an evaluation error: nothing but the start point is known
            z, lam_x, lam_g = z0, lam_x0, lam_g0
        status = "time limit reached" if raw.interrupted else raw.status
        info = {"status": status, "success": raw.success, "iterations": raw.iterations}
        info |= {"solve_time": elapsed, "solver": run.solver, "encoding": built.description}
        best = self._solution(built, run.p, run.sig, z, lam_x, lam_g, info)
        if not raw.success or self._dynamics_residual(z) > 1e-6:
            # best verified point: roll the solver's and the initial inputs through the model
            candidates = [
                self._solution(
                    built, run.p, run.sig, self._rollout(zc, run.x0, built, run.p), lx, lg, info
                )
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


@dataclass
class _Run:
    """One call of :meth:`Problem.solve`: the built NLP, its parameter values and bounds, the
    pinned history, the deadline, and the NLP iterations spent so far."""

    built: _Built
    p: np.ndarray
    sig: dict[str, np.ndarray]
    x0: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    solver: str
    encoding: str
    deadline: float
    fixed_x: np.ndarray  # (m + 1, nx), the pinned states (x0 alone without a history)
    fixed_u: np.ndarray  # (m, nu)
    u_prev: np.ndarray  # (nu,), the input before the first free step
    iterations: int = 0

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline


def _deadline(time_limit: float | None) -> float:
    """The wall-clock deadline of a solve with ``time_limit`` seconds (None: no limit)."""
    if time_limit is None:
        return np.inf
    return time.perf_counter() + number(time_limit, "time_limit", positive=True, unit="seconds")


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
