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
            before, after = self.excerpt()
            caret = " " * len(before) + "^"
            message = f"line {line}, column {column}: {message}\n  {before}{after}\n  {caret}"
        super().__init__(message)

    def excerpt(self, width: int = 40) -> tuple[str, str]:
        """The error's source line split at the column, each side cut to ``width`` characters
        (``...`` marks a cut), so a message stays short whatever the length of the line."""
        lines = self.text.splitlines()
        source = lines[self.line - 1] if 0 < self.line <= len(lines) else ""
        cut = max(self.column - 1, 0)
        before, after = source[:cut], source[cut:]
        if len(before) > width:
            before = "..." + before[-width:]
        if len(after) > width:
            after = after[:width] + "..."
        return before, after


class SignalError(MpcStlError):
    """Signals that do not fit a formula: unknown names, NaN, too short, bad sampling."""


class ScenarioError(MpcStlError):
    """A scenario file that cannot be loaded or fails validation (names file and key/line)."""


class ProblemError(MpcStlError):
    """An optimisation problem set up wrongly: shapes, bounds, horizons, solver names."""


class DataError(MpcStlError):
    """A data file (CSV, saved model) that cannot be read as expected."""


class DependencyError(MpcStlError):
    """An optional extra that a command needs is not installed (says how to install it)."""
