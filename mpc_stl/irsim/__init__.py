"""IR-SIM (the paper's simulator) as a second world: scenario export to IR-SIM world files,
IR-SIM worlds imported as scenarios, the closed loop stepped by IR-SIM, and a controller for a
user's own IR-SIM loop. ``docs/irsim.md`` describes the mapping and the measured agreement.

Only ``export`` and ``scenario`` (YAML files) work without IR-SIM; ``world`` and ``controller``
need the ``[irsim]`` extra (``pip install "mpc-stl[irsim]"``). ``load_irsim`` imports it once,
quietly and without changing the process's matplotlib backend.
"""

from __future__ import annotations

import contextlib
import io
from types import ModuleType

from mpc_stl.errors import DependencyError

INSTALL = 'pip install "mpc-stl[irsim]"  (or: pip install -e ".[irsim]" in a checkout)'
EGO = "ego"
"""The robot's name in an exported world file (obstacles keep their scenario ids)."""
SUBSTEPS = 20
"""IR-SIM integration steps per control step ``dt``: IR-SIM integrates with forward Euler, so
``step_time = dt / SUBSTEPS`` (docs/irsim.md has the measured deviation per choice)."""


def require(module: str, what: str) -> ModuleType:
    """Import an optional dependency of the ``[irsim]`` extra, or say how to install it."""
    try:
        if module != "irsim":
            return __import__(module)
        return load_irsim()
    except ImportError:
        raise DependencyError(
            f"{what} needs the '{module}' package; install it with: {INSTALL}"
        ) from None


def load_irsim() -> ModuleType:
    """``import irsim`` with its import-time side effects contained: IR-SIM tries interactive
    matplotlib backends and prints each failure; the caller's backend is restored."""
    import matplotlib

    backend = matplotlib.get_backend()
    with contextlib.redirect_stdout(io.StringIO()):
        import irsim
    if matplotlib.get_backend() != backend:
        matplotlib.use(backend)
    return irsim
