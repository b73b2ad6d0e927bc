"""tools/mutation.py's selection: which mutmut names its patterns pick and which tests own a file
(the tool itself runs for hours, outside the suite; a wrong pattern would silently test nothing
or everything)."""

from __future__ import annotations

from fnmatch import fnmatchcase

import pytest

from tests.scripts import load

tool = load("tools/mutation.py")

NAMES = [
    "mpc_stl.planners.nlp.x\u01c1NLPPlanner\u01c1plan__mutmut_1",
    "mpc_stl.planners.nlp.x\u01c1NLPPlanner\u01c1plan__mutmut_12",
    "mpc_stl.planners.nlp.x\u01c1NLPPlanner\u01c1plan__mutmut_20",
    "mpc_stl.planners.nlp.x\u01c1NLPPlanner\u01c1_plan_x__mutmut_1",
    "mpc_stl.problem.costs.x_tracking__mutmut_3",
    "mpc_stl.problem.costs.x_tracking_more__mutmut_3",
    "mpc_stl.problem.costs.x_effort__mutmut_11",
]


def _picked(patterns: list[str]) -> list[str]:
    return [name for name in NAMES if any(fnmatchcase(name, p) for p in patterns)]


def test_the_selection_picks_functions_and_last_digits() -> None:
    assert tool.selection(10) == []  # everything: mutmut's default
    assert _picked(tool.selection(1)) == [NAMES[0], NAMES[3], NAMES[6]]
    assert _picked(tool.selection(2)) == [NAMES[0], NAMES[1], NAMES[3], NAMES[6]]
    assert _picked(tool.selection(10, ["NLPPlanner.plan"])) == NAMES[:3]
    assert _picked(tool.selection(1, ["NLPPlanner.plan", "tracking"])) == [NAMES[0]]
    assert _picked(tool.selection(3, ["tracking"])) == [NAMES[4]]


def test_a_file_of_a_listed_package_gets_the_package_tests() -> None:
    assert tool.owner("mpc_stl/problem/costs.py") == "mpc_stl/problem/*"
    assert tool.owner("mpc_stl/verify.py") == "mpc_stl/verify.py"
    for unknown in ("mpc_stl/problem/nothing.py", "mpc_stl/world.py", "mpc_stl/problem"):
        with pytest.raises(ValueError, match=f"no test files are listed for '{unknown}'"):
            tool.owner(unknown)
