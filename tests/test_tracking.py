import casadi as ca
import numpy as np
import pytest

from hsmm import HSMM, pose_to_features
from hsmm.plot import plot_model
from mpc_stl import DoubleIntegrator, ProblemError, Unicycle, tracking
from mpc_stl.tracking import DeadlinePassed, track
from mpc_stl.vehicles.base import pose_features_casadi


def _batch_lqr_cost(dyn, x0, means, prec, r, select):
    """The same quadratic tracking problem solved as one least-squares system."""
    n, nx, nu = len(means) - 1, dyn.nx, dyn.nu
    c = np.eye(nx)[select]
    sx = np.zeros(((n + 1) * nx, nx))
    su = np.zeros(((n + 1) * nx, n * nu))
    pw = np.eye(nx)
    for k in range(n + 1):
        sx[k * nx : (k + 1) * nx] = pw
        for j in range(k):
            su[k * nx : (k + 1) * nx, j * nu : (j + 1) * nu] = (
                np.linalg.matrix_power(dyn.A, k - 1 - j) @ dyn.B
            )
        pw = dyn.A @ pw
    big_c = np.kron(np.eye(n + 1), c)
    big_p = np.zeros(((n + 1) * len(select),) * 2)
    for k in range(n + 1):
        big_p[k * len(select) : (k + 1) * len(select), k * len(select) : (k + 1) * len(select)] = (
            prec[k]
        )
    g = big_c @ su
    h = g.T @ big_p @ g + np.kron(np.eye(n), r)
    resid0 = big_c @ sx @ x0 - means.ravel()
    u = np.linalg.solve(h, -g.T @ big_p @ resid0)
    e = resid0 + g @ u
    return float(e @ big_p @ e + u @ np.kron(np.eye(n), r) @ u)


def test_linear_model_is_exact_lqr():
    dyn = DoubleIntegrator(2, dt=0.1)
    n = 30
    s = np.linspace(0, 3, n + 1)
    means = np.column_stack([s, np.sin(s)])
    rng = np.random.default_rng(0)
    prec = np.einsum("tij,tkj->tik", m := rng.normal(size=(n + 1, 2, 2)), m) + 0.1 * np.eye(2)
    x0 = np.array([0.2, -0.1, 0.0, 0.5])
    res = track(dyn, x0, means, prec, features=("x", "y"), R=[0.01, 0.02])
    assert res.converged and res.iterations <= 2
    assert res.cost == pytest.approx(
        _batch_lqr_cost(dyn, x0, means, prec, np.diag([0.01, 0.02]), [0, 1]), rel=1e-9
    )
    np.testing.assert_allclose(res.x, dyn.simulate(x0, res.u), atol=1e-12)


def _ipopt_cost(dyn, x0, means, prec, r, lb, ub, rates=None):
    """The tracking optimum by IPOPT; ``rates = (dlb, dub, u_prev)`` adds the rate limits."""
    n = len(means) - 1
    xs = ca.SX.sym("x", 3, n + 1)
    us = ca.SX.sym("u", 2, n)
    cost, g = 0, [xs[:, 0] - x0]
    for k in range(n + 1):
        e = pose_features_casadi(xs[:, k]) - means[k]
        cost += ca.mtimes([e.T, prec[k], e])
        if k < n:
            cost += ca.mtimes([us[:, k].T, r, us[:, k]])
            g.append(xs[:, k + 1] - dyn.step(xs[:, k], us[:, k]))
    lbg, ubg = [np.zeros(3 * (n + 1))], [np.zeros(3 * (n + 1))]
    if rates is not None:
        dlb, dub, u_prev = rates
        g.append(ca.vec(us - ca.horzcat(ca.DM(u_prev), us[:, :-1])))
        lbg.append(np.tile(dlb, n))
        ubg.append(np.tile(dub, n))
    solver = ca.nlpsol(
        "s",
        "ipopt",
        {"x": ca.veccat(xs, us), "f": cost, "g": ca.vertcat(*g)},
        {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10},
    )
    lbx = np.concatenate([np.full(3 * (n + 1), -np.inf), np.tile(lb, n)])
    ubx = np.concatenate([np.full(3 * (n + 1), np.inf), np.tile(ub, n)])
    out = solver(lbg=np.concatenate(lbg), ubg=np.concatenate(ubg), lbx=lbx, ubx=ubx)
    return float(out["f"])


@pytest.mark.parametrize("bounds", [None, ([0.0, -0.2], [1.5, 0.2])])
def test_unicycle_ilqr_matches_ipopt(bounds):
    dyn = Unicycle(0.1)
    n = 40
    th = 0.3 * np.arange(n + 1) * 0.1
    pos = np.cumsum(np.column_stack([np.cos(th), np.sin(th)]) * 0.2, axis=0)
    means = np.column_stack([pos, np.cos(th), np.sin(th)])
    prec = np.tile(np.diag([10.0, 10.0, 1.0, 1.0]), (n + 1, 1, 1))
    x0 = np.array([pos[0, 0], pos[0, 1] + 0.3, 0.0])
    res = track(dyn, x0, means, prec, u_bounds=bounds)
    lb, ub = (np.full(2, -np.inf), np.full(2, np.inf)) if bounds is None else map(np.array, bounds)
    assert res.converged
    assert res.x.shape == (n + 1, 3) and res.u.shape == (n, 2)
    assert (res.u >= lb - 1e-12).all() and (res.u <= ub + 1e-12).all()
    assert res.cost <= _ipopt_cost(dyn, x0, means, prec, 1e-2 * np.eye(2), lb, ub) * 1.01 + 1e-6


def _driving_demos(n_demos=4, n_steps=200, seed=0):
    """Curved drives (speed ~3 m/s, S-shaped turn rate) from nearby starts, with pose noise."""
    rng = np.random.default_rng(seed)
    dyn = Unicycle(0.1)
    t = np.arange(n_steps - 1) * 0.1
    demos = []
    for _ in range(n_demos):
        v = 3.0 + 0.2 * rng.standard_normal() + 0.05 * rng.standard_normal(t.size)
        omega = 0.25 * np.sin(
            2 * np.pi * t / 20.0 + 0.1 * rng.standard_normal()
        ) + 0.02 * rng.standard_normal(t.size)
        x0 = [0.0, 0.5 * rng.standard_normal(), 0.05 * rng.standard_normal()]
        poses = dyn.simulate(x0, np.column_stack([v, omega]))
        demos.append(poses + rng.normal(scale=[0.05, 0.05, 0.01], size=poses.shape))
    return demos


def test_hsmm_ilqr_reproduction_stays_within_demos(tmp_path):
    poses = _driving_demos()
    feats = [pose_to_features(p) for p in poses]
    # cos/sin lie on the unit circle: regularise so the precisions stay ~1e3 (see docs/hsmm.md)
    model = HSMM(8, reg_covar=1e-3).fit(feats)
    n = len(feats[0])
    means, covs = model.reference(n, start=feats[0][0])
    x0 = np.mean([p[0] for p in poses], axis=0)
    res = track(Unicycle(0.1), x0, means, np.linalg.inv(covs), u_bounds=([0.0, -1.0], [6.0, 1.0]))
    assert res.converged
    xy = np.stack([p[:, :2] for p in poses])
    centre = xy.mean(axis=0)
    spread = np.linalg.norm(xy - centre, axis=2).max()
    dist_to_centre_path = np.linalg.norm(res.x[:, None, :2] - centre[None], axis=2).min(axis=1)
    assert dist_to_centre_path.max() <= spread + 0.5
    assert np.linalg.norm(res.x[-1, :2] - centre[-1]) <= spread + 1.0
    fig = plot_model(model, feats, pose_to_features(res.x), title="HSMM + iLQR")
    out = tmp_path / "hsmm_ilqr.png"
    fig.savefig(out)
    assert out.stat().st_size > 10_000


def test_bad_input():
    dyn = Unicycle(0.1)
    means = np.zeros((5, 4))
    prec = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(ProblemError, match="x0"):
        track(dyn, [0, 0], means, prec)
    with pytest.raises(ProblemError, match="precisions"):
        track(dyn, [0, 0, 0], means, prec[:, :3, :3])
    with pytest.raises(ProblemError, match="dimension 4"):
        track(dyn, [0, 0, 0], means[:, :3], prec[:, :3, :3])
    with pytest.raises(ProblemError, match="u_bounds"):
        track(dyn, [0, 0, 0], means, prec, u_bounds=([1, 1], [0, 0]))
    with pytest.raises(ProblemError, match="unknown state 'z'"):
        track(dyn, [0, 0, 0], means[:, :2], prec[:, :2, :2], features=["x", "z"])
    with pytest.raises(ProblemError, match="R must be positive definite"):
        track(dyn, [0, 0, 0], means, prec, R=0.0)
    with pytest.raises(ProblemError, match="u_init"):
        track(dyn, [0, 0, 0], means, prec, u_init=np.zeros((3, 2)))


def test_rate_aware_tracking_is_executed_as_planned():
    """With ``du_bounds`` the iLQR's inputs keep both limits, so a rate-limited vehicle applies
    them unchanged and drives exactly the tracked states; without, the same reference needs
    input jumps that the vehicle cannot make (the plain iLQR's plan is not what is driven)."""
    dyn = Unicycle(0.1)
    n = 60
    th = np.concatenate([np.zeros(20), np.linspace(0, 1.2, n + 1 - 20)])
    pos = np.cumsum(np.column_stack([np.cos(th), np.sin(th)]) * 0.3, axis=0)
    means = np.column_stack([pos, np.cos(th), np.sin(th)])
    prec = np.tile(np.diag([50.0, 50.0, 5.0, 5.0]), (n + 1, 1, 1))
    lb, ub = np.array([0.0, -1.0]), np.array([4.0, 1.0])
    dlb, dub = np.array([-0.3, -0.2]), np.array([0.2, 0.2])  # per step (3 / 2 m/s^2 ...)
    u_prev = np.array([0.5, 0.0])

    def applied(u):
        out, prev = np.empty_like(u), u_prev
        for k, u_k in enumerate(u):
            prev = out[k] = np.clip(prev + np.clip(u_k - prev, dlb, dub), lb, ub)
        return out

    x0 = np.array([0.0, 0.0, 0.0])
    plain = track(dyn, x0, means, prec, R=1e-2, u_bounds=(lb, ub))
    rated = track(
        dyn,
        x0,
        means,
        prec,
        R=1e-2,
        u_bounds=(lb, ub),
        du_bounds=(dlb, dub),
        u_prev=u_prev,
        n_iter=300,  # active rate boxes: linear convergence, about 110 iterations here
    )
    assert rated.converged
    assert rated.x.shape == (n + 1, 3) and rated.u.shape == (n, 2)
    np.testing.assert_allclose(applied(rated.u), rated.u, atol=1e-12)
    np.testing.assert_allclose(dyn.simulate(x0, rated.u), rated.x, atol=1e-9)
    steps = np.diff(np.vstack([u_prev, rated.u]), axis=0)
    assert (steps >= dlb - 1e-12).all() and (steps <= dub + 1e-12).all()
    driven = dyn.simulate(x0, applied(plain.u))
    assert np.abs(applied(plain.u) - plain.u).max() > 0.1
    assert np.hypot(*(driven[:, :2] - plain.x[:, :2]).T).max() > 0.1
    # the rate-limited optimum: IPOPT on the same constrained problem, and above the free one
    optimum = _ipopt_cost(dyn, x0, means, prec, 1e-2 * np.eye(2), lb, ub, (dlb, dub, u_prev))
    assert rated.cost <= optimum * 1.01 + 1e-6
    assert plain.cost <= rated.cost


def test_rate_aware_tracking_bad_input():
    dyn = Unicycle(0.1)
    means = np.zeros((5, 4))
    means[:, 2] = 1.0
    prec = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(ProblemError, match="contain 0"):
        track(dyn, [0, 0, 0], means, prec, du_bounds=([0.1, -1], [1, 1]))
    with pytest.raises(ProblemError, match="du_bounds"):
        track(dyn, [0, 0, 0], means, prec, du_bounds=(1.0, -1.0))
    with pytest.raises(ProblemError, match="u_prev"):
        track(dyn, [0, 0, 0], means, prec, u_bounds=(0, 1), du_bounds=(-1, 1), u_prev=[2, 0])
    with pytest.raises(ProblemError, match="u_prev"):
        track(dyn, [0, 0, 0], means, prec, u_prev=[0, 0])
    with pytest.raises(ProblemError, match="rate_weight"):
        track(dyn, [0, 0, 0], means, prec, du_bounds=(-1, 1), rate_weight=0.0)


@pytest.mark.parametrize("rates", [False, True])
def test_a_passed_deadline_stops_the_tracker_and_a_future_one_changes_nothing(rates, monkeypatch):
    """The deadline is checked before every iteration: the clock passes it during the third,
    so the tracker raises instead of returning late; with a deadline that never comes the
    result is the one without a deadline."""
    dyn = Unicycle(0.1)
    n = 30
    th = np.linspace(0, 0.8, n + 1)
    pos = np.cumsum(np.column_stack([np.cos(th), np.sin(th)]) * 0.3, axis=0)
    means = np.column_stack([pos, np.cos(th), np.sin(th)])
    prec = np.tile(np.diag([50.0, 50.0, 5.0, 5.0]), (n + 1, 1, 1))
    kwargs = {"R": 1e-2, "u_bounds": ([0.0, -1.0], [4.0, 1.0]), "tol": 1e-12}
    if rates:
        kwargs |= {"du_bounds": ([-0.3, -0.2], [0.2, 0.2]), "u_prev": np.array([0.5, 0.0])}
    x0 = np.zeros(3)
    free = track(dyn, x0, means, prec, **kwargs)
    assert free.iterations >= 3
    same = track(dyn, x0, means, prec, deadline=float("inf"), **kwargs)
    np.testing.assert_array_equal(same.u, free.u)
    ticks = iter(range(1000))  # a clock that advances one second per reading
    monkeypatch.setattr(tracking.time, "perf_counter", lambda: float(next(ticks)))
    with pytest.raises(DeadlinePassed):
        track(dyn, x0, means, prec, deadline=1.5, **kwargs)
    assert next(ticks) == 3  # read before iterations 1, 2 and 3 only


def test_a_failed_evaluation_of_the_trackers_functions_is_a_problem_error():
    x = ca.SX.sym("x", 2)
    double = tracking._numeric(ca.Function("double", [x], [2 * x]))
    np.testing.assert_array_equal(double(np.ones(2))[0], [[2.0], [2.0]])
    with pytest.raises(ProblemError, match="double failed to evaluate"):
        double(np.ones(3))
