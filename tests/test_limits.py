"""An input limit indexed by arc length along a path (mpc_stl.problem.limits.ArcLengthLimit):
the spline lies below the sampled limit, the NLP's expression is the numpy one, a plan keeps
the limit at the places it belongs to whatever path (and so whatever timing) it was read
along, and bad arguments are named."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_stl import ProblemError, Unicycle
from mpc_stl.problem import ArcLengthLimit, Problem

SLOW = (4.0, 5.0)  # m of x where the limit is 0.5 m/s (2 m/s elsewhere)


def slow_zone(x, y, heading):
    return np.where((x > SLOW[0]) & (x < SLOW[1]), 0.5, 2.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 3.0), min_size=3, max_size=40),
    st.floats(0.05, 1.0),
    st.floats(0.0, 1.0),
)
def test_the_spline_lies_below_the_sampled_limit(values, spacing, where):
    """Between two knots the spline is at most the lower of their two values (each of the
    four active coefficients is the minimum over a support that holds both knots)."""
    values = np.array(values)
    limit = ArcLengthLimit("lim", spacing, spacing * (len(values) - 1), window=4)
    assert limit.n_knots == len(values)
    points = np.column_stack([spacing * np.arange(len(values)), np.zeros(len(values))])
    sampled = dict(zip(points[:, 0].round(9), values, strict=True))
    coefficients = limit.coefficients(
        points, np.zeros(len(values)), lambda x, y, h: np.array([sampled[v] for v in x.round(9)])
    )
    sigma = spacing * (np.arange(len(values) - 1) + where)
    below = np.minimum(values[:-1], values[1:])
    assert np.all(limit.values(coefficients, sigma) <= below + 1e-9)


@pytest.mark.parametrize("window", [4, 8, 32])
def test_the_nlp_expression_is_the_numpy_spline_at_projected_positions(window):
    """Within each sample's window (here: positions up to 0.3 m off the path; with 4 knots a
    window holds one interval, so only the samples inside it are compared)."""
    rng = np.random.default_rng(3)
    limit = ArcLengthLimit("lim", 0.5, 12.0, window=window)
    m = 25
    path = np.column_stack([np.linspace(0, 10, m), np.linspace(0, 2, m)])
    heading = np.full(m, np.arctan2(2, 10))
    coefficients = limit.coefficients(path, heading, lambda x, y, h: 1.0 + np.sin(x))
    params = limit.signals(path, heading, coefficients)
    positions = path.T + rng.normal(0, 0.3, (2, m))
    sym = {name: ca.SX.sym(name, len(value)) for name, value in params.items()}
    X = ca.SX.sym("X", 2, m)
    f = ca.Function("f", [X, *sym.values()], [limit.expression(X, sym)])
    got = np.asarray(f(positions, *params.values())).ravel()
    offset = positions.T - path
    sigma = params["lim.s"] + offset[:, 0] * np.cos(heading) + offset[:, 1] * np.sin(heading)
    inside = (sigma >= params["lim.start"]) & (
        sigma < params["lim.start"] + (window - 3) * limit.spacing
    )
    assert inside.sum() >= (m // 3 if window == 4 else m - 2)
    assert np.allclose(got[inside], limit.values(coefficients, sigma[inside]), atol=1e-12)


N_ZONE, DT_ZONE = 40, 0.2


def _zone_problem(path_speed: float, weight: float = 1e3, window: int = 32):
    """A unicycle that must be past x = 8.5 at 7 - 8 s, its speed limited in the slow zone;
    the limit is read along a straight path driven at ``path_speed``."""
    limit = ArcLengthLimit("lim", 0.25, 16.0, window=window)
    problem = Problem(
        Unicycle(DT_ZONE),
        "eventually[7,8](x > 8.5)",
        [0, 0, 0],
        N_ZONE,
        u_bounds=([0, -1], [2, 1]),
        input_limits={"v": limit},
        limit_weight=weight,
        signals=_read_along(limit, path_speed * DT_ZONE * np.arange(N_ZONE + 1)),
        margin=0.1,
    )
    return problem, limit


def _read_along(limit: ArcLengthLimit, x: np.ndarray) -> dict:
    """The limit's parameters along the straight path through ``x``."""
    path = np.column_stack([x, np.zeros_like(x)])
    coefficients = limit.coefficients(path, np.zeros(len(x)), slow_zone)
    return limit.signals(path, np.zeros(len(x)), coefficients)


def _excess(sol) -> float:
    return float(np.max(sol.u[:, 0] - slow_zone(sol.x[:-1, 0], 0, 0)))


@pytest.mark.parametrize("path_speed", [0.3, 1.0, 2.0])
def test_a_plan_keeps_the_limit_where_it_is_whatever_path_timing_it_was_read_along(path_speed):
    """The same zone read along paths that reach it at 2 s, 4 s or never (in the horizon).
    With a window over the whole spline one solve slows in the zone each time (a per-sample
    limit read along those paths would slow the wrong samples) and still reaches x > 8.5;
    at weight 0 it drives through."""
    problem, _ = _zone_problem(path_speed, window=67)
    sol = problem.solve(strategy="local")
    assert sol.robustness > 0
    assert _excess(sol) <= 1e-3
    assert np.any((sol.x[:, 0] > SLOW[0]) & (sol.x[:, 0] < SLOW[1]))
    free, _ = _zone_problem(path_speed, weight=0.0, window=67)
    assert _excess(free.solve(strategy="local")) > 0.3


def test_a_window_narrower_than_the_plans_lag_needs_the_limit_read_again_along_the_plan():
    """With the default window (7 m of arc length) a path 8 m ahead of the plan gives
    samples whose window misses the zone: the plan drives through it, and one re-read along
    the plan (warm) mends it."""
    problem, limit = _zone_problem(2.0)
    first = problem.solve(strategy="local")
    assert _excess(first) > 0.3
    again = problem.solve(signals=_read_along(limit, first.x[:, 0]), warm_start=first)
    assert again.robustness > 0 and _excess(again) <= 1e-3


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"spacing": 0.0}, "spacing must be positive"),
        ({"length": float("nan")}, "length"),
        ({"spacing": 1e-6, "length": 1.0}, "at most 100000"),
        ({"name": ""}, "non-empty string"),
    ],
)
def test_bad_arc_length_limits_name_the_argument(arguments, message):
    with pytest.raises(ProblemError, match=message):
        ArcLengthLimit(**({"name": "lim", "spacing": 0.25, "length": 10.0} | arguments))


@pytest.mark.parametrize(
    ("limit", "message"),
    [
        (ArcLengthLimit("lim", 0.25, 5.0, position=("x", "v")), "must name two states"),
        (ArcLengthLimit("x", 0.25, 5.0), r"parameters \['x'\] clash"),
    ],
)
def test_an_arc_length_limit_on_the_wrong_states_is_refused(limit, message):
    with pytest.raises(ProblemError, match=message):
        Problem(Unicycle(0.1), "always[0,1](x < 5)", [0, 0, 0], 20, input_limits={"v": limit})


def test_wrong_limit_parameters_say_how_many_entries():
    problem, _ = _zone_problem(1.0)
    with pytest.raises(ProblemError, match=r"signal 'lim' must be 1-D with 1312 entries"):
        problem.solve(signals=problem.signals | {"lim": np.ones(41)})
    with pytest.raises(ProblemError, match="input_limits reads unknown signal"):
        problem.solve(signals={k: v for k, v in problem.signals.items() if k != "lim.tx"})
