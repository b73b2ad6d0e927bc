"""Error paths of the exact semantics that a mutation run of ``mpc_stl/stl/semantics.py``
found untested (docs/testing.md): the trace-size limit (nodes x samples, checked before
anything is allocated), the too-short message of a whole trace and of a batch, and the
values quoted in ``dt``'s messages."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mpc_stl.errors import SignalError, SpecError
from mpc_stl.stl import parse, semantics
from mpc_stl.stl.semantics import BatchRobustness, IncrementalRobustness, robustness, trace


def test_the_trace_size_limit_counts_nodes_times_samples(monkeypatch) -> None:
    monkeypatch.setattr(semantics, "MAX_TRACE_VALUES", 100)
    formula = parse("x > 0 and y > 0")
    assert formula.size == 7  # the and, two predicates and their two operands each
    signals = {"x": np.ones(14), "y": np.ones(14)}  # 98 values
    assert trace(formula, signals, dt=1.0).shape == (14,)
    signals = {"x": np.ones(15), "y": np.ones(15)}  # 105 values
    message = (
        "too much to evaluate: a formula of 7 nodes on 15 samples needs up to 105 values; the "
        "limit is 100 (shorten the signals or the formula)"
    )
    with pytest.raises(SignalError, match="^" + re.escape(message) + "$"):
        trace(formula, signals, dt=1.0)


def test_too_short_messages_of_a_trace_and_of_a_batch() -> None:
    message = (
        "signal too short: the formula needs 2 s after t = 0 s (3 samples), the signals cover "
        "1 s (2 samples)"
    )
    with pytest.raises(SignalError, match="^" + re.escape(message) + "$"):
        trace("eventually[0,2](x > 0)", {"x": np.zeros(2)}, dt=1.0)
    with pytest.raises(SignalError, match="^" + re.escape(message) + "$"):
        BatchRobustness("eventually[0,2](x > 0)", 1.0)({"x": np.zeros((4, 2))})


@pytest.mark.parametrize(
    ("dt", "message"),
    [
        ("a", "dt must be a positive number of seconds, got 'a'"),
        (-1, "dt must be a positive finite number of seconds, got -1"),
    ],
)
def test_bad_dt_messages_quote_the_value(dt, message: str) -> None:
    with pytest.raises(SignalError, match="^" + re.escape(message) + "$"):
        robustness("x > 0", {"x": np.zeros(2)}, dt=dt)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: robustness("x > 0", {"x": np.zeros(2)}, dt=1.0, semantics="space", k=2),
            "semantics 'space' takes no parameter k (allowed: none)",
        ),
        (
            lambda: robustness("x > 0", {"x": np.zeros(2)}, dt=1.0, semantics="varnai", nu=0),
            "nu must be a positive finite number, got 0",
        ),
        (
            lambda: robustness("x > 0 and y > z", {"b": np.zeros(2), "a": np.zeros(2)}, dt=1.0),
            "unknown signal(s) x, y, z; known signals: a, b",
        ),
        (lambda: robustness("x > 0", {}, dt=1.0), "unknown signal(s) x; known signals: none"),
        (lambda: robustness("1 > 0", {}, dt=1.0), "no signals given: the signal length is unknown"),
        (
            lambda: BatchRobustness("x > 0 and y > z", 1.0)(
                {"b": np.zeros((2, 3)), "a": np.zeros((2, 3))}
            ),
            "unknown signal(s) x, y, z; known signals: a, b",
        ),
        (
            lambda: BatchRobustness("x > 0", 1.0)({}),
            "unknown signal(s) x; known signals: none",
        ),
    ],
)
def test_whole_messages_of_bad_semantics_and_signals(call, message: str) -> None:
    with pytest.raises((SignalError, SpecError), match="^" + re.escape(message) + "$"):
        call()


def test_incremental_updates_take_lists_and_name_the_signal_in_every_error() -> None:
    """``IncrementalRobustness.update`` validates each changed signal as ``robustness`` does: a
    list is an array, and every message is whole and names the signal."""
    spec = "always[0,2](x > y)"
    incremental = IncrementalRobustness(spec, 1.0)
    with pytest.raises(
        SignalError, match=r"^IncrementalRobustness\.update needs an evaluate first$"
    ):
        incremental.update({"x": np.zeros(5)})
    signals = {"x": np.zeros(5), "y": np.ones(5)}
    incremental.evaluate(signals)
    x = [3.0, 2.5, 4.0, -1.0, 0.0]
    assert incremental.update({"x": x}) == robustness(spec, signals | {"x": np.array(x)}, 1.0)
    for values, message in [
        ([0.0, np.nan, 0.0, 0.0, 0.0], "signal 'y' has a non-finite value (nan) at index 1"),
        (["a"] * 5, "signal 'y' is not a numeric array"),
        (np.zeros((5, 1)), "signal 'y' has shape (5, 1); the evaluated signals have (5,)"),
    ]:
        with pytest.raises(SignalError, match="^" + re.escape(message) + "$"):
            incremental.update({"y": values})
