"""The one exception of the ``hsmm`` package (kept free of any ``mpc_stl`` import)."""

from __future__ import annotations


class HSMMError(ValueError):
    """Bad input to the HSMM: demonstrations, parameters, timing knobs or a saved model file."""
