"""The STL trajectory optimisation problem (see :mod:`mpc_stl.problem.core` for its parts)."""

from mpc_stl.problem.core import Problem
from mpc_stl.problem.definition import as_bounds, as_vector
from mpc_stl.problem.limits import ArcLengthLimit
from mpc_stl.problem.solution import Solution
from mpc_stl.problem.transcription import ENCODINGS

__all__ = ["ENCODINGS", "ArcLengthLimit", "Problem", "Solution", "as_bounds", "as_vector"]
