"""Parse STL specification text into the formula tree of :mod:`mpc_stl.stl.ast`.

The syntax is rtamt's where rtamt has it (``always[a,b](phi)``, ``phi until[a:b] psi``, ...);
docs/stl.md is the user reference. One LALR grammar (lark) covers formulas and arithmetic on a
single precedence ladder; a second pass checks that every operand has the right kind, so
``(x > 0) + 1`` and a bare ``x + 1`` get precise messages. Every error is a
:class:`~mpc_stl.errors.SpecError` with line, column and a caret.

Named sub-formulas: ``definitions`` maps names to text or formula objects, and the text itself may
start with any number of ``name := formula`` definitions before the specification. A
definition may use any other definition (order does not matter); cycles and redefinitions are
errors. A name that is not a definition is a signal.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from mpc_stl.errors import SpecError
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
    Until,
    Var,
)

GRAMMAR = r"""
start: definition* formula
definition: NAME ":=" formula

?formula: implication
?implication: disjunction
    | disjunction _implies implication          -> implies
?disjunction: conjunction
    | conjunction (_or conjunction)+            -> or_
?conjunction: until_
    | until_ (_and until_)+                     -> and_
?until_: unary
    | unary _until interval? unary              -> until
?unary: comparison
    | _not unary                                -> not_
    | _always interval? unary                   -> always
    | _eventually interval? unary               -> eventually
?comparison: sum
    | sum "<" sum                               -> lt
    | sum "<=" sum                              -> le
    | sum ">" sum                               -> gt
    | sum ">=" sum                              -> ge
?sum: product
    | sum "+" product                           -> add
    | sum "-" product                           -> sub
?product: signed
    | product "*" signed                        -> mul
    | product "/" signed                        -> div
?signed: atom
    | "-" signed                                -> neg
?atom: NUMBER                                   -> number
    | NAME                                      -> name
    | "abs" "(" formula ")"                     -> abs_
    | "(" formula ")"                           -> paren

interval: "[" bound ((","|":") bound)? "]"
bound: NUMBER
    | "-" NUMBER                                -> negative_bound
    | "inf"                                     -> infinite_bound

_implies: "implies" | "->"
_or: "or" | "||" | "|"
_and: "and" | "&&" | "&"
_until: "until" | "U"
_not: "not" | "!"
_always: "always" | "G"
_eventually: "eventually" | "F"

NAME: /[A-Za-z_][A-Za-z0-9_]*/
NUMBER: /(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?/
COMMENT: /#[^\n]*/
%import common.WS
%ignore WS
%ignore COMMENT
"""
"""Loosest to tightest: implies (right-assoc) < or < and < until (not chainable) <
not / always / eventually < comparison (not chainable) < + - < * / < unary minus < atoms."""

KEYWORDS = frozenset(
    {"implies", "or", "and", "until", "U", "not", "always", "G", "eventually", "F", "abs"}
)
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_LARK = Lark(GRAMMAR, parser="lalr", lexer="basic", propagate_positions=True)
_READABLE = {t.name: repr(t.pattern.value) for t in _LARK.terminals if t.pattern.type == "str"}
_READABLE |= {"NAME": "a name", "NUMBER": "a number", "$END": "end of text"}
_OPERAND_START = frozenset(
    {"ABS", "ALWAYS", "BANG", "EVENTUALLY", "F", "G", "LPAR", "MINUS", "NAME", "NOT", "NUMBER"}
)
_COMPARISONS = {"lt": "<", "le": "<=", "gt": ">", "ge": ">="}
_ARITHMETIC = {"add": "+", "sub": "-", "mul": "*", "div": "/"}


def parse(text: str, definitions: Mapping[str, str | Formula | Expr] | None = None) -> Formula:
    """Parse ``text`` (optionally starting with ``name := formula`` lines) into a formula.

    ``definitions`` maps extra names to formula text or objects; a name used in the text that
    is a definition is replaced by its formula. Raises :class:`SpecError` for any malformed
    text, with line, column and a caret.
    """
    if not isinstance(text, str):
        raise SpecError(f"a specification must be text, got {type(text).__name__}")
    tree = _tree(text)
    defs: dict[str, _Definition] = {}
    for name, value in (definitions or {}).items():
        if not (isinstance(name, str) and _NAME_RE.match(name)) or name in KEYWORDS:
            raise SpecError(
                f"invalid definition name {name!r}: use letters, digits, '_'; no keyword"
            )
        defs[name] = _Definition(value, None)
    for node in tree.children[:-1]:
        token = node.children[0]
        if token in defs:
            where = "in the definitions argument" if defs[token].text is None else "earlier"
            raise SpecError(
                f"{str(token)!r} is already defined {where}", text, token.line, token.column
            )
        defs[str(token)] = _Definition(node.children[1], text)
    builder = _Builder(defs)
    for name in defs:
        builder.resolve(name)
    return builder.formula(tree.children[-1], text)


@dataclass(frozen=True)
class _Definition:
    """A named sub-formula: text, formula object, or parse tree (with the text it came from)."""

    value: str | Formula | Expr | Tree
    text: str | None


def _tree(text: str, what: str = "") -> Tree:
    """The lark parse tree of ``text``; lark errors become :class:`SpecError`."""
    prefix = f"{what}: " if what else ""
    if not text.strip():
        raise SpecError(f"{prefix}empty specification", text, 1, 1)
    try:
        return _LARK.parse(text)
    except UnexpectedCharacters as err:
        char = text[err.pos_in_stream]
        raise SpecError(
            f"{prefix}unexpected character {char!r}", text, err.line, err.column
        ) from None
    except UnexpectedToken as err:
        line, column, message = _describe(err, text)
        raise SpecError(prefix + message, text, line, column) from None
    except UnexpectedInput as err:  # pragma: no cover - LALR raises the two above
        raise SpecError(f"{prefix}cannot parse", text, err.line, err.column) from None


def _describe(err: UnexpectedToken, text: str) -> tuple[int, int, str]:
    """Position and message for an unexpected token, with hints for common mistakes."""
    token = err.token
    after_operand = "PLUS" in err.expected or "AND" in err.expected
    if token.type == "$END":
        lines = text.splitlines() or [""]
        stack = err.interactive_parser.parser_state.value_stack if err.interactive_parser else []
        if stack and isinstance(stack[-1], Tree) and ":=" in stack:
            message = "the text ends with a definition: add the specification (no ':=') after it"
        else:
            message = f"unexpected end of text; expected {_expected(err)}"
        return len(lines), len(lines[-1]) + 1, message
    if token in _COMPARISONS.values() and after_operand:
        message = "comparison chains are not supported: write (1 < x) and (x < 2), not 1 < x < 2"
    elif token in ("until", "U") and after_operand:
        message = "chained 'until' is ambiguous: add parentheses, e.g. (a until b) until c"
    elif token == ":=":
        message = "':=' defines a name: write 'name := formula' before the specification"
    else:
        message = f"unexpected {token.value!r}; expected {_expected(err)}"
    return token.line, token.column, message


def _expected(err: UnexpectedToken) -> str:
    """The terminals the parser would have accepted, in words."""
    names = set(err.expected)
    if names - {"LSQB"} <= _OPERAND_START:
        interval = " or an interval [a,b]" if "LSQB" in names else ""
        return f"an operand (a name, a number, '(', '-', 'abs', 'not', 'always', ...){interval}"
    items = sorted(_READABLE.get(name, name) for name in names)
    if len(items) > 6:
        return "an operator, ')' or the end of the text"
    return ", ".join(items[:-1]) + (" or " if len(items) > 1 else "") + items[-1]


class _Builder:
    """Turns parse trees into formula objects, checking operand kinds and resolving names."""

    def __init__(self, defs: dict[str, _Definition]) -> None:
        self.defs = defs
        self.done: dict[str, Formula | Expr] = {}
        self.stack: list[str] = []

    # --- names
    def resolve(self, name: str, at: Tree | None = None, text: str = "") -> Formula | Expr:
        """The formula (or expression) a definition stands for, resolved once."""
        if name in self.done:
            return self.done[name]
        if name in self.stack:
            cycle = " -> ".join([*self.stack[self.stack.index(name) :], name])
            raise self._error(f"cyclic definitions: {cycle}", at, text)
        self.stack.append(name)
        value, source = self.defs[name].value, self.defs[name].text
        if isinstance(value, str):
            tree = _tree(value, f"definition {name!r}")
            if len(tree.children) > 1:
                raise SpecError(f"definition {name!r} may not contain ':=' definitions", value)
            body = self.build(tree.children[0], value)
        elif isinstance(value, Tree):
            body = self.build(value, source or "")
        elif isinstance(value, Formula | Expr):
            body = value
        else:
            raise SpecError(
                f"definition {name!r} must be text or a formula, got {type(value).__name__}"
            )
        self.stack.pop()
        self.done[name] = body
        return body

    # --- kinds
    def formula(self, node: Tree, text: str) -> Formula:
        value = self.build(node, text)
        if not isinstance(value, Formula):
            raise self._error(
                f"expected a formula (a comparison such as x > 0, or an STL operator), "
                f"found the arithmetic expression '{value}'",
                node,
                text,
            )
        return value

    def expr(self, node: Tree, text: str) -> Expr:
        value = self.build(node, text)
        if not isinstance(value, Expr):
            raise self._error(
                f"expected an arithmetic expression, found the formula '{value}'", node, text
            )
        return value

    # --- nodes
    def build(self, node: Tree, text: str) -> Formula | Expr:
        kind = node.data
        kids = node.children
        if kind == "number":
            return Const(self._number(kids[0], text))
        if kind == "name":
            name = str(kids[0])
            return self.resolve(name, node, text) if name in self.defs else Var(name)
        if kind == "paren":
            return self.build(kids[0], text)
        if kind == "neg":
            operand = self.expr(kids[0], text)
            return Const(-operand.value) if isinstance(operand, Const) else Neg(operand)
        if kind == "abs_":
            return Abs(self.expr(kids[0], text))
        if kind in _ARITHMETIC:
            return BinOp(_ARITHMETIC[kind], self.expr(kids[0], text), self.expr(kids[1], text))
        if kind in _COMPARISONS:
            return Predicate(self.expr(kids[0], text), _COMPARISONS[kind], self.expr(kids[1], text))
        if kind == "not_":
            return Not(self.formula(kids[0], text))
        if kind in ("and_", "or_"):
            operands = tuple(self.formula(k, text) for k in kids)
            return And(operands) if kind == "and_" else Or(operands)
        if kind == "implies":
            return Implies(self.formula(kids[0], text), self.formula(kids[1], text))
        if kind in ("always", "eventually"):
            a, b = self._interval(kids[0], text) if len(kids) == 2 else (0.0, None)
            cls = Always if kind == "always" else Eventually
            return cls(self.formula(kids[-1], text), a, b)
        if kind == "until":
            a, b = self._interval(kids[1], text) if len(kids) == 3 else (0.0, None)
            return Until(self.formula(kids[0], text), self.formula(kids[-1], text), a, b)
        raise AssertionError(f"grammar rule {kind!r} has no builder")  # pragma: no cover

    def _interval(self, node: Tree, text: str) -> tuple[float, float | None]:
        bounds = node.children
        if len(bounds) == 1:
            raise self._error(
                "an interval needs two bounds, [a,b] or [a:b]; "
                "omit it entirely for the rest of the signal",
                node,
                text,
            )
        values = []
        for bound in bounds:
            if bound.data == "negative_bound":
                raise self._error("interval bounds must be >= 0", bound, text)
            if bound.data == "infinite_bound":
                values.append(None)
                continue
            values.append(self._number(bound.children[0], text))
        a, b = values
        if a is None:
            raise self._error("the lower bound of an interval must be finite", node, text)
        if b is None:
            return a, None
        if b < a:
            raise self._error(
                f"empty interval [{a:g},{b:g}]: the upper bound is below the lower", node, text
            )
        return a, b

    def _number(self, token: Token, text: str) -> float:
        value = float(token)
        if not math.isfinite(value):
            raise self._error(f"number {token!s} is out of range", token, text)
        return value

    @staticmethod
    def _error(message: str, at: Tree | Token | None, text: str) -> SpecError:
        """A :class:`SpecError` at ``at``, looking inside parentheses for the offending part."""
        if at is None:
            return SpecError(message)
        while isinstance(at, Tree) and at.data == "paren":
            at = at.children[0]
        pos = at if isinstance(at, Token) else at.meta
        return SpecError(message, text, pos.line, pos.column)
