"""The STL text parser: syntax, precedence, definitions, round trips and error messages."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_stl.errors import SpecError
from mpc_stl.stl import (
    Abs,
    Always,
    And,
    BinOp,
    Const,
    Eventually,
    Implies,
    Neg,
    Not,
    Or,
    Predicate,
    Until,
    Var,
    parse,
    robustness,
)

x, y, z = Var("x"), Var("y"), Var("z")
px, py, pz = x > 0.0, y > 0.0, z > 0.0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x > 0", px),
        ("x >= 1e-3", x >= 0.001),
        ("x < .5", x < 0.5),
        ("x <= 5.", x <= 5.0),
        ("x + 2 * y > -3", Predicate(BinOp("+", x, BinOp("*", Const(2.0), y)), ">", Const(-3.0))),
        ("x - y - z > 0", Predicate(BinOp("-", BinOp("-", x, y), z), ">", Const(0.0))),
        ("x / (y + 1) > 0", Predicate(BinOp("/", x, BinOp("+", y, Const(1.0))), ">", Const(0.0))),
        ("-x > abs(y - 1)", Predicate(Neg(x), ">", Abs(BinOp("-", y, Const(1.0))))),
        ("x > 0 or y > 0 and z > 0", Or((px, And((py, pz))))),
        ("not x > 0 and y > 0", And((Not(px), py))),
        ("x > 0 -> y > 0 -> z > 0", Implies(px, Implies(py, pz))),
        ("x > 0 or y > 0 implies z > 0", Implies(Or((px, py)), pz)),
        ("x > 0 and y > 0 and z > 0", And((px, py, pz))),
        ("(x > 0 and y > 0) and z > 0", And((And((px, py)), pz))),
        ("x > 0 until[1,2] y > 0 and z > 0", And((Until(px, py, 1.0, 2.0), pz))),
        ("always[0,5] x > 0 and y > 0", And((Always(px, 0.0, 5.0), py))),
        ("always[0:5](x > 0)", Always(px, 0.0, 5.0)),
        ("eventually[0.5,1.5](x > 0)", Eventually(px, 0.5, 1.5)),
        ("always(x > 0)", Always(px)),
        ("eventually x > 0", Eventually(px)),
        ("x > 0 until y > 0", Until(px, py)),
        ("always[0,2](eventually[1,3](x > 0))", Always(Eventually(px, 1.0, 3.0), 0.0, 2.0)),
        ("x > 0 # a comment\n  and y > 0", And((px, py))),
    ],
)
def test_parses(text: str, expected) -> None:
    assert parse(text) == expected


def test_aliases_equal_keywords() -> None:
    words = (
        "always[0,1](x > 0) and eventually(y > 0) or not (z > 0) implies (x > 0) until[0,2] (y > 0)"
    )
    symbols = "G[0,1](x > 0) & F(y > 0) | !(z > 0) -> (x > 0) U[0,2] (y > 0)"
    doubled = "G[0,1](x > 0) && F(y > 0) || !(z > 0) -> (x > 0) U[0:2] (y > 0)"
    assert parse(words) == parse(symbols) == parse(doubled)


def test_keywords_are_whole_words() -> None:
    assert parse("Gx > 0 and andy < 1 and x>0and y<1").signals == frozenset(
        {"Gx", "andy", "x", "y"}
    )


# --------------------------------------------------------------------------- definitions


def test_definitions_argument_text_and_formula() -> None:
    spec = parse(
        "always[0,2](safe and near)", {"safe": "x > 0 and y > 0", "near": Eventually(pz, 0, 1)}
    )
    assert spec == Always(And((And((px, py)), Eventually(pz, 0.0, 1.0))), 0.0, 2.0)


def test_definitions_in_text_any_order_and_expressions() -> None:
    text = """
        ok := close and x > 0   # uses a later definition
        close := dist < 1
        dist := abs(x - y)
        always[0,3](ok)
    """
    dist = Abs(BinOp("-", x, y))
    assert parse(text) == Always(And((dist < 1.0, px)), 0.0, 3.0)


@pytest.mark.parametrize(
    ("text", "definitions", "match"),
    [
        ("a := b and x > 0\nb := a or y > 0\na", None, "cyclic definitions: a -> b -> a"),
        ("a := a and x > 0\na", None, "cyclic definitions: a -> a"),
        ("a", {"a": "b", "b": "a"}, "cyclic definitions: a -> b -> a"),
        ("a := x > 0\na := y > 0\na", None, "'a' is already defined earlier"),
        ("a := x > 0\na", {"a": "y > 0"}, "'a' is already defined in the definitions argument"),
        ("a", {"a": "x > "}, "definition 'a': unexpected end of text"),
        ("a", {"and": "x > 0"}, "invalid definition name 'and'"),
        ("a", {"a b": "x > 0"}, "invalid definition name 'a b'"),
        ("a", {"1a": "x > 0"}, "invalid definition name '1a'"),
        ("a", {3: "x > 0"}, "invalid definition name 3: use letters, digits, '_'; no keyword$"),
        ("a", {"a": 3}, "definition 'a' must be text or a formula, got int$"),
        ("a := x > 0", None, "the text ends with a definition"),
        (
            "d := x + 1\nd",
            None,
            "expected a formula .*, found the arithmetic expression 'x \\+ 1.0'$",
        ),
    ],
)
def test_definition_errors(text, definitions, match) -> None:
    with pytest.raises(SpecError) as info:
        parse(text, definitions)
    assert re.match(match, info.value.reason), info.value.reason


# --------------------------------------------------------------------------- round trips

names = st.sampled_from(["x", "y", "car1_xlb"])
leaf = st.one_of(names.map(Var), st.floats(-1e3, 1e3, allow_nan=False).map(Const))
exprs = st.recursive(
    leaf,
    lambda e: st.one_of(
        st.builds(BinOp, st.sampled_from(["+", "-", "*", "/"]), e, e),
        st.builds(Neg, e.filter(lambda v: not isinstance(v, Const))),
        st.builds(Abs, e),
    ),
    max_leaves=4,
)
bounds = st.one_of(
    st.just((0.0, None)),
    st.tuples(st.sampled_from([0.0, 0.1, 1.0, 2.5]), st.sampled_from([0.0, 0.3, 4.0])).map(
        lambda p: (p[0], p[0] + p[1])
    ),
)
formulas = st.recursive(
    st.builds(Predicate, exprs, st.sampled_from(["<", "<=", ">", ">="]), exprs),
    lambda f: st.one_of(
        st.builds(Not, f),
        # a one-operand And prints as its operand, so round trips start at two
        st.lists(f, min_size=2, max_size=3).map(lambda c: And(tuple(c))),
        st.lists(f, min_size=2, max_size=3).map(lambda c: Or(tuple(c))),
        st.builds(Implies, f, f),
        st.builds(lambda c, b: Always(c, *b), f, bounds),
        st.builds(lambda c, b: Eventually(c, *b), f, bounds),
        st.builds(lambda a, c, b: Until(a, c, *b), f, f, bounds),
    ),
    max_leaves=6,
)


@settings(max_examples=200, deadline=None)
@given(formulas)
def test_str_parses_back_to_an_equal_formula(formula) -> None:
    assert parse(str(formula)) == formula


def test_release_prints_as_negated_until() -> None:
    release = Not(Until(px, py, 1.0, 2.0)).nnf()
    assert parse(str(release)).nnf() == release


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("text", "line", "column", "match"),
    [
        ("", 1, 1, "empty specification"),
        ("  \n ", 1, 1, "empty specification"),
        ("always[0,5](x > 0", 1, 18, "unexpected end of text; expected '\\)'"),
        ("(x > 0))", 1, 8, "unexpected '\\)'"),
        ("always[0,5(x > 0)", 1, 11, "unexpected '\\('"),
        ("always[5,0](x > 0)", 1, 7, "empty interval \\[5,0\\]"),
        ("always[-1,2](x > 0)", 1, 8, "interval bounds must be >= 0$"),
        ("always[1](x > 0)", 1, 7, "an interval needs two bounds"),
        ("x > ", 1, 5, "unexpected end of text; expected an operand"),
        ("x > 0 and", 1, 10, "unexpected end of text; expected an operand"),
        ("and x > 0", 1, 1, "unexpected 'and'"),
        ("x > 0 y > 0", 1, 7, "unexpected 'y'"),
        ("x > 0 xor y > 0", 1, 7, "unexpected 'xor'"),
        ("x ** 2 > 0", 1, 4, "unexpected '\\*'"),
        ("x @ 2 > 0", 1, 3, "unexpected character '@'"),
        ("1 < x < 2", 1, 7, "comparison chains are not supported"),
        ("x > 0 U y > 0 U z > 0", 1, 15, "chained 'until'"),
        ("x > 1.2.3", 1, 8, "unexpected '.3'"),
        ("x > 1e999", 1, 5, "number 1e999 is out of range$"),
        ("(x > 0) + 1 > 0", 1, 2, "expected an arithmetic expression, found the formula"),
        ("abs(x > 0) > 1", 1, 5, "expected an arithmetic expression"),
        ("x + 1", 1, 1, "expected a formula"),
        ("always[0,1](x)", 1, 13, "expected a formula"),
        ("x > 0 and\n  y +", 2, 6, "unexpected end of text"),
        ("x > 0 and\n  (y > 0))", 2, 10, "unexpected '\\)'"),
        ("G := x > 0\nG", 1, 3, "':=' defines a name"),
    ],
)
def test_malformed_text(text: str, line: int, column: int, match: str) -> None:
    with pytest.raises(SpecError) as info:
        parse(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert re.match(match, err.reason), err.reason  # the reason itself, from its first word
    assert (err.line, err.column) == (line, column)
    assert f"line {line}, column {column}" in str(err)
    assert str(err).splitlines()[-1] == "  " + " " * (column - 1) + "^"


def test_not_text() -> None:
    with pytest.raises(SpecError, match="must be text"):
        parse(42)  # type: ignore[arg-type]


def test_unbounded_interval_with_a_lower_bound_round_trips():
    import numpy as np

    from mpc_stl.stl import Always, Var

    formula = Always(Var("x") > 0, 1.0, None)
    assert parse(str(formula)) == formula
    x = np.array([-1.0, 2.0, 3.0, 1.0])
    assert robustness(formula, {"x": x}, dt=1.0) == 1.0
    assert robustness(parse("eventually[2,inf](x > 0)"), {"x": -x}, dt=1.0) == -1.0
    with pytest.raises(SpecError, match="lower bound"):
        parse("always[inf,inf](x > 0)")


# --------------------------------------------------------------------------- where errors point


def _error(text: str, definitions=None) -> SpecError:
    with pytest.raises(SpecError) as info:
        parse(text, definitions)
    return info.value


@pytest.mark.parametrize(
    ("text", "definitions", "where", "reason"),
    [
        # the second definition of a name, at its name
        ("a := x > 0\na := y > 0\na", None, (2, 1), "'a' is already defined earlier"),
        # a cycle at the reference that closes it, also when a finished definition comes first
        ("a := b and x > 0\nb := a or y > 0\na", None, (2, 6), "cyclic definitions: a -> b -> a"),
        ("c := x > 0\na := c and b\nb := a\na", None, (3, 6), "cyclic definitions: a -> b -> a"),
        # inside a definition given as text: the position is in that text
        (
            "a",
            {"a": "b := x > 0\nb"},
            (1, 1),
            "definition 'a' may not contain ':=' definitions",
        ),
        (
            "a",
            {"a": "(x > 0) + 1 > 0"},
            (1, 2),
            "expected an arithmetic expression, found the formula 'x > 0.0'",
        ),
        (
            "a := (x > 0) + 1 > 0\na",
            None,
            (1, 7),
            "expected an arithmetic expression, found the formula 'x > 0.0'",
        ),
        # interval errors of every operator
        (
            "x > 0 until[2,1] y > 0",
            None,
            (1, 12),
            "empty interval [2,1]: the upper bound is below the lower",
        ),
        ("always[0,1e999](x > 0)", None, (1, 10), "number 1e999 is out of range"),
        (
            "always[1](x > 0)",
            None,
            (1, 7),
            "an interval needs two bounds, [a,b] or [a:b]; omit it entirely for the rest of "
            "the signal",
        ),
        # what the parser expected, in words
        (
            "always",
            None,
            (1, 7),
            "unexpected end of text; expected an operand (a name, a number, '(', '-', 'abs', "
            "'not', 'always', ...) or an interval [a,b]",
        ),
        ("always[0,5 x", None, (1, 12), "unexpected 'x'; expected ',', ':' or ']'"),
        ("x > 0 until[", None, (1, 13), "unexpected end of text; expected '-', 'inf' or a number"),
        ("x > 0)", None, (1, 6), "unexpected ')'; expected end of text"),
        (
            "x > 0 ]",
            None,
            (1, 7),
            "unexpected ']'; expected an operator, ')' or the end of the text",
        ),
        (
            "x > 0 U y > 0 U z > 0",
            None,
            (1, 15),
            "chained 'until' is ambiguous: add parentheses, e.g. (a until b) until c",
        ),
    ],
)
def test_errors_point_at_the_culprit(text, definitions, where, reason) -> None:
    """The whole reason, the line and column, and the caret under the culprit in its own text."""
    err = _error(text, definitions)
    assert err.reason == reason
    assert (err.line, err.column) == where
    source = definitions["a"] if definitions else text
    line, column = where
    assert str(err).splitlines()[-2:] == [
        "  " + source.splitlines()[line - 1],
        "  " + " " * (column - 1) + "^",
    ]


def test_long_expressions_are_cut_in_messages() -> None:
    reason = _error("d := " + " + ".join(["x"] * 30) + "\nd").reason
    quoted = reason.split("found the arithmetic expression ")[1]
    assert quoted == "'" + ("x + " * 15)[:57] + "...'"
    assert len(quoted) == 60 + 2


def test_a_text_beyond_the_character_limit() -> None:
    from mpc_stl.validate import MAX_SPEC_CHARS

    reason = _error("x" * (MAX_SPEC_CHARS + 1)).reason
    assert reason == (
        f"specification too long: {MAX_SPEC_CHARS + 1} characters; the limit is {MAX_SPEC_CHARS}"
    )


@pytest.mark.parametrize(
    ("make", "column"),
    [
        (lambda n: "not " * n + "x > 0", 401),
        # parentheses and the ':=' line are no level of the formula
        (lambda n: "not (" * n + "x > 0" + ")" * n, 500),
        (lambda n: "a := " + "not " * n + "x > 0\na", 406),
    ],
)
def test_the_depth_limit_of_the_text(make, column) -> None:
    """98 nots around a comparison (depth 2) are the deepest formula; one more is refused,
    before any formula is built, at the first node beyond the limit."""
    parse(make(98))
    err = _error(make(99))
    assert err.reason == (
        "formula nested too deeply: more than 100 levels of operators and arithmetic here"
    )
    assert (err.line, err.column) == (1, column)


def test_the_depth_limit_with_definitions_expanded() -> None:
    """A text within the limit can exceed it once a definition is expanded: the error points
    at the node that does."""
    definitions = {"a": "not " * 50 + "x > 0"}
    parse("not " * 48 + "a", definitions)
    err = _error("x > 0 and\n" + "not " * 49 + "a", definitions)
    assert (err.line, err.column) == (2, 1)
    assert err.reason.startswith("formula nested too deeply: 'not' at depth 101")


def test_the_node_limit_of_the_text(monkeypatch) -> None:
    """The text's node count is checked before building (lowered here: at the real limit the
    character limit binds first)."""
    import mpc_stl.stl.parser as parser_module

    monkeypatch.setattr(parser_module, "MAX_FORMULA_NODES", 7)
    parse("x > 0 and y > 0")  # and, 2 x (comparison, name, number): 7 nodes
    err = _error("x > 0 and y > 1 and z > 2")
    assert err.reason == "formula too large: more than 7 nodes"
    assert (err.line, err.column) == (1, 1)


def test_shared_definitions_are_walked_once() -> None:
    """Forty definitions that each use the previous one twice: ordering them is linear (a walk
    that revisits shared definitions would take 2**40 steps), and the formula is refused by its
    size, counted with every use, when it is built."""
    definitions = {"d0": "x > 0"} | {f"d{i}": f"d{i - 1} and d{i - 1}" for i in range(1, 41)}
    err = _error("d40", definitions)
    assert err.reason.startswith("formula too large")


# --------------------------------------------------------------------------- python operators


def test_python_operators_build_the_same_trees_as_the_text() -> None:
    """``&``, ``|`` (flattened), ``~``, ``>>`` / ``implies`` and the arithmetic and comparison
    operators, numbers on either side, give the tree the parser gives for the same text."""
    assert (px & py) & pz == parse("x > 0 and y > 0 and z > 0")
    assert px & (py & pz) == And((px, py, pz))
    assert (px | py) | pz == parse("x > 0 or y > 0 or z > 0")
    assert ~px == Not(px) and (px >> py) == px.implies(py) == parse("x > 0 -> y > 0")
    assert (2 + x > 1) == parse("2 + x > 1")
    assert (2 * x <= 1) == parse("2 * x <= 1")
    assert (x / 2 >= 1) == parse("x / 2 >= 1")
    assert (x - 1 < y) == parse("x - 1 < y") and (1 - x > y) == parse("1 - x > y")
    assert Or([px, py]) == Or((px, py)) and And([px, py]) == And((px, py))  # lists: tuples
    assert (Const(2.0) * 3 + 1).is_constant() and not (x + 1).is_constant()
    for bad in ("1", True, None):
        with pytest.raises(TypeError, match="expected an expression or a number"):
            x + bad  # type: ignore[operator]


def test_negation_and_release_in_negation_normal_form() -> None:
    import numpy as np

    assert robustness("-x > 1", {"x": np.array([-3.0])}, 1.0) == 2.0
    release = Not(Until(Not(px), Not(py), 1.0, 2.0)).nnf()
    assert release.nnf() == release  # nnf of a release: its operands' nnf
    assert Not(release).nnf() == Until(Not(px).nnf(), Not(py).nnf(), 1.0, 2.0)
    assert Not(Not(release)).nnf() == release


def test_depth_errors_name_the_node_in_words() -> None:
    expr = x
    for _ in range(99):
        expr = Neg(expr)
    with pytest.raises(SpecError) as info:
        Neg(expr)
    assert str(info.value).startswith("formula nested too deeply: unary minus at depth 101")
    with pytest.raises(SpecError, match=r"^formula nested too deeply: arithmetic at depth 101"):
        BinOp("+", expr, x)


@pytest.mark.parametrize(
    ("build", "error", "message"),
    [
        (lambda: Var(""), SpecError, "a signal name must be a non-empty string, got ''"),
        (lambda: Var(3), SpecError, "a signal name must be a non-empty string, got 3"),
        (lambda: BinOp("^", x, x), ValueError, "unknown arithmetic operator '^'"),
        (lambda: Predicate(x, "!=", x), ValueError, "unknown comparison '!='"),
        (lambda: BinOp("+", px, x), SpecError, "expected an arithmetic expression, got Predicate"),
        (lambda: Not(x), SpecError, "expected an STL formula, got Var"),
        (
            lambda: Always(px, math.inf, None),
            SpecError,
            "interval lower bound must be a finite number >= 0, got inf",
        ),
        (
            lambda: Eventually(px, 0.0, math.inf),
            SpecError,
            "interval [0.0, inf] must have upper bound >= lower bound",
        ),
        (
            lambda: Always(px, 2.0, 1.0),
            SpecError,
            "interval [2.0, 1.0] must have upper bound >= lower bound",
        ),
        (
            lambda: Until(px, py, 2.0, 1.0),
            SpecError,
            "interval [2.0, 1.0] must have upper bound >= lower bound",
        ),
    ],
)
def test_formula_nodes_check_their_parts(build, error, message) -> None:
    with pytest.raises(error) as info:
        build()
    assert str(info.value) == message


def test_sizes_count_every_node_and_negative_constants_print_in_parentheses() -> None:
    assert (px.size, And((px, py)).size, Always(px & py, 0.0, 1.0).size) == (3, 7, 8)
    assert (str(Const(-1.0)), str(Const(1.0))) == ("(-1.0)", "1.0")
    assert parse(str(x - Const(-1.0) > 0)) == (x - Const(-1.0) > 0)
