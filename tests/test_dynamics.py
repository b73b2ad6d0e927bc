import pickle

import casadi as ca
import numpy as np
import pytest

from mpc_stl import DoubleIntegrator, Dynamics, ProblemError, Unicycle


def test_unicycle_straight_and_turning():
    dyn = Unicycle(0.1)
    assert dyn.state_names == ("x", "y", "theta") and dyn.input_names == ("v", "omega")
    xs = dyn.simulate([0, 0, 0], np.tile([1.0, 0.0], (10, 1)))
    np.testing.assert_allclose(xs[-1], [1.0, 0.0, 0.0], atol=1e-12)
    # a full circle of radius 1 at v = 1, omega = 1 returns to the start (RK4 accuracy)
    n = round(2 * np.pi / 0.01)
    xs = Unicycle(0.01).simulate([0, 0, 0], np.tile([1.0, 1.0], (n, 1)))
    np.testing.assert_allclose(xs[-1, :2], [0, 0], atol=5e-3)


def test_double_integrator_exact_discretisation():
    dyn = DoubleIntegrator(2, dt=0.5)
    xs = dyn.simulate([0, 0, 1, 0], np.tile([2.0, -1.0], (4, 1)))
    t = 2.0
    np.testing.assert_allclose(xs[-1], [1 * t + 0.5 * 2 * t**2, -0.5 * t**2, 1 + 2 * t, -t])
    a, b = dyn.linearize(np.zeros(4), np.zeros(2))
    np.testing.assert_allclose(a, dyn.A)
    np.testing.assert_allclose(b, dyn.B)


def test_custom_dynamics_and_bad_shapes():
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    f = ca.Function("f", [x, u], [x + 0.1 * u])
    dyn = Dynamics.from_casadi(f, ["p"], ["w"], dt=0.1)
    assert dyn.simulate([0], [[1], [1]])[-1, 0] == pytest.approx(0.2)
    with pytest.raises(ProblemError, match="sizes"):
        Dynamics.from_casadi(f, ["p", "q"], ["w"], dt=0.1)
    with pytest.raises(ProblemError, match="dt"):
        Dynamics.from_casadi(f, ["p"], ["w"], dt=0)


@pytest.mark.parametrize(
    "dyn", [Unicycle(0.1), DoubleIntegrator(2, dt=0.2)], ids=["unicycle", "double-integrator"]
)
def test_a_mapped_rollout_is_the_step_by_step_rollout_bit_for_bit(dyn):
    rng = np.random.default_rng(4)
    x0 = rng.normal(size=dyn.nx)
    for n in (0, 1, 37, 37, 120):  # 37 twice: the mapped function is kept per length
        u = rng.normal(size=(n, dyn.nu))
        by_step = [x0]
        for k in range(n):
            by_step.append(dyn.next_state(by_step[-1], u[k]))
        np.testing.assert_array_equal(dyn.simulate(x0, u), np.array(by_step))


@pytest.mark.parametrize(
    "dyn", [Unicycle(0.1), DoubleIntegrator(2, dt=0.2)], ids=["unicycle", "double-integrator"]
)
def test_successors_are_each_rows_step(dyn):
    rng = np.random.default_rng(5)
    for n in (0, 1, 25):
        x, u = rng.normal(size=(n, dyn.nx)), rng.normal(size=(n, dyn.nu))
        expected = np.array([dyn.next_state(x[k], u[k]) for k in range(n)]).reshape(n, dyn.nx)
        np.testing.assert_array_equal(dyn.successors(x, u), expected)


def test_a_rollout_of_no_steps_is_a_copy_and_pickles_leave_the_mapped_rollouts_out():
    dyn = Unicycle(0.1)
    x0 = np.array([1.0, 2.0, 0.5])
    dyn.simulate(x0, np.zeros((0, 2)))[0, 0] = 9.0
    assert x0[0] == 1.0
    dyn.simulate(x0, np.ones((30, 2)))
    again = pickle.loads(pickle.dumps(dyn))
    assert len(dyn._maps) and not len(again._maps)
    np.testing.assert_array_equal(
        again.simulate(x0, np.ones((30, 2))), dyn.simulate(x0, np.ones((30, 2)))
    )
