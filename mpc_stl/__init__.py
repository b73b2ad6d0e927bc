"""mpc-stl: trajectory planning under Signal Temporal Logic, learned from demonstrations."""

from mpc_stl.dynamics import DoubleIntegrator, Dynamics, Unicycle, double_integrator, unicycle
from mpc_stl.errors import (
    DataError,
    MpcStlError,
    ProblemError,
    ScenarioError,
    SignalError,
    SpecError,
)
from mpc_stl.milp import MILPProblem
from mpc_stl.problem import Problem, Solution

__all__ = [
    "DataError",
    "DoubleIntegrator",
    "Dynamics",
    "MILPProblem",
    "MpcStlError",
    "Problem",
    "ProblemError",
    "ScenarioError",
    "SignalError",
    "Solution",
    "SpecError",
    "Unicycle",
    "double_integrator",
    "unicycle",
]
__version__ = "0.1.0"
