"""Running estimates of how long a step of work takes, for stops that must not come late."""

from __future__ import annotations


def decayed_max(kept: float | None, measured: float) -> float:
    """The estimate after a new measurement: a longer one is kept, a shorter one halves the
    estimate (so one slow outlier fades instead of reserving its time for good); ``None``: no
    estimate yet."""
    return measured if kept is None else max(0.5 * kept, measured)
