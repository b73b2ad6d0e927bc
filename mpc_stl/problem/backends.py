"""NLP solver back-ends: one CasADi ``nlpsol`` per (problem structure, solver), with the tuned
options and a wall-clock deadline that every interruptible solver honours. IPOPT has a second
instance for cold starts (other bound pushes, the same derivative functions).

IPOPT and ``sqpmethod`` call CasADi's ``iteration_callback`` once per iteration; a callback that
returns 1 stops them (status ``User_Requested_Stop``). The callback reads a deadline that each
solve sets, so one built solver serves solves with different time limits; it also stops the
solver when a SIGINT / SIGTERM was requested (:mod:`mpc_stl.interrupts`), re-raised after. ``fatrop`` never
calls it (measured with CasADi 3.6-3.8), so a time limit cannot be honoured there and is
refused up front.

Building an ``nlpsol`` (its symbolic Jacobian and Hessian) takes seconds on long horizons, and
problems of the same structure have the same NLP graph: a study's randomized variants differ
only in parameter values (obstacle predictions, references). :func:`shared_backend` therefore
keeps the last few back-ends of each thread, keyed by the problem's structure key
(:mod:`mpc_stl.problem.structure`), the solver, its options and the compiled library loaded,
so that such problems build their solver once per process.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_stl import interrupts
from mpc_stl.calls import Call
from mpc_stl.errors import ProblemError
from mpc_stl.problem.compiled import notice
from mpc_stl.problem.kept import Kept
from mpc_stl.timing import decayed_max

SOLVERS = ("ipopt", "fatrop", "sqpmethod")
INTERRUPTIBLE = frozenset({"ipopt", "sqpmethod"})  # a deadline stops them between iterations
# ... and whose single iterations are short enough for a real-time planning budget
REALTIME = frozenset({"ipopt"})
_WHY_NOT = {
    "fatrop": "it has no iteration callback",
    "sqpmethod": (
        "it stops only between SQP iterations, and one iteration, a qrqp QP solve, took over "
        "6 min on valet-a"
    ),
}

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
# IPOPT always reads the given start point and multipliers (zero for a cold start). With
# IPOPT's default mu_init a warm re-solve takes a few iterations; a small mu_init would save
# one or two but makes cold starts from poor guesses several times slower (measured).
_IPOPT_WARM = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
}
# A cold start keeps IPOPT's usual distance from the bounds: pushed only 1e-6 inside them, the
# guess's variables at a bound (a standing car's speed) cut the first steps to 1e-8 - 1e-3 of
# their length. A second instance with these pushes, sharing the first one's derivative
# functions (built in about 0.6 s on valet-a), takes the cold solves: 20 - 60 % fewer
# iterations on 23 first plans of the built-ins, to the same or a lower objective; one of the
# 50-variant valet-a study's first plans is worse (docs/realtime.md, the options table).
_IPOPT_COLD = {
    "ipopt.warm_start_bound_push": 1e-2,
    "ipopt.warm_start_slack_bound_push": 1e-2,
    "ipopt.warm_start_mult_bound_push": 1e-2,
}
_DERIVATIVES = {"hess_lag": "nlp_hess_l", "jac_g": "nlp_jac_g", "grad_f": "nlp_grad_f"}
_SQP_OPTIONS = {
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


def check_solver(
    solver: str,
    timed: bool = False,
    *,
    limit: str = "a time limit",
    remedy: str = "give no time_limit",
    realtime: bool = False,
) -> None:
    """A :class:`ProblemError` unless ``solver`` is one of :data:`SOLVERS` and, when ``timed``,
    can be stopped at ``limit`` (the message ends with the caller's ``remedy``); ``realtime``:
    at a receding-horizon planning budget, which needs short iterations (:data:`REALTIME`)."""
    if solver not in SOLVERS:
        raise ProblemError(f"unknown solver {solver!r}; choose one of {SOLVERS}")
    allowed = REALTIME if realtime else INTERRUPTIBLE
    if timed and solver not in allowed:
        raise ProblemError(
            f"solver {solver!r} cannot be stopped at {limit} ({_WHY_NOT[solver]}); "
            f"use {' or '.join(sorted(allowed))}, or {remedy}"
        )


_RECENT = 3  # iterations whose longest duration predicts the next one's


class _Deadline(ca.Callback):
    """CasADi iteration callback that asks the solver to stop before an iteration that would
    end past ``deadline``.

    An iteration is predicted to take as long as the longest of the last :data:`_RECENT`
    (measured between callbacks, the first from the solve's start, which includes the solver's
    set-up), so a stopped solve returns before the deadline, not one iteration after it. The
    time from a solve's start to the end of its first iteration is kept across solves
    (``first_s``, one estimate for cold starts and one for warm starts, which begin next to a
    solution): a solve with less time left than that is not started.
    """

    def __init__(self, n_x: int, n_g: int, n_p: int, clock=time.perf_counter) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": n_x, "lam_x": n_x, "g": n_g, "lam_g": n_g, "lam_p": n_p, "f": 1}
        self._clock = clock
        self.deadline = np.inf
        self.fired = False  # it asked the solver to stop (reset before every solve)
        self._last = self._armed = 0.0
        self._steps: list[float] = []
        self._calls = 0  # callbacks since arm
        self._iterations = np.inf
        self._warm = False  # the solve being timed starts from given multipliers
        self.first_s: dict[bool, float] = {}  # warm? -> start to the end of iteration 1
        self.construct("deadline", {})

    def arm(self, deadline: float, warm: bool = False, iterations: float = np.inf) -> None:
        """Start timing a solve (``warm``: from given multipliers) that must end by
        ``deadline`` (or after ``iterations``)."""
        self.deadline, self.fired, self._iterations = deadline, False, iterations
        self._warm = warm
        self._last = self._armed = self._clock()
        self._steps = []
        self._calls = 0

    def too_short(self, deadline: float, warm: bool = False) -> bool:
        """Less time is left before ``deadline`` than a solve's first iteration took (of a
        warm or a cold start; unmeasured: never)."""
        first = self.first_s.get(warm)
        return first is not None and self._clock() + first > deadline

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sizes.get(ca.nlpsol_out(i), 0), 1)

    @property
    def iterations_done(self) -> int:
        """The iterations the solver finished since :meth:`arm` (its first call comes before
        iteration 1)."""
        return max(self._calls - 1, 0)

    def late(self) -> bool:
        """One more iteration would end past the deadline (counts this iteration and records
        its time)."""
        now = self._clock()
        self._calls += 1
        self._steps = [*self._steps[1 - _RECENT :], now - self._last]
        self._last = now
        if self._calls == 2:  # the callbacks after the set-up and after iteration 1
            self.first_s[self._warm] = decayed_max(self.first_s.get(self._warm), now - self._armed)
        return now + max(self._steps) > self.deadline or self.iterations_done >= self._iterations

    def has_eval_buffer(self) -> bool:
        return True  # called on CasADi's buffers: the iterate is never converted to DMs

    def eval_buffer(self, arg: list, res: list) -> int:
        np.frombuffer(res[0], dtype=float)[0] = float(self.stop())
        return 0

    def stop(self) -> bool:
        """Whether the solver is to stop now: one more iteration would end late, or an
        interrupt is pending (called once per iteration)."""
        self.fired = self.fired or self.late() or interrupts.pending()
        return self.fired


@dataclass
class RawResult:
    """What one solver call returned, before the problem interprets it."""

    z: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    status: str
    success: bool
    iterations: int
    interrupted: bool
    # from the cold instance with cold options (e.g. a looser tolerance): a warm start from it
    # polishes (Backend.solve's ``polish``)
    loose: bool = False


def _at_start(args: dict, status: str, iterations: int, interrupted: bool) -> RawResult:
    """An unsuccessful result at the start point and multipliers of ``args``."""
    return RawResult(
        np.asarray(args["x0"], dtype=float),
        np.asarray(args.get("lam_x0", np.zeros(0)), dtype=float),
        np.asarray(args.get("lam_g0", np.zeros(0)), dtype=float),
        status,
        False,
        iterations,
        interrupted,
    )


def starts_warm(args: dict) -> bool:
    """Whether solver arguments start warm: with multipliers (a previous solution's)."""
    return bool(np.any(args.get("lam_x0", 0.0)) or np.any(args.get("lam_g0", 0.0)))


class Backend:
    """One built solver of one NLP; :meth:`solve` runs it from a start point until a deadline."""

    def __init__(
        self,
        solver: str,
        nlp: dict | None,
        options: dict,
        library: Path | None = None,
        warm_options: Mapping | None = None,
        cold_options: Mapping | None = None,
    ) -> None:
        """``nlp``: the SX graph, evaluated in CasADi's virtual machine; or None with a
        compiled ``library`` of it (IPOPT). ``warm_options`` / ``cold_options``: merged over
        ``options`` on the instance of warm / cold starts (IPOPT only)."""
        check_solver(solver)
        for name, given in (("warm", warm_options), ("cold", cold_options)):
            if given and solver != "ipopt":
                raise ProblemError(
                    f"{name}_solver_options apply to ipopt only (its {name} starts have an "
                    f"instance of their own); {solver!r} has one instance for every start"
                )
        self.solver = solver
        # (no multipliers of the parameters: nothing reads them, and they cost one more
        # gradient evaluation per solve, 1 ms of a valet-b re-plan's 20)
        opts: dict = {"print_time": False, "show_eval_warnings": False, "calc_lam_p": False}
        self._deadline: _Deadline | None = None
        if solver in INTERRUPTIBLE:
            self._deadline = _Deadline(*_sizes(nlp, library))
            opts["iteration_callback"] = self._deadline
        if solver == "ipopt":
            opts |= _IPOPT_OPTIONS | _IPOPT_WARM
        elif solver == "fatrop":
            opts |= {"fatrop.print_level": 0, "fatrop.max_iter": 300}
        else:
            opts |= _SQP_OPTIONS
        opts |= options
        self.library = library  # the compiled functions' library, or None: the virtual machine
        source = nlp if library is None else str(library)

        def build(suffix: str, extra: dict) -> ca.Function:
            try:
                return ca.nlpsol(f"stl_{solver}{suffix}", solver, source, opts | extra)
            except RuntimeError as err:
                raise ProblemError(
                    f"solver {solver!r} cannot be built for this problem: {err}"
                ) from None

        # IPOPT's instances share the first one's derivative functions: warm starts (with the
        # warm options, if any, on an instance of their own), cold starts (_IPOPT_COLD and the
        # cold options) and second starts (a cold start the other way: the options alone)
        base = build("", {})
        shared = {}
        if solver == "ipopt" and library is None:
            shared = {key: base.get_function(name) for key, name in _DERIVATIVES.items()}
        warm = build("_warm", shared | dict(warm_options)) if warm_options else base
        cold = base
        # a cold result of the cold options is polished by the next warm start (RawResult.loose)
        self._cold_loose = bool(cold_options)
        if solver == "ipopt":
            pushes = {k: v for k, v in _IPOPT_COLD.items() if k not in options}
            cold = build("_cold", shared | pushes | dict(cold_options or {}))
        self._rows = None  # the constraint rows at a point, where the solver has them
        if "nlp_g" in base.get_function():
            self._rows = Call(base.get_function("nlp_g"))
        # each instance called on numpy arrays (no DM conversions: 1.3 ms per valet re-plan);
        # a failed solve is read from its statistics, not raised (error_on_fail is off)
        self._second_call = Call(base, check=False)
        self._warm_call = Call(warm, check=False) if warm is not base else self._second_call
        self._cold_call = Call(cold, check=False) if cold is not base else self._second_call

    def rows(self, z: np.ndarray, p: np.ndarray) -> np.ndarray | None:
        """The NLP's constraint rows ``g(z, p)`` (None when the solver does not have them)."""
        return None if self._rows is None else self._rows(z, p)[0]

    @property
    def first_iteration_s(self) -> float:
        """Seconds from a cold solve's start to the end of its first iteration (0: not
        measured)."""
        first = None if self._deadline is None else self._deadline.first_s.get(False)
        return first or 0.0

    def time_first_iteration(self, args: dict) -> None:
        """Measure the time to the end of a solve's first iteration from ``args`` (a solve
        stopped there), so that the first timed solve already knows it; a no-op once measured
        and for solvers outside :data:`REALTIME` (whose one iteration may take minutes)."""
        if self.solver in REALTIME and False not in self._deadline.first_s:
            self._deadline.arm(np.inf, iterations=1)
            with contextlib.suppress(RuntimeError):  # an evaluation error: nothing measured
                self._cold_call.named(**args)
            interrupts.check()

    @property
    def second_start(self) -> bool:
        """Whether a cold start can also be run the other way (IPOPT: pushed 1e-6 inside the
        bounds instead of 1e-2, as warm starts are, without the warm options), which ends in
        other local optima."""
        return self._cold_call is not self._second_call

    def solve(
        self,
        args: dict,
        deadline: float = np.inf,
        second_start: bool = False,
        polish: bool = False,
    ) -> RawResult:
        """Solve from ``args`` (``x0``, ``p``, bounds, multipliers); never raises for a solver
        failure: an evaluation error comes back as an unsuccessful result at the start point.
        ``second_start``: on the instance of the plain options: a cold start the other way
        (:attr:`second_start`), or a warm start to the plain tolerance. ``polish``: a warm
        start from a ``loose`` result, whose multipliers of inactive rows and bounds start at
        zero (:func:`inactive_cleared`; a start refused by the deadline returns them cleared,
        so the warm start after it needs no polish)."""
        check_solver(self.solver, timed=bool(np.isfinite(deadline)))
        if self.solver != "ipopt":
            args = {k: v for k, v in args.items() if k not in ("lam_x0", "lam_g0")}
        warm = starts_warm(args)
        if warm and polish and self._cold_loose:  # also when refused: the start is the result
            rows = self._rows(args["x0"], args["p"])[0]
            args = args | {
                "lam_g0": inactive_cleared(args["lam_g0"], rows, args["lbg"], args["ubg"]),
                "lam_x0": inactive_cleared(args["lam_x0"], args["x0"], args["lbx"], args["ubx"]),
            }
        if self._deadline is not None:
            if self._deadline.too_short(deadline, warm):
                return _at_start(args, "time limit reached before the first iteration", 0, True)
            self._deadline.arm(deadline, warm)
        call = self._warm_call if warm else self._cold_call
        call = self._second_call if second_start else call
        try:
            res = call.named(**args)
        except RuntimeError as err:  # evaluation errors inside the solver
            interrupts.check()
            return _at_start(args, f"solver error: {err}".splitlines()[0], -1, False)
        interrupts.check()
        stats = call.stats()
        status = stats.get("return_status", "unknown")
        if not isinstance(status, str):  # fatrop reports a bare return code
            status = f"{self.solver} return code {status}"
        return RawResult(
            res["x"],
            res["lam_x"],
            res["lam_g"],
            status,
            bool(stats.get("success", False)),
            _iterations(stats, self._deadline),
            self._deadline is not None and self._deadline.fired,
            call is self._cold_call and self._cold_loose,
        )


def inactive_cleared(
    lam: np.ndarray, values: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """``lam`` with zeros where its row or bound is inactive by the interior-point indicator:
    ``values`` lie farther from the nearest bound than the multiplier's size (equalities are
    never inactive). An iterate that stopped at a loose tolerance keeps each slack and
    multiplier about ``mu`` from complementarity; warm starts from it at that tolerance stayed
    there (2 - 5 iterations each on valet-b instead of one), from the cleared multipliers the
    re-plans after the first take one iteration again (docs/realtime.md)."""
    slack = np.minimum(values - lower, upper - values)
    return np.where(slack > np.abs(lam), 0.0, lam)


def _iterations(stats: dict, deadline: _Deadline | None) -> int:
    """The iterations of a solve: counted by the iteration callback where there is one, since
    CasADi's ``iter_count`` keeps the previous solve's count (or garbage) when IPOPT fails
    before iterating (``Unrecoverable_Exception``, ``Invalid_Option``)."""
    if deadline is not None:
        return deadline.iterations_done
    return int(stats.get("iter_count", -1))


def _sizes(nlp: dict | None, library: Path | None) -> tuple[int, int, int]:
    """The numbers of variables, constraints and parameters of ``nlp`` or ``library``."""
    if nlp is not None:
        return nlp["x"].numel(), nlp["g"].numel(), nlp["p"].numel()
    try:
        oracle = ca.external("nlp", str(library))
    except RuntimeError as err:
        raise ProblemError(f"the library {library} does not load: {err}") from None
    return oracle.nnz_in(0), oracle.nnz_out(1), oracle.nnz_in(1)


SHARED_BACKENDS = 2  # back-ends kept per thread (each holds its derivative functions)
_BACKENDS: Kept[Backend] = Kept(SHARED_BACKENDS)


def shared_backend(
    solver: str,
    options: Mapping,
    key: str,
    graph: Callable[[], dict],
    library: Path | None = None,
    warm_options: Mapping | None = None,
    cold_options: Mapping | None = None,
) -> Backend:
    """The back-end for ``solver`` with ``options`` of the NLP whose structure key is ``key``
    (:mod:`mpc_stl.problem.structure`), built once per thread (the least recently used of
    :data:`SHARED_BACKENDS` is dropped). ``graph`` builds the NLP's SX graph when CasADi's
    virtual machine evaluates it; ``library``, a compiled library of that NLP, is loaded
    instead, and when it does not load, the virtual machine runs with a one-line notice.
    ``warm_options`` / ``cold_options``: options of the warm / cold starts' instances
    (:class:`Backend`)."""
    warm, cold = dict(warm_options or {}), dict(cold_options or {})
    settings = [repr(sorted(o.items())) for o in (options, warm, cold)]
    cache_key = (solver, key, *settings, library)
    backend = _BACKENDS.get(cache_key)
    if backend is None:
        try:
            nlp = graph() if library is None else None
            backend = Backend(solver, nlp, dict(options), library, warm, cold)
        except ProblemError as err:  # e.g. a cache shared with a machine of another kind
            if library is None:
                raise
            first = str(err).splitlines()[0]
            notice(f"the compiled NLP {library} does not load ({first}): using the VM")
            backend = Backend(solver, graph(), dict(options), None, warm, cold)
        _BACKENDS.keep(cache_key, backend)
    return backend
