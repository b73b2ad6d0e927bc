"""What an STL trajectory-optimisation problem is: its validated data, nothing about solving.

A :class:`Definition` holds the dynamics, the formula, the horizon, bounds, weights, the soft
reference, known signals and derived outputs, each checked once with an error that names the
argument. The transcription (:mod:`mpc_stl.problem.transcription`) and the solve loop
(:mod:`mpc_stl.problem.solve`) read it; :class:`mpc_stl.problem.Problem` is its public face.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import casadi as ca
import numpy as np

from mpc_stl.calls import Mapped
from mpc_stl.dynamics import Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.problem.compiled import check_mode
from mpc_stl.problem.limits import ArcLengthLimit
from mpc_stl.stl import Formula, parse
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

BOUND_TOL = 1e-9  # a state this close outside its bounds counts as inside (rounding)


class Definition:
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
    robustness_weight, margin: the robustness reward and where it saturates (see
        :mod:`mpc_stl.problem.costs`).
    k: temperature of the smooth max / min encodings.
    solver_options: extra CasADi / solver options, merged over the tuned defaults.
    warm_solver_options: options for warm-started solves only (given multipliers: a re-plan
        from the previous solution, a solve resumed after a time limit), merged over
        ``solver_options``; IPOPT only, whose warm starts have their own instance (e.g. a
        looser ``ipopt.tol`` for re-plans that start next to their optimum).
    cold_solver_options: options for cold starts only, merged over ``solver_options``; IPOPT
        only. Their results are ``Solution.loose``: a warm start from one starts with the
        multipliers of its inactive rows cleared, and one just short of the margin is
        finished from itself without them (e.g. a looser ``ipopt.tol`` that ends a first plan
        sooner).
    compiled: IPOPT's functions from a compiled library (:mod:`mpc_stl.problem.compiled`):
        ``"auto"`` when the user cache has one for this structure, ``"yes"`` compiling it
        first if not (minutes, once per structure), ``"no"`` never.
    outputs: extra signals computed from each sample's state and input, ``name -> f(x, u)``
        (CasADi-traceable), e.g. the centres of the discs that cover a car's footprint.
    input_limits: ``input name -> signal name``: the input at step ``k < N`` wanted at most
        the known signal's sample ``k`` (a limit that changes per solve, outside the spec),
        or ``input name -> ArcLengthLimit``: at most a smooth function of where the state is
        along a path (:mod:`mpc_stl.problem.limits`; e.g. the occlusion-aware speed of
        :mod:`mpc_stl.occlusion`); held by an exact penalty, a slack per step priced
        ``limit_weight`` per unit of excess (:mod:`mpc_stl.problem.costs`).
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
        warm_solver_options: Mapping[str, object] | None = None,
        cold_solver_options: Mapping[str, object] | None = None,
        outputs: Mapping[str, Callable[[ca.SX, ca.SX], ca.SX]] | None = None,
        input_limits: Mapping[str, str | ArcLengthLimit] | None = None,
        limit_weight: float = 1e3,
        compiled: str = "auto",
    ) -> None:
        if not isinstance(dynamics, Dynamics):
            raise ProblemError(
                "dynamics must be a Dynamics (Unicycle, DoubleIntegrator or "
                f"Dynamics.from_casadi), got {type(dynamics).__name__}"
            )
        self.dynamics = dynamics
        self.outputs = self._check_outputs(callables(outputs, "outputs"))
        self._output_maps = None if self.outputs is None else Mapped(self.outputs)
        self.solver_options = _options(solver_options, "solver_options")
        self.warm_solver_options = _options(warm_solver_options, "warm_solver_options")
        self.cold_solver_options = _options(cold_solver_options, "cold_solver_options")
        check_mode(compiled)
        self.compiled = compiled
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
        self.check_inside(self.x0, "x0")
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
        self.input_limits = self._check_input_limits(input_limits)
        self.limit_weight = number(limit_weight, "limit_weight", nonnegative=True)
        # known signals and their lengths: N + 1 samples, or what an ArcLengthLimit reads
        self.signal_sizes = dict.fromkeys(self.formula.signals, self.N + 1)
        for limit in self.input_limits.values():
            if isinstance(limit, ArcLengthLimit):
                self.signal_sizes |= limit.parameter_sizes(self.N + 1)
            else:
                self.signal_sizes[limit] = self.N + 1
        own = set(dynamics.state_names) | set(dynamics.input_names) | set(self.output_names)
        self.signal_names = tuple(sorted(set(self.signal_sizes) - own))
        self.signals = self.check_signals(signals)
        if self.formula.horizon > self.N * self.dt + 1e-9:
            raise ProblemError(
                f"the spec needs {self.formula.horizon:g} s of trajectory but the horizon covers "
                f"only {self.N} steps x {self.dt:g} s = {self.N * self.dt:g} s"
            )
        self.features = features
        self.reference = self.check_reference(reference) if reference is not None else None
        if self.reference is not None:
            psd(self.reference[1], "reference precisions", error=ProblemError)
        self.n_features = 0 if self.reference is None else self.reference[0].shape[1]
        if self.reference is not None and self.features is None:
            self.features = self._default_features(self.n_features)

    def _check_input_limits(
        self, limits: Mapping[str, str | ArcLengthLimit] | None
    ) -> dict[int, str | ArcLengthLimit]:
        """``input index -> signal name or ArcLengthLimit`` of ``input_limits``."""
        if limits is None:
            return {}
        if not isinstance(limits, Mapping):
            raise ProblemError(
                "input_limits must map input names to signal names or ArcLengthLimits, "
                f"got {describe(limits)}"
            )
        names, states = self.dynamics.input_names, self.dynamics.state_names
        own = set(names) | set(states) | set(self.output_names)
        out = {}
        for inp, limit in limits.items():
            if inp not in names:
                raise ProblemError(f"input_limits: {inp!r} is not an input; inputs: {names}")
            if isinstance(limit, ArcLengthLimit):
                bad = [p for p in limit.position if p not in states]
                if bad or len(limit.position) != 2:
                    raise ProblemError(
                        f"input_limits[{inp!r}]: position {limit.position!r} must name two "
                        f"states; states: {states}"
                    )
                clash = set(limit.parameter_sizes(self.N + 1)) & own
                if clash:
                    raise ProblemError(
                        f"input_limits[{inp!r}]: parameters {sorted(clash)} clash with "
                        "state / input / output names"
                    )
            elif not isinstance(limit, str) or limit in own:
                raise ProblemError(
                    f"input_limits[{inp!r}] must name a known signal or be an ArcLengthLimit, "
                    f"got {describe(limit)}"
                )
            out[names.index(inp)] = limit
        return out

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

    def sample_signals(self, xt, ut) -> dict:
        """Signals at samples given as columns, one state and one input each (CasADi
        ``(nx, n)`` and ``(nu, n)``): states, inputs and outputs, a row ``(1, n)`` each."""
        rows = {name: xt[i, :] for i, name in enumerate(self.dynamics.state_names)}
        rows |= {name: ut[i, :] for i, name in enumerate(self.dynamics.input_names)}
        if self.outputs is not None:
            out = self.outputs.map(xt.shape[1])(xt, ut)
            rows |= {name: out[j, :] for j, name in enumerate(self.output_names)}
        return rows

    def trajectory_signals(self, x, u) -> dict:
        """Signals of a trajectory: states ``(N+1, nx)``, inputs ``(N, nu)`` (the last input is
        repeated), outputs. Works on numpy arrays and, transposed, on CasADi SX matrices."""
        if isinstance(x, ca.SX):
            rows = self.sample_signals(x, ca.horzcat(u, u[:, -1]))
            return {name: row.T for name, row in rows.items()}
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.ndim != 2 or u.ndim != 2 or len(u) != len(x) - 1 or not len(u):
            raise ProblemError(
                f"a trajectory is n + 1 states and n >= 1 inputs, got {x.shape} and {u.shape}"
            )
        u = np.vstack([u, u[-1:]])
        dyn = self.dynamics
        values = {name: x[:, i].copy() for i, name in enumerate(dyn.state_names)}
        values |= {name: u[:, i].copy() for i, name in enumerate(dyn.input_names)}
        if self._output_maps is not None:  # the NLP's mapped outputs, on numpy arrays
            out = self._output_maps("map", x.shape[0]).shaped(x.T, u.T)[0]
            values |= {
                name: np.ascontiguousarray(out[j]) for j, name in enumerate(self.output_names)
            }
        return values

    # ------------------------------------------------------------------ per-solve arguments
    def check_inside(self, x: np.ndarray, name: str) -> None:
        """A :class:`ProblemError` naming the state when ``x`` leaves the state bounds."""
        lo, hi = self.x_bounds
        bad = np.flatnonzero((x < lo - BOUND_TOL) | (x > hi + BOUND_TOL))
        if bad.size:
            i = int(bad[0])
            raise ProblemError(
                f"{name}[{i}] ({self.dynamics.state_names[i]}) = {x[i]:g} lies outside "
                f"x_bounds [{lo[i]:g}, {hi[i]:g}]"
            )

    def penalised(self, rho: np.ndarray | float, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The robustness ``rho`` of trajectories ``xs`` ``(..., N+1, nx)`` as plans are ranked:
        one that leaves the state bounds scores at most minus its largest violation (the spec
        alone cannot say the plan is unusable); and whether each stays inside them."""
        lo, hi = self.x_bounds
        violation = np.maximum(np.maximum(lo - xs, xs - hi), 0.0).max(axis=(-2, -1))
        inside = violation <= BOUND_TOL
        return np.where(inside, rho, np.minimum(rho, -violation)), inside

    def check_signals(self, signals: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The known signals the spec reads, each N + 1 finite samples."""
        missing = [n for n in self.signal_names if n not in signals]
        if missing:
            known = sorted(set(self.dynamics.state_names) | set(self.dynamics.input_names))
            reader = "spec" if set(missing) & self.formula.signals else "input_limits"
            raise ProblemError(
                f"the {reader} reads unknown signal(s) {missing}; known: states/inputs {known} "
                f"and given signals {sorted(signals)}"
            )
        out = {}
        for name in self.signal_names:
            arr = np.asarray(signals[name], dtype=float)
            size = self.signal_sizes[name]
            if arr.ndim != 1 or arr.shape[0] != size:
                what = f"N + 1 = {size} samples" if size == self.N + 1 else f"{size} entries"
                raise ProblemError(
                    f"signal {name!r} must be 1-D with {what}, got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise ProblemError(f"signal {name!r} contains NaN or inf")
            out[name] = arr
        return out

    def check_reference(self, reference: tuple) -> tuple[np.ndarray, np.ndarray]:
        """``(means (N+1, D), precisions (N+1, D, D))``, finite, matching ``features``."""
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

    def check_fixed(self, m: int, fixed_x, fixed_u, x0) -> tuple[np.ndarray, np.ndarray]:
        """A pinned history: states ``(m + 1, nx)`` from ``x0`` and inputs ``(m, nu)``."""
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

    def sample_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Where sampled inputs live: the input bounds, +-1 where unbounded."""
        lo, hi = self.u_bounds
        return np.where(np.isfinite(lo), lo, -1.0), np.where(np.isfinite(hi), hi, 1.0)


# ---------------------------------------------------------------------- argument helpers
def as_vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as a finite vector of ``n`` entries."""
    arr = array(value, name, error=ProblemError).ravel()
    if arr.shape != (n,):
        raise ProblemError(f"{name} must have {n} entries, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name} contains NaN or inf")
    return arr


def as_bounds(bounds, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of ``n`` entries each (scalars broadcast, None: unbounded)."""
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


def _options(options: Mapping[str, object] | None, name: str) -> dict:
    """A copy of the solver options ``options`` (None: none)."""
    if options is not None and not isinstance(options, Mapping):
        raise ProblemError(f"{name} must be a mapping of option names, got {describe(options)}")
    return dict(options or {})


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
