"""Scenario files (TOML): map, ego, obstacles with true motion, lights, spec, demonstrator.

``names()`` lists the built-in scenarios, ``load(name_or_path)`` returns a validated
``Scenario``; the format is documented in ``docs/scenarios.md``.
"""

from scenarios.loader import load, names
from scenarios.model import Ego, Light, Obstacle, Scenario

__all__ = ["Ego", "Light", "Obstacle", "Scenario", "load", "names"]
