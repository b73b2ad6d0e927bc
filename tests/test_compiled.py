"""The staged NLP (what one sample decides, from one stage function mapped over the samples)
is the flat NLP at every point, and its compiled library is built once, cached under a key of
the structure, loaded by later problems of that structure and solves as the virtual machine
does; without a compiler the virtual machine runs, with one line on stderr."""

import casadi as ca
import numpy as np
import pytest

from mpc_stl import ProblemError, Unicycle
from mpc_stl.planners.nlp import NLPSettings
from mpc_stl.problem import ArcLengthLimit, Problem, compiled, stored
from mpc_stl.problem.stages import staged_nlp
from mpc_stl.problem.transcription import transcribe
from tests.scripts import load

N, DT = 30, 0.2
SPEC = (
    "always[0,6](not (fx > ob_xlb and fx < ob_xub and fy > ob_ylb and fy < ob_yub))"
    " and eventually[4,6](x > 3 and abs(y) < 0.5)"
    " and always[0,6]((light > 0.5) implies not (x > 1.0 and x < 1.5))"
    " and ((v < 1.5) until[0,6] (x > 2))"
)


def _signals() -> dict:
    t = DT * np.arange(N + 1)
    return {
        "ob_xlb": 1.8 + 0.1 * t,
        "ob_xub": 2.4 + 0.1 * t,
        "ob_ylb": np.full(N + 1, 0.6),
        "ob_yub": np.full(N + 1, 1.4),
        "light": (t < 1.0).astype(float),
    }


def _problem(**options) -> Problem:
    """A unicycle with every part the staging touches: predicates on states, inputs and
    outputs, an or of predicates on known signals (outlined), a known-operand disjunction (left
    flat), an until, a reference on features, input rates and an arc-length input limit."""
    means = np.column_stack([np.linspace(0, 4, N + 1), np.zeros(N + 1), np.zeros(N + 1)])
    prec = np.tile(np.eye(3), (N + 1, 1, 1))
    limit = options.pop("limit", ArcLengthLimit("lim", 0.25, 6.0, window=8))
    path = np.column_stack([np.linspace(0, 4, N + 1), np.zeros(N + 1)])
    coefficients = limit.coefficients(path, np.zeros(N + 1), lambda x, y, h: 2.0 + 0 * x)
    signals = _signals() | limit.signals(path, np.zeros(N + 1), coefficients)
    arguments = {
        "u_bounds": ([0, -1], [2.5, 1]),
        "du_bounds": ([-0.5, -0.5], [0.5, 0.5]),
        "reference": (means, prec),
        "signals": signals,
        "outputs": {
            "fx": lambda x, u: x[0] + 0.5 * ca.cos(x[2]),
            "fy": lambda x, u: x[1] + 0.5 * ca.sin(x[2]),
        },
        "input_limits": {"v": limit},
        "margin": 0.05,
    }
    x0 = options.pop("x0", [0.0, 0.0, 0.0])
    spec = options.pop("spec", SPEC)
    return Problem(Unicycle(DT), spec, x0, N, **(arguments | options))


@pytest.mark.parametrize("encoding", ["smooth", "bilinear"])
def test_the_staged_nlp_is_the_flat_nlp_at_every_point(encoding):
    problem = _problem()
    built = transcribe(problem, encoding, problem.k)
    flat = built.nlp
    staged, _, judges = staged_nlp(problem, encoding, problem.k)
    assert staged["x"].numel() == flat["x"].numel() and staged["g"].numel() == flat["g"].numel()
    f_flat = ca.Function("flat", [flat["x"], flat["p"]], [flat["f"], flat["g"]])
    f_staged = ca.Function("staged", [staged["x"], staged["p"]], [staged["f"], staged["g"]])
    rng = np.random.default_rng(3)
    for _ in range(5):
        z, p = rng.normal(size=flat["x"].numel()), rng.normal(size=flat["p"].numel())
        a, b = f_flat(z, p), f_staged(z, p)
        np.testing.assert_allclose(float(b[0]), float(a[0]), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.asarray(b[1]), np.asarray(a[1]), rtol=1e-13, atol=1e-13)
        for judge in judges:  # the staged judges (compiled into the library) judge alike
            xu = z[: built.layout.inputs.stop]
            args = (xu, p) if judge.name() == "aux_guess" else (z, p)
            ours, theirs = judge(*args), getattr(built, judge.name())(*args)
            np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=1e-13, atol=1e-13)
    assert sorted(j.name() for j in judges) == sorted(stored.JUDGES)


def _assert_same_derivatives(staged: dict, derivatives: dict, points: int, seed: int) -> None:
    """The staged NLP's chain-rule derivatives are CasADi's own of it: same sparsity, same
    values (to rounding) at random points and multipliers."""
    ours_jac, ours_hess = derivatives["jac_g"], derivatives["hess_lag"]
    solver = ca.nlpsol("own", "ipopt", staged, {"print_time": False})
    jac, hess = solver.get_function("nlp_jac_g"), solver.get_function("nlp_hess_l")
    assert ours_jac.sparsity_out(1) == jac.sparsity_out(1)
    assert ours_hess.sparsity_out(0) == hess.sparsity_out(0)
    rng = np.random.default_rng(seed)
    for _ in range(points):
        z, p = rng.normal(size=staged["x"].numel()), rng.normal(size=staged["p"].numel())
        lam_f, lam_g = rng.normal(), rng.normal(size=staged["g"].numel())
        a, b = jac(z, p), ours_jac(z, p)
        np.testing.assert_allclose(np.asarray(b[0]), np.asarray(a[0]), rtol=1e-13, atol=1e-13)
        scale = np.abs(a[1].nonzeros()).max()
        np.testing.assert_allclose(b[1].nonzeros(), a[1].nonzeros(), rtol=0, atol=1e-12 * scale)
        a, b = hess(z, p, lam_f, lam_g), ours_hess(z, p, lam_f, lam_g)
        scale = np.abs(a.nonzeros()).max()
        np.testing.assert_allclose(b.nonzeros(), a.nonzeros(), rtol=0, atol=1e-12 * scale)


def test_the_staged_derivatives_are_casadis_own():
    """States, inputs and outputs in the outlined values (the last sample reads the last
    input, which the sample before reads too), an input limit in the rest."""
    problem = _problem(spec=SPEC + " and always[0,6](v < 2.2 or omega * v > -0.9)")
    staged, derivatives, _ = staged_nlp(problem, "smooth", problem.k)
    assert sorted(derivatives) == ["hess_lag", "jac_g"]
    _assert_same_derivatives(staged, derivatives, points=5, seed=4)


def test_a_staged_nlp_without_outlined_values_keeps_casadis_derivatives():
    """The bilinear encoding weighs each or's operands by variables: nothing is outlined."""
    problem = _problem()
    staged, derivatives, _ = staged_nlp(problem, "bilinear", problem.k)
    assert derivatives == {} and staged["g"].numel()


def test_the_derivatives_benchmark_measures_both_on_one_problem():
    """``benchmarks/staged_derivatives.py`` compares the two on the same graph; it refuses a
    problem with nothing outlined (both would be CasADi's)."""
    bench = load("benchmarks/staged_derivatives.py")
    c = bench.compare(_problem(), calls=2)
    assert c.same_sparsity and c.largest_difference < 1e-12
    assert min(c.own_ms + c.ours_ms) > 0
    with pytest.raises(ValueError, match="no outlined values"):
        bench.compare(_problem(), encoding="bilinear", calls=1)


def test_outlining_keeps_every_sample_value_of_a_scenario_planner():
    """valet-b (until, a traffic light, moving obstacles): the planner's own NLP."""
    from mpc_stl.pipeline import learn_planner
    from mpc_stl.receding import RunSettings
    from scenarios import loader

    planner, config = learn_planner(
        loader.load("valet-b"), settings=RunSettings(), overrides={"compiled": "no"}
    )
    assert config["nlp_library"] is None  # summary.json says the virtual machine ran
    problem = planner.problem
    flat = problem._transcription.built("smooth").nlp
    staged, derivatives, _ = staged_nlp(problem, "smooth", problem.k)
    f_flat = ca.Function("flat", [flat["x"], flat["p"]], [flat["f"], flat["g"]])
    f_staged = ca.Function("staged", [staged["x"], staged["p"]], [staged["f"], staged["g"]])
    rng = np.random.default_rng(0)
    z, p = rng.normal(size=flat["x"].numel()), rng.normal(size=flat["p"].numel())
    a, b = f_flat(z, p), f_staged(z, p)
    np.testing.assert_allclose(float(b[0]), float(a[0]), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(b[1]), np.asarray(a[1]), rtol=1e-13, atol=1e-12)
    # what one sample decides left the graph for one stage function: a fraction remains
    assert f_staged.n_instructions() < f_flat.n_instructions() / 3
    _assert_same_derivatives(staged, derivatives, points=1, seed=1)


needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")


@needs_cc
def test_a_compiled_library_is_cached_per_structure_and_solves_like_the_virtual_machine(
    tmp_path, monkeypatch
):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    vm = _problem(compiled="no")
    assert vm.library() is None
    first = _problem(compiled="yes")
    library = first.library()
    assert library is not None and library.parent == tmp_path and library.exists()
    assert not list(tmp_path.glob(".*partial"))  # written atomically
    a, b = vm.solve(strategy="local"), first.solve(strategy="local")
    assert a.iterations == b.iterations
    np.testing.assert_allclose(b.x, a.x, atol=1e-7)
    assert b.robustness == pytest.approx(a.robustness, abs=1e-8)

    # another problem of the same structure (other parameter values) loads it: no compiling
    # without building its graph: the library judges, the bounds come from beside it (as in
    # a new process: the NLP this thread keeps for the structure is not offered)
    monkeypatch.setattr("mpc_stl.problem.builds.compile_ipopt", _never)
    monkeypatch.setattr("mpc_stl.problem.builds._BUILDS.get", lambda key: None)
    assert stored.built_path(library).exists()
    with monkeypatch.context() as patch:
        patch.setattr("mpc_stl.problem.builds.transcribe", _never)
        again = _problem(compiled="auto")
        assert again.library() == library
        assert again._transcription.built("smooth").nlp is None
        c = again.solve(strategy="local")
    assert c.iterations == b.iterations and c.status == b.status
    np.testing.assert_array_equal(c.x, b.x)
    assert c.robustness == b.robustness and c.objective == b.objective
    assert again.sizes() == vm.sizes()
    # unreadable saved bounds: the graph is built, and the bounds are written again
    for damage in (b"damaged", b""):  # not a zip; empty (numpy: EOFError)
        stored.built_path(library).write_bytes(damage)
        assert _problem(compiled="auto").library() == library
        assert stored.load_built(library) is not None
    # a different structure has another key: auto does not load a wrong library
    other = Problem(Unicycle(DT), "eventually[4,6](x > 3)", [0, 0, 0], N, compiled="auto")
    assert other.library() is None


def _never(*args, **kwargs):
    raise AssertionError("compiled again")


def test_the_key_holds_the_casadi_version_and_the_flags(monkeypatch):
    path = compiled.library_path("graph")
    monkeypatch.setattr(compiled, "FLAGS", ("-O2", "-fPIC", "-shared"))
    assert compiled.library_path("graph") != path
    monkeypatch.undo()
    monkeypatch.setattr(ca, "__version__", "0.0.0")
    assert compiled.library_path("graph") != path
    assert compiled.library_path("other") != compiled.library_path("graph")


def test_without_a_compiler_the_virtual_machine_runs_and_says_so_once(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(compiled, "compiler", lambda: None)
    monkeypatch.setattr(compiled, "_noticed", set())
    problem = _problem(compiled="yes")
    assert problem.library() is None
    assert problem.solve(strategy="local").x.shape == (N + 1, 3)
    _problem(compiled="yes").library()
    err = capsys.readouterr().err
    assert err.count("no C compiler found") == 1 and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_a_failing_compiler_leaves_no_library_and_the_virtual_machine_runs(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(compiled, "compiler", lambda: str(fake))
    monkeypatch.setattr(compiled, "_noticed", set())
    assert _problem(compiled="yes").library() is None
    assert "compiling the NLP failed (cc: internal error)" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["cc"]


def test_a_cache_that_cannot_be_written_leaves_the_virtual_machine(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(compiled.CACHE_ENV, str(blocker / "cache"))
    monkeypatch.setattr(compiled, "_noticed", set())
    assert _problem(compiled="yes").library() is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write to the cache" in err[0]


def test_a_library_that_does_not_load_falls_back_to_the_virtual_machine(
    tmp_path, monkeypatch, capsys
):
    """A cache shared with another kind of machine, or a damaged file: one line, the VM."""
    broken = tmp_path / "nlp-broken.so"
    broken.write_bytes(b"not a shared library")
    monkeypatch.setattr("mpc_stl.problem.builds.library_path", lambda key: broken)
    monkeypatch.setattr(compiled, "_noticed", set())
    problem = _problem(compiled="auto")
    assert problem.library() is None
    assert problem.solve(strategy="local").x.shape == (N + 1, 3)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not load" in err[0] and err[0].endswith("using the VM")


@pytest.mark.parametrize(
    "make", [lambda: _problem(compiled="maybe"), lambda: NLPSettings(compiled="on")]
)
def test_an_unknown_compiled_mode_is_refused(make):
    with pytest.raises(ProblemError, match="unknown compiled mode"):
        make()


def test_the_compile_command_refuses_bad_input_with_one_line(monkeypatch, capsys):
    from mpc_stl.cli import main

    assert main(["compile", "no-such-scenario"]) == 2
    monkeypatch.setattr(compiled, "compiler", lambda: None)
    assert main(["compile", "valet-a"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no-such-scenario" in err[0] and "C compiler" in err[1]


@needs_cc
@pytest.mark.slow
def test_the_compile_command_fills_the_cache_that_a_run_then_loads(tmp_path, monkeypatch, capsys):
    """Minutes: valet-a's NLP compiled into the cache, then a planner of another seed's
    demonstrations (another reference, the same structure) loads it and plans without ever
    building the NLP's graph."""
    from mpc_stl.cli import main
    from mpc_stl.pipeline import learn_planner
    from mpc_stl.planners import PlanRequest
    from mpc_stl.problem import builds
    from mpc_stl.problem.stored import built_path
    from mpc_stl.receding import RunSettings
    from mpc_stl.world import World
    from scenarios import loader

    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    assert main(["compile", "valet-a"]) == 0
    library = next(tmp_path.glob("nlp-*.so"))
    assert str(library) in capsys.readouterr().out and built_path(library).exists()

    def no_graph(*args, **kwargs):
        raise AssertionError("the NLP graph was built although its library is cached")

    monkeypatch.setattr(builds, "transcribe", no_graph)
    monkeypatch.setattr(builds._BUILDS, "get", lambda key: None)  # as a new process would
    scenario = loader.load("valet-a").variant(3)
    planner, config = learn_planner(scenario, settings=RunSettings(seed=3))
    assert planner.problem.library() == library and config["nlp_library"] == str(library)
    world = World(scenario, seed=3)
    signals = world.perceive().signals(scenario.n_samples)
    plan = planner.plan(PlanRequest(0, world.states, world.inputs, signals))
    assert plan.success and plan.robustness > 0


def test_a_traffic_light_disjunction_of_known_signals_transcribes():
    # "red or amber implies out of the junction": the fixed operand is an or of known
    # signals; its warm-start guess reads the signals only (it read free variables, and
    # building the auxiliaries' start function failed)
    spec = "always[0,6](((light > 0.5) or (light > 0.7)) implies not (x > 1.0 and x < 1.5))"
    problem = _problem(spec=spec)
    built = transcribe(problem, "smooth", problem.k)
    assert built.layout.n_aux > 0
