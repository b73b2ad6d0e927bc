"""Discrete-time vehicle models with named states and inputs, as CasADi functions.

One ``Dynamics`` object serves the NLP (symbolic ``step``), the trackers (``linearize``) and the
simulator (``simulate``), so every part of the pipeline uses the same model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mpc_stl.calls import Mapped
from mpc_stl.errors import ProblemError
from mpc_stl.validate import describe, integer, number


@dataclass(frozen=True, eq=False)
class Dynamics:
    """``x[k+1] = step(x[k], u[k])`` sampled every ``dt`` seconds.

    ``A`` and ``B`` are set when the model is linear (``x+ = A x + B u``), which exact
    mixed-integer encodings need.
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    dt: float
    step: ca.Function
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    _jacobian: ca.Function = field(init=False, repr=False, compare=False)
    _maps: Mapped = field(init=False, repr=False, compare=False)  # the step over many samples

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", number(self.dt, "dt", positive=True, unit="s"))
        if not isinstance(self.step, ca.Function):
            raise ProblemError(f"step must be a CasADi Function, got {describe(self.step)}")
        names = (*self.state_names, *self.input_names)
        if not all(isinstance(name, str) and name for name in names):
            raise ProblemError(f"state and input names must be non-empty strings: {names}")
        if len(set(self.state_names) | set(self.input_names)) != self.nx + self.nu:
            raise ProblemError(
                f"state and input names must be unique: {self.state_names} {self.input_names}"
            )
        if self.step.n_in() != 2 or self.step.n_out() != 1:
            raise ProblemError("the step function must map (x, u) to x_next")
        if self.step.size1_in(0) != self.nx or self.step.size1_in(1) != self.nu:
            raise ProblemError(
                f"the step function takes inputs of sizes {self.step.size1_in(0)} and "
                f"{self.step.size1_in(1)}, but {self.nx} states and {self.nu} inputs are named"
            )
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        nxt = self.step(x, u)
        jac = ca.Function("dynamics_jacobian", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u)])
        object.__setattr__(self, "_jacobian", jac)
        object.__setattr__(self, "_maps", Mapped(self.step))

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @classmethod
    def from_casadi(
        cls,
        step: ca.Function,
        state_names: Sequence[str],
        input_names: Sequence[str],
        dt: float,
    ) -> Dynamics:
        """Wrap a user's CasADi function ``(x, u) -> x_next`` with named states and inputs."""
        return cls(tuple(state_names), tuple(input_names), dt, step)

    def next_state(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One numeric step."""
        return np.asarray(self.step(x, u), dtype=float).reshape(self.nx)

    def simulate(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Roll the model out from ``x0`` under inputs ``u`` ``(N, nu)``; returns ``(N+1, nx)``.

        One call of the step function mapped over the ``N`` steps (``mapaccum``, kept per
        ``N``): the same values as ``N`` calls of :meth:`next_state`, without ``N`` trips
        through Python."""
        u = np.asarray(u, dtype=float).reshape(-1, self.nu)
        x0 = np.asarray(x0, dtype=float).reshape(1, self.nx)
        n = u.shape[0]
        if n == 0:
            return x0.copy()
        xs = self._maps("mapaccum", n).shaped(x0.T, u.T)[0].T
        return np.vstack([x0, xs])

    def successors(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f(x_k, u_k)`` for each row of states ``x`` and inputs ``u`` ``(N, nx)``,
        ``(N, nu)`` in one mapped call (kept per ``N``); ``(N, nx)``."""
        x = np.asarray(x, dtype=float).reshape(-1, self.nx)
        u = np.asarray(u, dtype=float).reshape(-1, self.nu)
        if not x.shape[0]:
            return x.copy()
        return self._maps("map", x.shape[0]).shaped(x.T, u.T)[0].T

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``(df/dx, df/du)`` at ``(x, u)``."""
        a, b = self._jacobian(x, u)
        return np.asarray(a, dtype=float), np.asarray(b, dtype=float)


def unicycle_rhs(state: ca.SX, control: ca.SX) -> ca.SX:
    """``d/dt (x, y, theta)`` of a differential-drive vehicle under ``(v, omega)``."""
    theta = state[2]
    v, omega = control[0], control[1]
    return ca.vertcat(v * ca.cos(theta), v * ca.sin(theta), omega)


def rk4(
    rhs: Callable[[ca.SX, ca.SX], ca.SX], nx: int, nu: int, dt: float, substeps: int, name: str
) -> ca.Function:
    """``(x, u) -> x_next``: ``substeps`` classical Runge-Kutta steps of ``rhs`` over ``dt``."""
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    h, s = dt / substeps, x
    for _ in range(substeps):
        k1 = rhs(s, u)
        k2 = rhs(s + h / 2 * k1, u)
        k3 = rhs(s + h / 2 * k2, u)
        k4 = rhs(s + h * k3, u)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, u], [s], ["x", "u"], ["x_next"])


def unicycle(dt: float, substeps: int = 1) -> Dynamics:
    """Differential-drive vehicle: states ``x, y, theta``; inputs ``v, omega``; RK4 integration."""
    dt = number(dt, "dt", positive=True, unit="s")
    substeps = integer(substeps, "substeps", minimum=1, maximum=1000)
    step = rk4(unicycle_rhs, 3, 2, dt, substeps, "unicycle")
    return Dynamics(("x", "y", "theta"), ("v", "omega"), float(dt), step)


def double_integrator(dim: int = 2, dt: float = 0.1) -> Dynamics:
    """Point mass in ``dim`` axes: states positions then velocities; inputs accelerations.

    Exact zero-order-hold discretisation: ``p+ = p + dt v + dt^2/2 a``, ``v+ = v + dt a``.
    """
    axes = ("x", "y", "z")
    dim = integer(dim, "DoubleIntegrator dim", minimum=1, maximum=3)
    dt = number(dt, "dt", positive=True, unit="s")
    eye = np.eye(dim)
    a_mat = np.block([[eye, dt * eye], [np.zeros((dim, dim)), eye]])
    b_mat = np.vstack([0.5 * dt**2 * eye, dt * eye])
    x = ca.SX.sym("x", 2 * dim)
    u = ca.SX.sym("u", dim)
    step = ca.Function("double_integrator", [x, u], [ca.mtimes(a_mat, x) + ca.mtimes(b_mat, u)])
    names = axes[:dim] + tuple(f"v{a}" for a in axes[:dim])
    inputs = tuple(f"a{a}" for a in axes[:dim])
    return Dynamics(names, inputs, float(dt), step, A=a_mat, B=b_mat)


# The names the README, notebooks and earlier code use (they read like the class they return).
Unicycle = unicycle
DoubleIntegrator = double_integrator
