"""A stop request (SIGINT / SIGTERM) that survives code which swallows exceptions.

The CLI's signal handler raises at whichever Python line runs next. During an NLP solve that is
CasADi's iteration callback, inside the solver's C code, where CasADi turns the exception into a
callback failure and the solve goes on. So the handler also records the request here; the solver
back-end stops the solver at its next iteration and re-raises the request when the call returns.
"""

from __future__ import annotations

_pending: list[BaseException] = []


def request(stop: BaseException) -> None:
    """Record a stop request (called by a signal handler before it raises ``stop``)."""
    _pending.append(stop)


def pending() -> bool:
    """A stop was requested and not yet cleared."""
    return bool(_pending)


def check() -> None:
    """Raise the first recorded stop request, if any."""
    if _pending:
        raise _pending[0]


def clear() -> None:
    """Forget recorded requests (when the command that handles them ends)."""
    _pending.clear()
