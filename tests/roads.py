"""The straight test road that the receding loop's tests drive on: a unicycle ego from the
origin along the x axis to a goal slot at the road's end, with the obstacles, sensor and spec
each test chooses. One text, so that the tests differ only where they mean to."""

from __future__ import annotations

from pathlib import Path

import scenarios

_TEMPLATE = """
name = "{name}"
description = "{description}"

[timing]
duration = {duration}
dt = 0.1
cycles = {cycles}

[sensor]
{sensor}

{extra}

[map]
bounds = {{ xmin = -5.0, xmax = {end}, ymin = -{half_width}, ymax = {half_width} }}

{lane}[regions.end]
kind = "slot"
box = {{ xmin = {slot}, xmax = {end}, ymin = -2.0, ymax = 2.0 }}

[ego]
length = 4.2
width = 1.8
start = {{ x = 0.0, y = 0.0, heading_deg = 0.0 }}
goal = {{ x = {goal}, y = 0.0, heading_deg = 0.0 }}
goal_region = "end"
v = [0.0, 4.0]
omega = [-1.0, 1.0]
accel = [-3.0, 2.0]
omega_rate = [-2.0, 2.0]

{obstacles}

[spec]
formula = "{spec}"

[demonstrator]
starts = [{{ x = 0.0, y = 0.0, heading_deg = 0.0 }}]
via = {via}
arrival_time = {arrival}
"""

_LANE = """[regions.road]
kind = "lane"
box = {{ xmin = -5.0, xmax = {end}, ymin = -2.0, ymax = 2.0 }}

"""


def road(
    folder: Path,
    *,
    name: str,
    duration: float,
    cycles: int,
    sensor: str,
    end: float,
    half_width: float,
    slot: float,
    goal: float,
    obstacles: str,
    spec: str,
    via: list[list[float]],
    arrival: float,
    lane: bool = True,
    description: str = "",
    extra: str = "",
):
    """The road scenario (loaded) written to ``folder / NAME.toml``: the map spans x from -5 to
    ``end`` and y within ``half_width``, the goal slot x from ``slot`` to ``end`` (4 m wide),
    with a 4 m ``lane`` the whole length when asked; ``sensor`` holds the ``[sensor]`` keys and
    ``extra`` any further tables."""
    lane_text = _LANE.format(end=end) if lane else ""
    text = _TEMPLATE.format(
        name=name,
        description=description,
        duration=duration,
        cycles=cycles,
        sensor=sensor,
        extra=extra,
        end=end,
        half_width=half_width,
        lane=lane_text,
        slot=slot,
        goal=goal,
        obstacles=obstacles,
        spec=spec,
        via=via,
        arrival=arrival,
    )
    path = Path(folder) / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return scenarios.load(path)
