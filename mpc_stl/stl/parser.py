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

import functools
import math
import re
from collections.abc import Iterator, Mapping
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
from mpc_stl.validate import MAX_FORMULA_DEPTH, MAX_FORMULA_NODES, MAX_SPEC_CHARS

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
    text, with line, column and a caret; also for a text longer than ``MAX_SPEC_CHARS`` or a
    formula deeper than ``MAX_FORMULA_DEPTH`` / larger than ``MAX_FORMULA_NODES``.
    """
    return parse_all(text, definitions)[0]


def parse_all(
    text: str, definitions: Mapping[str, str | Formula | Expr] | None = None
) -> tuple[Formula, dict[str, Formula | Expr]]:
    """Like :func:`parse`, and also every definition (argument and text), resolved."""
    tree = _tree(text)
    if definitions is not None and not isinstance(definitions, Mapping):
        raise SpecError(
            f"definitions must be a mapping name -> text, got {type(definitions).__name__}"
        )
    defs: dict[str, _Definition] = {}
    for name, value in (definitions or {}).items():
        if not (isinstance(name, str) and _NAME_RE.match(name)) or name in KEYWORDS:
            raise SpecError(
                f"invalid definition name {name!r:.60}: use letters, digits, '_'; no keyword"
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
    for name in _order(defs):
        builder.resolve(name)
    return builder.formula(tree.children[-1], text), dict(builder.done)


def _order(defs: dict[str, _Definition]) -> list[str]:
    """The definitions in an order where each comes after those it uses (an iterative
    depth-first search, so long chains of definitions need no deep recursion); a cycle is a
    :class:`SpecError` at the reference that closes it."""
    order: list[str] = []
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in defs:
        if root in state:
            continue
        path = [root]
        state[root] = 1
        stack = [iter(_references(root, defs))]
        while stack:
            item = next(stack[-1], None)
            if item is None:
                stack.pop()
                done = path.pop()
                state[done] = 2
                order.append(done)
                continue
            name, node, text = item
            if state.get(name) == 2:
                continue
            if state.get(name) == 1:
                cycle = " -> ".join([*path[path.index(name) :], name])
                raise _Builder._error(f"cyclic definitions: {cycle}", node, text)
            state[name] = 1
            path.append(name)
            stack.append(iter(_references(name, defs)))
    return order


def _references(name: str, defs: dict[str, _Definition]) -> Iterator[tuple[str, Tree, str]]:
    """``(definition name, name node, text)`` of every use of a definition in ``name``'s body,
    in text order."""
    value, source = defs[name].value, defs[name].text
    if isinstance(value, str):
        tree = _tree(value, f"definition {name!r}")
        if len(tree.children) > 1:
            raise _Builder._error(
                f"definition {name!r} may not contain ':=' definitions", tree.children[0], value
            )
        body, source = tree.children[0], value
    elif isinstance(value, Tree):
        body = value
    else:
        return
    stack = [body]
    while stack:
        node = stack.pop()
        if node.data == "name" and str(node.children[0]) in defs:
            yield str(node.children[0]), node, source or ""
        stack.extend(reversed([k for k in node.children if isinstance(k, Tree)]))


def _short(value: object, width: int = 60) -> str:
    text = str(value)
    return text if len(text) <= width else text[: width - 3] + "..."


@dataclass(frozen=True)
class _Definition:
    """A named sub-formula: text, formula object, or parse tree (with the text it came from)."""

    value: str | Formula | Expr | Tree
    text: str | None


def _tree(text: str, what: str = "") -> Tree:
    """The lark parse tree of ``text``, checked against the limits; lark errors become
    :class:`SpecError`."""
    prefix = f"{what}: " if what else ""
    if not isinstance(text, str):
        raise SpecError(f"{prefix}a specification must be text, got {type(text).__name__}")
    if len(text) > MAX_SPEC_CHARS:
        raise SpecError(
            f"{prefix}specification too long: {len(text)} characters; the limit is {MAX_SPEC_CHARS}"
        )
    if not text.strip():
        raise SpecError(f"{prefix}empty specification", text, 1, 1)
    try:
        tree = _lark_parse(text)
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
    _check_limits(tree, text, prefix)
    return tree


@functools.lru_cache(maxsize=512)
def _lark_parse(text: str) -> Tree:
    """Parse trees are never modified, so a text parsed before (a scenario's automatic
    definitions, parsed for every formula of the scenario) is not parsed again."""
    return _LARK.parse(text)


def _check_limits(tree: Tree, text: str, prefix: str) -> None:
    """:class:`SpecError` at the first place nested deeper than ``MAX_FORMULA_DEPTH``, or when
    the text has more than ``MAX_FORMULA_NODES`` nodes (an iterative walk: it runs before the
    recursive builder)."""
    stack = [(kid, 1) for kid in tree.children if isinstance(kid, Tree)]
    count = 0
    while stack:
        node, depth = stack.pop()
        if node.data in ("interval", "definition", "paren"):
            depth -= 1  # bounds, parentheses and the ':=' line are no level of the formula
        count += 1
        if depth > MAX_FORMULA_DEPTH:
            raise _Builder._error(
                f"{prefix}formula nested too deeply: more than {MAX_FORMULA_DEPTH} levels of "
                "operators and arithmetic here",
                node,
                text,
            )
        if count > MAX_FORMULA_NODES:
            raise SpecError(
                f"{prefix}formula too large: more than {MAX_FORMULA_NODES} nodes", text, 1, 1
            )
        stack.extend((kid, depth + 1) for kid in node.children if isinstance(kid, Tree))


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

    # --- names
    def resolve(self, name: str) -> Formula | Expr:
        """The formula (or expression) a definition stands for, resolved once (``parse_all``
        resolves the definitions in dependency order, so a use never recurses into another
        definition's text)."""
        if name in self.done:
            return self.done[name]
        value, source = self.defs[name].value, self.defs[name].text
        if isinstance(value, str):
            tree = _tree(value, f"definition {name!r}")
            body = self.build(tree.children[0], value)
        elif isinstance(value, Tree):
            body = self.build(value, source or "")
        elif isinstance(value, Formula | Expr):
            body = value
        else:
            raise SpecError(
                f"definition {name!r} must be text or a formula, got {type(value).__name__}"
            )
        self.done[name] = body
        return body

    # --- kinds
    def formula(self, node: Tree, text: str) -> Formula:
        return self._formula(node, self.build(node, text), text)

    def _formula(self, node: Tree, value: Formula | Expr, text: str) -> Formula:
        if not isinstance(value, Formula):
            raise self._error(
                f"expected a formula (a comparison such as x > 0, or an STL operator), "
                f"found the arithmetic expression '{_short(value)}'",
                node,
                text,
            )
        return value

    def _expr(self, node: Tree, value: Formula | Expr, text: str) -> Expr:
        if not isinstance(value, Expr):
            raise self._error(
                f"expected an arithmetic expression, found the formula '{_short(value)}'",
                node,
                text,
            )
        return value

    # --- nodes
    def build(self, root: Tree, text: str) -> Formula | Expr:
        """The formula or expression of a parse tree, built bottom-up with an explicit stack:
        no recursion, so parentheses nest as deep as the text likes; formula nodes check their
        own depth and size (``mpc_stl.validate``) as they are made."""
        values: dict[int, Formula | Expr] = {}
        stack: list[tuple[Tree, bool]] = [(root, False)]
        while stack:
            node, ready = stack.pop()
            if node.data == "paren":  # no node of its own: the value of what it holds
                inner = node.children[0]
                if ready:
                    values[id(node)] = values[id(inner)]
                else:
                    stack += [(node, True), (inner, False)]
                continue
            if ready:
                try:
                    values[id(node)] = self._node(node, text, values)
                except SpecError as err:
                    if err.line or not text:
                        raise
                    # a node beyond the limits (definitions expanded): say where it is
                    raise self._error(err.reason, node, text) from None
                continue
            stack.append((node, True))
            kids = [k for k in node.children if isinstance(k, Tree) and k.data != "interval"]
            stack.extend((kid, False) for kid in reversed(kids))
        return values[id(root)]

    def _node(self, node: Tree, text: str, values: dict[int, Formula | Expr]) -> Formula | Expr:
        """One node from the values of its children."""
        kind = node.data
        kids = node.children

        def formula(i: int) -> Formula:
            return self._formula(kids[i], values[id(kids[i])], text)

        def expr(i: int) -> Expr:
            return self._expr(kids[i], values[id(kids[i])], text)

        if kind == "number":
            return Const(self._number(kids[0], text))
        if kind == "name":
            name = str(kids[0])
            return self.resolve(name) if name in self.defs else Var(name)
        if kind == "neg":
            operand = expr(0)
            return Const(-operand.value) if isinstance(operand, Const) else Neg(operand)
        if kind == "abs_":
            return Abs(expr(0))
        if kind in _ARITHMETIC:
            return BinOp(_ARITHMETIC[kind], expr(0), expr(1))
        if kind in _COMPARISONS:
            return Predicate(expr(0), _COMPARISONS[kind], expr(1))
        if kind == "not_":
            return Not(formula(0))
        if kind in ("and_", "or_"):
            operands = tuple(formula(i) for i in range(len(kids)))
            return And(operands) if kind == "and_" else Or(operands)
        if kind == "implies":
            return Implies(formula(0), formula(1))
        if kind in ("always", "eventually"):
            a, b = self._interval(kids[0], text) if len(kids) == 2 else (0.0, None)
            cls = Always if kind == "always" else Eventually
            return cls(formula(len(kids) - 1), a, b)
        if kind == "until":
            a, b = self._interval(kids[1], text) if len(kids) == 3 else (0.0, None)
            return Until(formula(0), formula(len(kids) - 1), a, b)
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
    def _error(message: str, at: Tree | Token, text: str) -> SpecError:
        """A :class:`SpecError` at ``at``, looking inside parentheses for the offending part."""
        while isinstance(at, Tree) and at.data == "paren":
            at = at.children[0]
        pos = at if isinstance(at, Token) else at.meta
        return SpecError(message, text, pos.line, pos.column)
