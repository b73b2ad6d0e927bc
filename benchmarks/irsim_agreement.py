"""IR-SIM's kinematics against the vehicle models': the same inputs through both worlds.

For every built-in scenario and the bicycle example, the demonstrator's first drive (inputs that
turn, brake and stop) runs open loop through ``World`` (RK4 of the model) and ``IrsimWorld``
(IR-SIM's forward Euler at ``dt / substeps``). Printed per substep count: the largest one-step
gap (IR-SIM's step from its own previous state against the model's step from that state), the
largest accumulated position and heading gaps over the task, and the final position gap.
Needs the ``[irsim]`` extra. Run: ``python benchmarks/irsim_agreement.py`` (docs/irsim.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import scenarios
from mpc_stl.irsim.world import IrsimWorld
from mpc_stl.world import World

SOURCES = [
    *scenarios.names(),
    str(Path(__file__).resolve().parents[1] / "docs" / "examples" / "valet-a-bicycle.toml"),
]
SUBSTEPS = (1, 2, 5, 10, 20, 40)


def measure(source: str, substeps: int) -> tuple[float, float, float, float]:
    """(one-step gap m, largest gap m, largest heading gap rad, final gap m)."""
    scenario = scenarios.load(source)
    vehicle = scenario.ego.vehicle
    inputs = scenario.demonstrations(seed=0)[0][:-1, 3:]
    builtin, ir = World(scenario), IrsimWorld(scenario, substeps=substeps)
    local = 0.0
    for u in inputs:
        before = ir.ego_state
        builtin.step(u)
        ir.step(u)
        predicted = vehicle.dynamics.next_state(before, ir.inputs[-1])
        local = max(local, float(np.hypot(*(predicted[:2] - ir.ego_state[:2]))))
    ir.finish()
    gap = np.hypot(*(builtin.states[:, :2] - ir.states[:, :2]).T)
    heading = np.abs((builtin.states[:, 2] - ir.states[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    return local, float(gap.max()), float(heading.max()), float(gap[-1])


def main() -> None:
    print(
        "scenario             model     substeps  one-step gap  largest gap  heading gap  final gap"
    )
    for source in SOURCES:
        name = Path(source).stem
        model = scenarios.load(source).ego.vehicle.name
        for n in SUBSTEPS:
            local, worst, heading, final = measure(source, n)
            print(
                f"{name:<20} {model:<9} {n:>8}  {local * 100:>9.3f} cm  {worst * 100:>8.3f} cm"
                f"  {heading:>8.2e} rad  {final * 100:>6.3f} cm"
            )


if __name__ == "__main__":
    main()
