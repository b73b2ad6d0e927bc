"""A Call evaluates a CasADi Function on numpy arrays exactly as the Function's own call does,
sparse outputs and inputs included, a solver's statistics per call, one buffer per thread."""

import pickle
import threading

import casadi as ca
import numpy as np
import pytest

from mpc_stl.calls import Call


def _function() -> ca.Function:
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2, 2)
    outputs = [ca.vertcat(ca.sin(x[0]) * p[0, 1], x[1] ** 2, ca.SX(1, 1)), ca.mtimes(p, x[:2])]
    return ca.Function("f", [x, p], outputs, ["x", "p"], ["a", "b"])


def test_a_call_gives_the_functions_own_values():
    f, rng = _function(), np.random.default_rng(0)
    assert not f.sparsity_out(0).is_dense()  # a structural zero
    call = Call(f)
    for _ in range(5):
        x, p = rng.normal(size=3), rng.normal(size=(2, 2))
        expected = [np.asarray(value).ravel(order="F") for value in f(x, p)]
        got = call(x, p)
        for mine, theirs in zip(got, expected, strict=True):
            np.testing.assert_array_equal(mine, theirs)
        named = call.named(x=x, p=p)
        np.testing.assert_array_equal(named["b"], expected[1])


def test_sparse_inputs_read_their_non_zeros():
    x = ca.SX.sym("x", ca.Sparsity.lower(3))
    f = ca.Function("g", [x], [ca.sum1(ca.sum2(x)) * 2])
    dense = np.arange(9.0).reshape(3, 3)
    assert Call(f)(dense)[0][0] == pytest.approx(float(f(np.tril(dense))))


def test_scalars_broadcast_and_wrong_sizes_are_refused_as_casadi_does():
    call = Call(_function())
    np.testing.assert_array_equal(call(1.0, 2.0)[1], [4.0, 4.0])
    np.testing.assert_array_equal(call.shaped([1.0, 2.0, 3.0], [[1.0], [2.0]])[1], [[3.0], [6.0]])
    with pytest.raises(RuntimeError, match=r"input x has shape \(2, 1\), expected \(3, 1\)"):
        call([1.0, 2.0], np.eye(2))
    with pytest.raises(RuntimeError, match="takes 2 inputs"):
        call([1.0, 2.0, 3.0])
    with pytest.raises(RuntimeError, match="no input 'y'"):
        call.named(y=1.0)


def _solver() -> ca.Function:
    x = ca.SX.sym("x", 2)
    rosenbrock = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    options = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
    return ca.nlpsol("s", "ipopt", {"x": x, "f": rosenbrock, "g": x[0] + x[1]}, options)


def test_a_solver_call_has_its_defaults_and_its_own_statistics():
    solver, call = _solver(), None
    call = Call(solver)
    plain = solver(x0=[-1.2, 1.0], lbg=-10, ubg=10)
    plain_iterations = solver.stats()["iter_count"]
    result = call.named(x0=np.array([-1.2, 1.0]), lbg=-10.0, ubg=10.0)
    np.testing.assert_allclose(result["x"], np.asarray(plain["x"]).ravel(), atol=1e-12)
    assert call.stats()["iter_count"] == plain_iterations
    call.named(x0=np.array([0.99, 0.98]), lbg=-10.0, ubg=10.0)  # a shorter solve
    assert 0 < call.stats()["iter_count"] < plain_iterations
    assert call.stats()["success"]


def test_each_thread_has_its_own_buffer():
    call, rng = Call(_function()), np.random.default_rng(1)
    inputs = [(rng.normal(size=3), rng.normal(size=(2, 2))) for _ in range(8)]
    expected = [call(x, p)[1] for x, p in inputs]
    results: dict[int, list] = {}

    def work(i: int) -> None:
        results[i] = [call(x, p)[1] for x, p in inputs for _ in range(20)][::20]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for got in results.values():
        for mine, theirs in zip(got, expected, strict=True):
            np.testing.assert_array_equal(mine, theirs)


def test_a_call_pickles_without_its_buffers():
    call = Call(_function())
    call(np.ones(3), np.eye(2))
    again = pickle.loads(pickle.dumps(call))
    np.testing.assert_array_equal(again(np.ones(3), np.eye(2))[1], call(np.ones(3), np.eye(2))[1])


def test_a_solver_call_without_checks_returns_what_the_solver_reports():
    # sqpmethod stops on a NaN with a nonzero return code but, error_on_fail off, CasADi's
    # call returns its last iterate and status; so does an unchecked Call
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (x[0] + 2) ** 2 + x[1] ** 2, "g": ca.log(x[0]) + x[1]}
    options = {"print_time": False, "error_on_fail": False, "print_header": False}
    options |= {"print_iteration": False, "print_status": False, "qpsol": "qrqp"}
    options |= {"qpsol_options": {"print_iter": False, "print_header": False, "print_info": False}}
    solver = ca.nlpsol("s", "sqpmethod", nlp, options)
    plain = np.asarray(solver(x0=[1.0, 1.0], lbg=-10, ubg=10)["x"]).ravel()
    status = solver.stats()["return_status"]
    assert not solver.stats()["success"]
    call = Call(solver, check=False)
    got = call.named(x0=np.array([1.0, 1.0]), lbg=-10.0, ubg=10.0)
    np.testing.assert_array_equal(got["x"], plain)
    assert call.stats()["return_status"] == status
    with pytest.raises(RuntimeError, match="Error in Function::call for 's'"):
        Call(solver).named(x0=np.array([1.0, 1.0]), lbg=-10.0, ubg=10.0)
