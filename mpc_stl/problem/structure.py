"""The structure key of an NLP: a digest of everything its graph is built from, in milliseconds.

Building a problem's NLP graph takes 1 - 2 s on the valet scenarios (the STL encoding's
expressions), and hashing the graph another 0.4 s, while a study's variants and every later
run share one structure. The key hashes what the transcription reads instead: every field of
the :class:`~mpc_stl.problem.definition.Definition` that a graph depends on (:data:`FIELDS`,
the functions among them traced once on symbols and serialised), the encoding, the smooth
temperature, the CasADi version and the code that builds the graph (:data:`BUILDERS`, its
syntax without docstrings and comments), so a changed problem, CasADi or transcription never
finds a stale entry.
``tests/test_structure.py`` records which fields the transcription reads and checks that
:data:`FIELDS` names all of them. Per-solve data (signals, the reference's values, ``x0``,
solver options) are parameters, bounds or options of the solver, not part of the graph.
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np

from mpc_stl.atomic import write_text
from mpc_stl.problem.compiled import cache_dir
from mpc_stl.problem.definition import Definition

FIELDS = (  # the Definition's fields an NLP graph (with its bounds and judges) depends on
    "dynamics",
    "formula",
    "N",
    "dt",
    "x_bounds",
    "u_bounds",
    "du_bounds",
    "Q",
    "R",
    "S",
    "robustness_weight",
    "reference_weight",
    "limit_weight",
    "margin",
    "signal_names",
    "signal_sizes",
    "n_features",
    "features",
    "outputs",
    "output_names",
    "input_limits",
)
_PACKAGE = Path(__file__).resolve().parents[1]
# The code (under mpc_stl/) that builds the graph, its judges, the compiled library and the saved
# layout and bounds; not the solvers, their options or the solve loop, whose edits keep the
# libraries already compiled (tests/test_structure.py traces the building and checks that every
# module it runs is here).
BUILDERS = (
    "problem/transcription.py",
    "problem/stages.py",
    "problem/costs.py",
    "problem/limits.py",
    "problem/definition.py",
    "problem/compiled.py",
    "problem/stored.py",
    "problem/structure.py",
    "stl",
    "dynamics.py",
    "validate.py",
    "atomic.py",
)


def structure_key(problem: Definition, encoding: str, k: float) -> str:
    """The SHA-256 (hex) of what the NLP of ``problem`` for ``encoding`` at temperature ``k``
    is built from."""
    digest = hashlib.sha256()
    for part in (_code_digest(), ca.__version__, encoding, repr(float(k))):
        digest.update(part.encode() + b"\0")
    for name in FIELDS:
        digest.update(name.encode() + b"=")
        digest.update(_encoded(problem, name) + b"\0")
    return digest.hexdigest()


def _encoded(problem: Definition, name: str) -> bytes:
    """One field as bytes that change whenever its meaning for the graph does."""
    value = getattr(problem, name)
    if name == "dynamics":
        return "\n".join(
            (repr(value.state_names), repr(value.input_names), value.step.serialize())
        ).encode()
    if name == "features":
        if not problem.n_features:
            return b"-"
        x = ca.SX.sym("x", problem.dynamics.nx)
        return ca.Function("features", [x], [problem.features(x)]).serialize().encode()
    if isinstance(value, ca.Function):
        return value.serialize().encode()
    return _data(value)


def _data(value) -> bytes:
    """Arrays by dtype, shape and bytes; containers item by item; the rest by ``repr``
    (numbers, strings, formulas and limits are values whose ``repr`` is exact)."""
    if isinstance(value, np.ndarray):
        return f"{value.dtype.str}{value.shape}".encode() + value.tobytes()
    if isinstance(value, tuple | list):
        return b"(" + b",".join(_data(item) for item in value) + b")"
    if isinstance(value, dict):
        items = sorted(value.items(), key=lambda item: repr(item[0]))
        return b"{" + b",".join(_data(key) + b":" + _data(item) for key, item in items) + b"}"
    return repr(value).encode()


@cache
def _code_digest() -> str:
    """The SHA-256 of the code of the files that build NLP graphs (once per process). Parsing
    them takes 0.1 s, so the digest is kept in the cache folder under the digest of their
    bytes (hashed in a millisecond)."""
    paths = []
    for name in BUILDERS:
        root = _PACKAGE / name
        paths += sorted(root.rglob("*.py")) if root.is_dir() else [root]
    sources = {str(path.relative_to(_PACKAGE)): path.read_text() for path in paths}
    text = hashlib.sha256()
    for name, source in sources.items():
        text.update(name.encode() + b"\0" + source.encode() + b"\0")
    kept = cache_dir() / f"code-{text.hexdigest()[:32]}.txt"
    with contextlib.suppress(OSError):
        digest = kept.read_text().strip()
        if len(digest) == 64:
            return digest
    code = hashlib.sha256()
    for name, source in sources.items():
        code.update(name.encode() + b"\0" + code_of(source).encode() + b"\0")
    with contextlib.suppress(OSError):  # a read-only cache only costs the parsing
        kept.parent.mkdir(parents=True, exist_ok=True)
        write_text(kept, code.hexdigest())
    return code.hexdigest()


def code_of(source: str) -> str:
    """``source``'s syntax tree without docstrings, comments, line numbers or layout: an edit
    of the text alone keeps the compiled libraries (recompiling valet-b takes minutes)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, _DOCUMENTED) and body and _is_docstring(body[0]):
            node.body = body[1:]
    return ast.dump(tree, annotate_fields=False)


_DOCUMENTED = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)


def _is_docstring(statement: ast.stmt) -> bool:
    return (
        isinstance(statement, ast.Expr)
        and isinstance(statement.value, ast.Constant)
        and isinstance(statement.value.value, str)
    )
