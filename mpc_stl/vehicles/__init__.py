"""Vehicle models: everything vehicle-specific in one object per model (see ``base``).

``MODELS`` maps each ``[ego] model = ...`` name to its class; adding a model is one module
here plus one entry below (docs/architecture.md).
"""

from mpc_stl.vehicles.base import DISC_SIGNALS, InputLimits, Parameter, VehicleModel
from mpc_stl.vehicles.bicycle import BicycleModel
from mpc_stl.vehicles.unicycle import UnicycleModel

MODELS: dict[str, type[VehicleModel]] = {
    UnicycleModel.name: UnicycleModel,
    BicycleModel.name: BicycleModel,
}
DEFAULT_MODEL = UnicycleModel.name

__all__ = [
    "DEFAULT_MODEL",
    "DISC_SIGNALS",
    "MODELS",
    "BicycleModel",
    "InputLimits",
    "Parameter",
    "UnicycleModel",
    "VehicleModel",
]
