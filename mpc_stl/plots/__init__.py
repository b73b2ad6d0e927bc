"""Figures: the scenario map (reused by every run plot) and the paper-like figures."""

from mpc_stl.plots.scenario import draw_map, scenario_figure

__all__ = ["draw_map", "scenario_figure"]
