"""The exception hierarchy: every bad input raises one of these, with where and what.

All of them are ``ValueError`` subclasses, so plain ``except ValueError`` works too. The CLI
turns any ``MpcStlError`` into one line on stderr and exit status 2.
"""

from __future__ import annotations


class MpcStlError(ValueError):
    """Base class of every error this project raises for bad input or impossible options."""


class SpecError(MpcStlError):
    """A malformed STL specification text (carries line, column and a caret excerpt)."""

    def __init__(self, message: str, text: str = "", line: int = 0, column: int = 0) -> None:
        self.text = text
        self.line = line
        self.column = column
        self.reason = message
        if line:
            source_line = text.splitlines()[line - 1] if text.splitlines() else ""
            caret = " " * max(column - 1, 0) + "^"
            message = f"line {line}, column {column}: {message}\n  {source_line}\n  {caret}"
        super().__init__(message)


class SignalError(MpcStlError):
    """Signals that do not fit a formula: unknown names, NaN, too short, bad sampling."""


class ScenarioError(MpcStlError):
    """A scenario file that cannot be loaded or fails validation (names file and key/line)."""


class ProblemError(MpcStlError):
    """An optimisation problem set up wrongly: shapes, bounds, horizons, solver names."""


class DataError(MpcStlError):
    """A data file (CSV, saved model) that cannot be read as expected."""
