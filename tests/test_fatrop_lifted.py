"""The stage-wise lifting of ``benchmarks/fatrop_lifted.py`` (FATROP against IPOPT, issue 11):
the lifted NLP is the same NLP (objective and every row at any point, the same optimum) and it
has the stage structure FATROP's Riccati recursion needs (each row reads one stage, the gap rows
also the next stage's states)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mpc_stl.examples import either_or, reach_avoid
from tests.scripts import load

bench = load("benchmarks/fatrop_lifted.py")


EXAMPLES = [reach_avoid(), either_or(T=12, dwell=3)]
IDS = ["reach-avoid", "either-or"]


def _lifted(example):
    problem = example.problem()
    built = problem._transcription.built("smooth")
    free = np.nonzero(np.isinf(built.lbg) & np.isinf(built.ubg))[0]
    return problem, built, bench.lift(built, free)


def _arguments(problem, built, rng):
    nx = problem.dynamics.nx
    lbx, ubx = built.lbz.copy(), built.ubz.copy()
    lbx[:nx] = ubx[:nx] = problem.x0
    z0 = np.clip(rng.normal(size=lbx.shape), np.maximum(lbx, -5), np.minimum(ubx, 5))
    n_g = built.lbg.shape[0]
    return {
        "x0": z0,
        "p": np.zeros(built.nlp["p"].numel()),
        "lbx": lbx,
        "ubx": ubx,
        "lbg": built.lbg,
        "ubg": built.ubg,
        "lam_x0": np.zeros_like(z0),
        "lam_g0": np.zeros(n_g),
    }


@pytest.mark.parametrize("example", EXAMPLES, ids=IDS)
def test_the_lifted_nlp_is_the_same_nlp(example):
    problem, built, lifted = _lifted(example)
    rng = np.random.default_rng(0)
    original = ca.Function("o", [built.nlp["x"], built.nlp["p"]], [built.nlp["f"], built.nlp["g"]])
    stagewise = ca.Function(
        "l", [lifted.nlp["x"], lifted.nlp["p"]], [lifted.nlp["f"], lifted.nlp["g"]]
    )
    for _ in range(3):
        args = _arguments(problem, built, rng)
        mapped = lifted.arguments(args)
        f0, g0 = (np.asarray(v).ravel() for v in original(args["x0"], args["p"]))
        f1, g1 = (np.asarray(v).ravel() for v in stagewise(mapped["x0"], mapped["p"]))
        rows = np.asarray(lifted.rows)
        np.testing.assert_allclose(f1, f0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g1[rows >= 0], g0[rows[rows >= 0]], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(g1[rows < 0], 0.0)  # copies start at what they copy
        np.testing.assert_array_equal(lifted.original(mapped["x0"], args["x0"].size), args["x0"])
    # an executed history's dynamics rows, switched off, are pinned at their start value
    nx = problem.dynamics.nx
    args["lbg"], args["ubg"] = built.lbg.copy(), built.ubg.copy()
    args["lbg"][:nx], args["ubg"][:nx] = -np.inf, np.inf
    mapped = lifted.arguments(args)
    g0 = np.asarray(original(args["x0"], args["p"])[1]).ravel()
    at = np.isin(lifted.rows, np.arange(nx))
    assert at.sum() == nx
    np.testing.assert_array_equal(mapped["lbg"][at], g0[np.asarray(lifted.rows)[at]])
    np.testing.assert_array_equal(mapped["ubg"][at], mapped["lbg"][at])


@pytest.mark.parametrize("example", EXAMPLES, ids=IDS)
def test_each_lifted_row_and_hessian_block_reads_one_stage(example):
    _, _, lifted = _lifted(example)
    x, stage = lifted.nlp["x"], np.asarray(lifted.stages)
    assert np.all(np.diff(stage) >= 0)  # ordered x_0, u_0, x_1, u_1, ...
    for r, cols in enumerate(bench.readers(lifted.nlp["g"], x)):
        read = set(stage[cols])
        if lifted.equality[r] and len(read) == 2:
            assert max(read) == min(read) + 1, f"gap row {r} reads stages {sorted(read)}"
        else:
            assert len(read) <= 1, f"row {r} reads stages {sorted(read)}"
    lam = ca.SX.sym("lam", lifted.nlp["g"].numel())
    hess, _ = ca.hessian(lifted.nlp["f"] + ca.dot(lam, lifted.nlp["g"]), x)
    rows, cols = hess.sparsity().get_triplet()
    assert np.array_equal(stage[rows], stage[cols])  # block-diagonal by stage


def test_the_lifted_nlp_has_the_same_optimum():
    problem, built, lifted = _lifted(reach_avoid())
    args = _arguments(problem, built, np.random.default_rng(1))
    opts = {"ipopt.print_level": 0, "print_time": False}
    original = ca.nlpsol("o", "ipopt", built.nlp, opts)(**args)
    stagewise = ca.nlpsol("l", "ipopt", lifted.nlp, opts)(**lifted.arguments(args))
    assert float(stagewise["f"]) == pytest.approx(float(original["f"]), rel=1e-6, abs=1e-8)
