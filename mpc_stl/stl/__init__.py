"""STL engine: formula tree, text parser, numpy robustness semantics, CasADi encoding."""

from mpc_stl.stl.ast import (
    Abs,
    Always,
    And,
    BinOp,
    Const,
    Eventually,
    Expr,
    Formula,
    Implies,
    Neg,
    Not,
    Or,
    Predicate,
    Release,
    Until,
    Var,
)
from mpc_stl.stl.encoding import Encoding, encode
from mpc_stl.stl.parser import parse
from mpc_stl.stl.semantics import SEMANTICS, robustness, trace

__all__ = [
    "SEMANTICS",
    "Abs",
    "Always",
    "And",
    "BinOp",
    "Const",
    "Encoding",
    "Eventually",
    "Expr",
    "Formula",
    "Implies",
    "Neg",
    "Not",
    "Or",
    "Predicate",
    "Release",
    "Until",
    "Var",
    "encode",
    "parse",
    "robustness",
    "trace",
]
