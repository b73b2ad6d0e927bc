"""The sample-indexed view of a formula tree that the symbolic encoders share.

Every distinct sub-formula gets one key (equal sub-formulas share it), every temporal node its
interval in samples, and every node its *reach*: how many samples after the evaluation time it
reads. ``value(node, i)`` memoises what a subclass's ``_build(node, i)`` makes of a node at
sample ``i`` (a CasADi expression, a MILP variable, ...), so each is built once.
"""

from __future__ import annotations

from mpc_stl.errors import SignalError
from mpc_stl.stl.ast import Always, Eventually, Formula, Release, Until
from mpc_stl.stl.semantics import to_steps


def interval_steps(
    node: Always | Eventually | Until | Release, dt: float
) -> tuple[int, int | None]:
    """The node's bounds in samples (SignalError naming the node if not multiples of dt)."""
    try:
        return to_steps(node.a, dt, "lower bound"), (
            None if node.b is None else to_steps(node.b, dt, "upper bound")
        )
    except SignalError as err:
        raise SignalError(f"{err} in {short(node)}") from None


def short(node: Formula, width: int = 60) -> str:
    """A node's text, cut to ``width`` characters, for error messages."""
    text = str(node)
    return text if len(text) <= width else text[: width - 3] + "..."


class SampleTree:
    """Keys, sample intervals and reach of a formula tree; memoised node values.

    Subclasses set ``self.n`` (the number of samples) and implement ``_build(node, i)``.
    """

    n: int

    def __init__(self, root: Formula, dt: float) -> None:
        self.dt = dt
        self._key: dict[int, int] = {}  # id(node) -> key shared by equal sub-formulas
        self._interval: dict[int, tuple[int, int | None]] = {}
        self._reach: dict[int, int] = {}
        self._memo: dict[tuple[int, int], object] = {}
        self._index(root, {})

    def _index(self, node: Formula, canon: dict[Formula, int]) -> None:
        if id(node) in self._key:
            return
        for child in node.children():
            self._index(child, canon)
        key = canon.setdefault(node, len(canon))
        self._key[id(node)] = key
        if key in self._reach:
            return
        reach = max((self._reach[self._key[id(c)]] for c in node.children()), default=0)
        if isinstance(node, Always | Eventually | Until | Release):
            a, b = interval_steps(node, self.dt)
            self._interval[key] = (a, b)
            reach += a if b is None else b
        self._reach[key] = reach

    def reach(self, node: Formula) -> int:
        """Samples after the evaluation time that ``node`` reads."""
        return self._reach[self._key[id(node)]]

    def _window(self, node: Formula, i: int) -> range:
        """The samples a temporal node evaluated at ``i`` reads its operand(s) on; unbounded
        windows end where the operands' own reach still fits in the signal."""
        a, b = self._interval[self._key[id(node)]]
        end = self.n - 1 - max(self.reach(c) for c in node.children()) if b is None else i + b
        return range(i + a, end + 1)

    def value(self, node: Formula, i: int):
        """The subclass's value of ``node`` at sample ``i``, built once."""
        key = (self._key[id(node)], i)
        if key not in self._memo:
            self._memo[key] = self._build(node, i)
        return self._memo[key]

    def _build(self, node: Formula, i: int):
        raise NotImplementedError
