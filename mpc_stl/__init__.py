"""mpc-stl: trajectory planning under Signal Temporal Logic, learned from demonstrations."""

from mpc_stl.dynamics import DoubleIntegrator, Dynamics, Unicycle
from mpc_stl.errors import (
    DataError,
    MpcStlError,
    ProblemError,
    ScenarioError,
    SignalError,
    SpecError,
)

__all__ = [
    "DataError",
    "DoubleIntegrator",
    "Dynamics",
    "MpcStlError",
    "ProblemError",
    "ScenarioError",
    "SignalError",
    "SpecError",
    "Unicycle",
]
__version__ = "0.1.0"
