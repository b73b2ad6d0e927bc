"""The structure key names every field the NLP graph is built from, changes with each of them,
stays with per-solve data, and is the same in every process."""

import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from mpc_stl import DoubleIntegrator, Unicycle
from mpc_stl.problem import ArcLengthLimit, Problem, compiled, structure
from mpc_stl.problem.stages import staged_nlp
from mpc_stl.problem.stored import save_built
from mpc_stl.problem.structure import FIELDS, structure_key
from mpc_stl.problem.transcription import transcribe
from tests.test_compiled import _problem, _signals


def _key(problem: Problem, encoding: str = "smooth", k: float | None = None) -> str:
    return structure_key(problem, encoding, problem.k if k is None else k)


@pytest.mark.parametrize("encoding", ["smooth", "bilinear"])
def test_the_key_names_every_field_that_the_transcription_reads(encoding):
    problem = _problem()
    read: set[str] = set()

    class Recording(type(problem)):
        def __getattribute__(self, name):
            read.add(name)
            return super().__getattribute__(name)

    problem.__class__ = Recording
    transcribe(problem, encoding, 10.0)
    staged_nlp(problem, encoding, 10.0)
    problem.__class__ = Recording.__mro__[1]
    fields = {name for name in read if name in vars(problem)}  # data, not methods
    assert fields and fields <= set(FIELDS), sorted(fields - set(FIELDS))


def _covered(path: Path) -> bool:
    return any(
        path == structure._PACKAGE / name or (structure._PACKAGE / name) in path.parents
        for name in structure.BUILDERS
    )


@pytest.mark.parametrize("encoding", ["smooth", "bilinear"])
def test_every_module_that_builds_the_nlp_is_in_the_key(encoding, tmp_path, monkeypatch):
    """The code whose edits change a library's contents or its saved layout is hashed: every
    module of mpc_stl that runs while the graph, the staged NLP and its judges are built, the
    library is compiled and the layout saved."""
    problem = _problem()
    ran: set[Path] = set()

    def calls(frame, event, arg):
        if event == "call":
            ran.add(Path(frame.f_code.co_filename).resolve())

    monkeypatch.setattr(compiled, "compiler", lambda: None)  # up to the C compiler
    monkeypatch.setattr(compiled, "notice", lambda text: None)
    sys.setprofile(calls)
    try:
        built = transcribe(problem, encoding, 10.0)
        nlp, derivatives, judges = staged_nlp(problem, encoding, 10.0)
        compiled.compile_ipopt(nlp, tmp_path / "nlp.so", judges, derivatives)
        save_built(built, tmp_path / "nlp.npz")
    finally:
        sys.setprofile(None)
    ours = {path for path in ran if structure._PACKAGE in path.parents}
    assert structure._PACKAGE / "problem" / "transcription.py" in ours
    assert sorted(str(p) for p in ours if not _covered(p)) == []


def test_the_solvers_are_not_in_the_key():
    """Editing the solvers, their options or the solve loop keeps the compiled libraries."""
    for name in ("backends.py", "solve.py", "builds.py", "core.py"):
        assert not _covered(structure._PACKAGE / "problem" / name), name


def test_every_builder_path_exists():
    for name in structure.BUILDERS:
        assert (structure._PACKAGE / name).exists(), name


def test_the_key_stays_with_per_solve_data_and_changes_with_the_structure():
    base = _key(_problem())
    moved = _problem(x0=[0.1, 0.0, 0.2])
    assert _key(moved) == base  # x0 is a bound of each solve
    other_signals = {name: value + 0.3 for name, value in _signals().items()}
    assert _key(_problem(signals=other_signals | _limit_signals())) == base  # parameter values
    assert _key(_problem(solver_options={"ipopt.max_iter": 3})) == base  # the solver's
    assert _key(_problem(), "bilinear") != base
    assert _key(_problem(), k=11.0) != base
    changed = [
        {"u_bounds": ([0, -1], [2.4, 1])},
        {"du_bounds": ([-0.4, -0.5], [0.5, 0.5])},
        {"x_bounds": ([-9, -9, -np.inf], [9, 9, np.inf])},
        {"Q": np.array([0.0, 0.0, 1e-3])},
        {"R": [2e-3, 1e-3]},
        {"S": [1e-2, 2e-2]},
        {"robustness_weight": 99.0},
        {"reference_weight": 2.0},
        {"limit_weight": 999.0},
        {"margin": 0.06},
        {"outputs": {"fx": lambda x, u: x[0] + 0.4 * ca.cos(x[2]), "fy": _fy}},
        {"features": lambda x: 2.0 * x},
        {"limit": ArcLengthLimit("lim", 0.25, 6.0, window=6)},
    ]
    keys = {_key(_problem(**change)) for change in changed}
    assert base not in keys and len(keys) == len(changed)
    spec = "eventually[4,6](x > 3)"
    a = Problem(Unicycle(0.2), spec, [0, 0, 0], 30)
    assert _key(Problem(Unicycle(0.2), spec, [1, 0, 0], 30)) == _key(a)
    for other in (
        Problem(Unicycle(0.2), spec.replace("3", "3.5"), [0, 0, 0], 30),  # a constant
        Problem(Unicycle(0.2), spec, [0, 0, 0], 31),  # the horizon
        Problem(Unicycle(0.1), spec, [0, 0, 0], 60),  # dt: the dynamics
        Problem(DoubleIntegrator(1, dt=0.2), spec, [0, 0], 30),  # other dynamics
    ):
        assert _key(other) != _key(a)


def _fy(x, u):
    return x[1] + 0.5 * ca.sin(x[2])


def _limit_signals() -> dict:
    """The arc-length limit's signals of ``_problem`` (its other values)."""
    n = 30
    limit = ArcLengthLimit("lim", 0.25, 6.0, window=8)
    path = np.column_stack([np.linspace(0, 4, n + 1), np.zeros(n + 1)])
    coefficients = limit.coefficients(path, np.zeros(n + 1), lambda x, y, h: 1.5 + 0 * x)
    return limit.signals(path, np.zeros(n + 1), coefficients)


def test_the_key_is_the_same_in_another_process():
    code = (
        "from tests.test_compiled import _problem; "
        "from mpc_stl.problem.structure import structure_key; "
        "p = _problem(); print(structure_key(p, 'smooth', p.k))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _key(_problem())


def test_the_code_in_the_key_is_its_syntax_without_docstrings_and_comments():
    source = '"""Module."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # one\n\n\nclass A:\n    """Doc."""\n\n    y = "data"\n'
    edited = (
        '"""Another text."""\n# a comment\ndef f(x):\n    """Other doc."""\n    return (x\n'
        '            + 1)\n\nclass A:\n    y = "data"\n'
    )
    assert structure.code_of(edited) == structure.code_of(source)
    for changed in (source.replace("x + 1", "x + 2"), source.replace('"data"', '"other"')):
        assert structure.code_of(changed) != structure.code_of(source)


def test_the_code_digest_is_kept_in_the_cache_and_read_back(tmp_path, monkeypatch):
    fresh = structure._code_digest.__wrapped__
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    digest = fresh()
    (kept,) = tmp_path.glob("code-*.txt")
    assert kept.read_text() == digest
    kept.write_text("f" * 64)  # what is kept is what is used (no parsing)
    assert fresh() == "f" * 64
    kept.write_text("torn")  # not a digest: parsed again
    assert fresh() == digest
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "file"))
    (tmp_path / "file").write_text("")  # an unusable cache folder only costs the parsing
    assert fresh() == digest
