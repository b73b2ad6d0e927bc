"""Example STL planning problems: stlpy's five benchmarks and seeded random ones.

Measuring a solver needs problems whose answer is known. This module gives

- the five benchmark scenarios of stlpy (Kurtz & Lin 2022) in this project's text syntax, with
  stlpy's default geometry and the initial states of stlpy's own examples: ``reach_avoid``,
  ``either_or``, ``narrow_passage``, ``random_multitarget`` (stlpy's random geometry reproduced
  from the seed) and ``door_puzzle``;
- ``random_problem(seed, kind, horizon)``: seeded random double-integrator problems
  (reach-avoid with several box obstacles, either-or targets with dwell, tight input bounds);
- ``certify(example)``: the globally best robustness by the exact MILP (``mpc_stl.milp``), so a
  solver's answer can be judged against the optimum.

Every factory returns an ``Example`` (spec text, x0, horizon, bounds); ``Example.problem()``
builds the ready ``mpc_stl.Problem`` and ``Example.milp()`` the ``MILPProblem`` of the same task.
The benchmarks use stlpy's published parameters: ``DoubleIntegrator(2, dt=1)``, inputs in
[-2, 2], ``Q = 0.1 diag(0, 0, 1, 1)``, ``R = 0.1 I``, no input-rate cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mpc_stl.dynamics import DoubleIntegrator, Dynamics
from mpc_stl.errors import ProblemError
from mpc_stl.milp import MILPProblem
from mpc_stl.problem import Problem, Solution

Box = tuple[float, float, float, float]  # (xmin, xmax, ymin, ymax), stlpy's order

KINDS = ("reach-avoid", "either-or", "tight-inputs")
HORIZONS = range(10, 41)  # the random problems' horizons, in steps of 1 s
WORKSPACE = 10.0  # the random problems live in [0, 10]^2

_Q = 0.1 * np.diag([0.0, 0.0, 1.0, 1.0])
_R = 0.1 * np.eye(2)
_S = np.zeros((2, 2))
_U_MAX = 2.0


@dataclass(frozen=True)
class Example:
    """One planning task for a 2-D double integrator (states ``x, y, vx, vy``, dt = 1 s).

    ``spec`` is STL text (named regions as ``name := ...`` definitions), ``x_bounds`` may be
    None (no state constraints). ``stlpy`` names the equivalent stlpy benchmark, ``(class
    name, constructor arguments)``, for cross-checks against stlpy's own formula; None for the
    random problems.
    """

    name: str
    spec: str
    x0: np.ndarray
    horizon: int
    u_bounds: tuple[np.ndarray, np.ndarray]
    x_bounds: tuple[np.ndarray, np.ndarray] | None = None
    stlpy: tuple[str, tuple] | None = field(default=None, compare=False)

    @property
    def dynamics(self) -> Dynamics:
        return DoubleIntegrator(2, dt=1.0)

    def problem(self, **options) -> Problem:
        """The NLP of this task with the benchmark costs; ``options`` go to ``Problem``
        (``margin=np.inf`` for the best robustness instead of the default saturation)."""
        return self._build(Problem, {"Q": _Q, "R": _R, "S": _S} | options)

    def milp(self, **options) -> MILPProblem:
        """The exact MILP of this task; ``options`` go to ``MILPProblem`` (e.g. time_limit)."""
        return self._build(MILPProblem, options)

    def _build(self, kind: type, options: dict):
        """``kind`` (the NLP or the MILP) of this task with ``options``."""
        return kind(
            self.dynamics,
            self.spec,
            self.x0,
            self.horizon,
            u_bounds=self.u_bounds,
            x_bounds=self.x_bounds,
            **options,
        )


@dataclass(frozen=True)
class Certificate:
    """The MILP's verdict on an example: ``optimum`` is the best exact robustness when
    ``proven``, else that of the best incumbent (NaN without one)."""

    optimum: float
    proven: bool
    status: str
    solve_time: float
    solution: Solution = field(repr=False)

    @property
    def positive(self) -> bool:
        """The MILP proves the optimum and it is > 0: the task is satisfiable, optimum known."""
        return self.proven and self.optimum > 0


def certify(example: Example, time_limit: float = 60.0) -> Certificate:
    """Solve the example's exact MILP (HiGHS) within ``time_limit`` seconds."""
    sol = example.milp(time_limit=time_limit).solve()
    return Certificate(sol.robustness, sol.success, sol.status, sol.solve_time, sol)


# ---------------------------------------------------------------------- spec text helpers
def _num(value: float) -> str:
    """A number as text that parses back to the same float."""
    return repr(float(value))


def _box(box: Box) -> str:
    xmin, xmax, ymin, ymax = (_num(v) for v in box)
    return f"x > {xmin} and x < {xmax} and y > {ymin} and y < {ymax}"


def _definitions(regions: dict[str, Box]) -> str:
    return "".join(f"{name} := {_box(box)}\n" for name, box in regions.items())


def _all(terms: list[str]) -> str:
    return " and ".join(f"({t})" for t in terms)


def _any(terms: list[str]) -> str:
    return " or ".join(f"({t})" for t in terms)


def _horizon(value: object, name: str = "T", low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ProblemError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _state(x0: object) -> np.ndarray:
    arr = np.asarray(x0, dtype=float)
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ProblemError(f"x0 must be 4 finite numbers (x, y, vx, vy), got {x0!r}")
    return arr


def _benchmark(name: str, spec: str, x0, horizon: int, stlpy: tuple[str, tuple]) -> Example:
    bounds = (np.full(2, -_U_MAX), np.full(2, _U_MAX))
    return Example(name, spec, _state(x0), horizon, bounds, None, stlpy)


# ---------------------------------------------------------------------- stlpy's benchmarks
def reach_avoid(
    T: int = 15,
    x0=(1.0, 2.0, 0.0, 0.0),
    goal: Box = (7, 8, 8, 9),
    obstacle: Box = (3, 5, 4, 6),
) -> Example:
    """stlpy's ``ReachAvoid``: ``G[0,T] not obstacle and F[0,T] goal``."""
    T = _horizon(T)
    spec = _definitions({"goal": goal, "obstacle": obstacle})
    spec += f"always[0,{T}](not obstacle) and eventually[0,{T}](goal)"
    return _benchmark("ReachAvoid", spec, x0, T, ("ReachAvoid", (goal, obstacle, T)))


def either_or(
    T: int = 20,
    dwell: int = 5,
    x0=(2.0, 2.0, 0.0, 0.0),
    goal: Box = (7, 8, 8, 9),
    target_one: Box = (1, 2, 6, 7),
    target_two: Box = (7, 8, 4.5, 5.5),
    obstacle: Box = (3, 5, 4, 6),
) -> Example:
    """stlpy's ``EitherOr``: stay ``dwell`` steps in one of two targets, reach the goal, avoid
    the obstacle: ``F[0,T-dwell](G[0,dwell] T1 or G[0,dwell] T2) and G[0,T] not O and F[0,T] G``.
    """
    T = _horizon(T)
    dwell = _horizon(dwell, "dwell", low=0)
    if dwell > T:
        raise ProblemError(f"dwell ({dwell}) must not exceed T ({T})")
    regions = {"goal": goal, "target_one": target_one, "target_two": target_two}
    spec = _definitions(regions | {"obstacle": obstacle})
    spec += _all(
        [
            f"eventually[0,{T - dwell}](always[0,{dwell}](target_one) or "
            f"always[0,{dwell}](target_two))",
            f"always[0,{T}](not obstacle)",
            f"eventually[0,{T}](goal)",
        ]
    )
    args = (goal, target_one, target_two, obstacle, T, dwell)
    return _benchmark("EitherOr", spec, x0, T, ("EitherOr", args))


NARROW_PASSAGE_OBSTACLES: tuple[Box, ...] = (
    (2, 5, 4, 6),
    (5.5, 9, 3.8, 5.7),
    (4.6, 8, 0.5, 3.5),
    (2.2, 4.4, 6.4, 11),
)
NARROW_PASSAGE_GOALS: tuple[Box, ...] = ((7, 8, 8, 9), (9.5, 10.5, 1.5, 2.5))


def narrow_passage(T: int = 25, x0=(3.0, 3.6, 0.0, 0.0)) -> Example:
    """stlpy's ``NarrowPassage``: reach one of two goals between four obstacles (stlpy's fixed
    geometry): ``F[0,T](G1 or G2) and G[0,T](and_i not O_i)``."""
    T = _horizon(T)
    goals = {f"goal{i + 1}": b for i, b in enumerate(NARROW_PASSAGE_GOALS)}
    obstacles = {f"obstacle{i + 1}": b for i, b in enumerate(NARROW_PASSAGE_OBSTACLES)}
    spec = _definitions(goals | obstacles)
    spec += (
        f"eventually[0,{T}]({_any(list(goals))}) and "
        f"always[0,{T}]({_all([f'not {o}' for o in obstacles])})"
    )
    return _benchmark("NarrowPassage", spec, x0, T, ("NarrowPassage", (T,)))


def multitarget_geometry(
    num_obstacles: int, num_groups: int, targets_per_group: int, seed: int
) -> tuple[list[Box], list[list[Box]]]:
    """stlpy's ``RandomMultitarget`` geometry for ``seed``: 2 x 2 obstacles and 1 x 1 targets
    with lower-left corners uniform in [0, 9]^2, drawn in stlpy's order from numpy's legacy
    generator (what ``np.random.seed(seed)`` seeds), so the boxes are stlpy's to the bit."""
    rng = np.random.RandomState(seed)
    obstacles = []
    for _ in range(num_obstacles):
        x, y = rng.uniform(0, 9), rng.uniform(0, 9)
        obstacles.append((x, x + 2, y, y + 2))
    targets = []
    for _ in range(num_groups):
        group = []
        for _ in range(targets_per_group):
            x, y = rng.uniform(0, 9), rng.uniform(0, 9)
            group.append((x, x + 1, y, y + 1))
        targets.append(group)
    return obstacles, targets


def random_multitarget(
    T: int = 25,
    num_obstacles: int = 1,
    num_groups: int = 5,
    targets_per_group: int = 2,
    seed: int = 0,
    x0=(5.0, 2.0, 0.0, 0.0),
) -> Example:
    """stlpy's ``RandomMultitarget``: visit one target of every group, avoid the obstacles:
    ``G[0,T](and_k not O_k) and and_i F[0,T](or_j T_ij)``."""
    T = _horizon(T)
    num_obstacles = _horizon(num_obstacles, "num_obstacles")
    num_groups = _horizon(num_groups, "num_groups")
    targets_per_group = _horizon(targets_per_group, "targets_per_group")
    seed = _horizon(seed, "seed", low=0)
    obstacles, targets = multitarget_geometry(num_obstacles, num_groups, targets_per_group, seed)
    regions = {f"obstacle{k + 1}": b for k, b in enumerate(obstacles)}
    for i, group in enumerate(targets):
        regions |= {f"target{i + 1}_{j + 1}": b for j, b in enumerate(group)}
    terms = [f"always[0,{T}]({_all([f'not obstacle{k + 1}' for k in range(num_obstacles)])})"]
    for i, group in enumerate(targets):
        names = [f"target{i + 1}_{j + 1}" for j in range(len(group))]
        terms.append(f"eventually[0,{T}]({_any(names)})")
    args = (num_obstacles, num_groups, targets_per_group, T, seed)
    return _benchmark(
        "RandomMultitarget", _definitions(regions) + _all(terms), x0, T, ("RandomMultitarget", args)
    )


DOOR_PUZZLE_GOAL: Box = (14.1, 14.9, 4.1, 5.9)
DOOR_PUZZLE_OBSTACLES: tuple[Box, ...] = (
    (8, 15.01, -0.01, 4),
    (8, 15.01, 6, 10.01),
    (3.5, 5, -0.01, 2.5),
    (-0.01, 2.5, 4, 6),
    (3.5, 5, 7.5, 10.01),
)
DOOR_PUZZLE_DOORS: tuple[Box, ...] = (
    (12.8, 14, 3.99, 6.01),
    (11.5, 12.7, 3.99, 6.01),
    (10.2, 11.4, 3.99, 6.01),
    (8.9, 10.1, 3.99, 6.01),
)
DOOR_PUZZLE_KEYS: tuple[Box, ...] = ((1, 2, 1, 2), (1, 2, 8, 9), (6, 7, 8, 9), (6, 7, 1, 2))


def door_puzzle(T: int = 25, N: int = 1, x0=(6.0, 1.0, 0.0, 0.0)) -> Example:
    """stlpy's ``DoorPuzzle`` with ``N`` key-door pairs (1..4): avoid five obstacles, keep out
    of door i until key i is visited, reach the goal:
    ``G[0,T](and_j not O_j) and and_i (not D_i U[0,T] K_i) and F[0,T] goal``."""
    T = _horizon(T)
    N = _horizon(N, "N")
    if len(DOOR_PUZZLE_DOORS) < N:
        raise ProblemError(f"N must be between 1 and {len(DOOR_PUZZLE_DOORS)}, got {N}")
    regions = {"goal": DOOR_PUZZLE_GOAL}
    regions |= {f"obstacle{j + 1}": b for j, b in enumerate(DOOR_PUZZLE_OBSTACLES)}
    regions |= {f"door{i + 1}": DOOR_PUZZLE_DOORS[i] for i in range(N)}
    regions |= {f"key{i + 1}": DOOR_PUZZLE_KEYS[i] for i in range(N)}
    avoid = _all([f"not obstacle{j + 1}" for j in range(len(DOOR_PUZZLE_OBSTACLES))])
    terms = [f"always[0,{T}]({avoid})"]
    terms += [f"(not door{i + 1}) until[0,{T}] (key{i + 1})" for i in range(N)]
    terms.append(f"eventually[0,{T}](goal)")
    return _benchmark(
        "DoorPuzzle", _definitions(regions) + _all(terms), x0, T, ("DoorPuzzle", (T, N))
    )


def stlpy_benchmarks() -> list[Example]:
    """The five stlpy benchmarks with the parameters of the project's comparisons."""
    return [reach_avoid(), either_or(), narrow_passage(), random_multitarget(), door_puzzle()]


# ---------------------------------------------------------------------- random problems
def _random_box(rng: np.random.Generator, centre: np.ndarray, low: float, high: float) -> Box:
    w, h = rng.uniform(low, high, size=2)
    return (centre[0] - w / 2, centre[0] + w / 2, centre[1] - h / 2, centre[1] + h / 2)


def _distance(box: Box, point: np.ndarray) -> float:
    """Distance from a point to a box (0 inside)."""
    dx = max(box[0] - point[0], 0.0, point[0] - box[1])
    dy = max(box[2] - point[1], 0.0, point[1] - box[3])
    return math.hypot(dx, dy)


def _apart(a: Box, b: Box, gap: float) -> bool:
    """The boxes are at least ``gap`` apart along some axis."""
    return a[0] > b[1] + gap or b[0] > a[1] + gap or a[2] > b[3] + gap or b[2] > a[3] + gap


def _obstacles(rng, start, goal, keep_clear: list[Box], count: int) -> list[Box]:
    """``count`` boxes near the segment start -> goal, clear of ``start`` and ``keep_clear``."""
    direction = goal - start
    normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    boxes: list[Box] = []
    while len(boxes) < count:
        centre = start + rng.uniform(0.3, 0.7) * direction + rng.uniform(-1.5, 1.5) * normal
        box = _random_box(rng, centre, 1.0, 2.5)
        if _distance(box, start) > 0.5 and all(_apart(box, k, 0.3) for k in keep_clear):
            boxes.append(box)
    return boxes


def random_problem(seed: int, kind: str, horizon: int) -> Example:
    """A seeded random 2-D double-integrator task in the 10 x 10 m workspace (dt = 1 s).

    The geometry depends on ``seed`` and ``kind`` only; ``horizon`` (10..40 steps) scales the
    input and velocity bounds so that the task stays comparable in rescaled time:

    - ``"reach-avoid"``: reach a goal box (sides 0.8-1.6 m) across 2-4 random box obstacles;
    - ``"either-or"``: dwell 2-4 steps in one of two targets (one on each side of the way),
      reach the goal, avoid an obstacle (stlpy's EitherOr, randomised);
    - ``"tight-inputs"``: reach-avoid with 1-2 obstacles and input bounds only 1.1-1.8x the
      least that passes the goal's centre on the straight line (``2 d / N^2``); the detour
      may make it infeasible, ``certify`` tells.

    Nothing guarantees satisfiability; ``certify`` says which ones the MILP proves positive.
    """
    if kind not in KINDS:
        raise ProblemError(f"unknown kind {kind!r}; choose one of {KINDS}")
    seed = _horizon(seed, "seed", low=0)
    n = _horizon(horizon, "horizon")
    if n not in HORIZONS:
        raise ProblemError(f"horizon must be in {HORIZONS.start}..{HORIZONS.stop - 1}, got {n}")
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    start = rng.uniform(0.5, 2.5, size=2)
    goal_centre = rng.uniform(7.0, 9.0, size=2)
    goal = _random_box(rng, goal_centre, 0.8, 1.6)
    distance = float(np.linalg.norm(goal_centre - start))
    u_min = 4 * distance / n**2  # bang-bang: d = u (n/2)^2 reaches the goal at rest in n steps
    regions: dict[str, Box] = {"goal": goal}
    terms = [f"eventually[0,{n}](goal)"]
    if kind == "either-or":
        dwell = int(rng.integers(2, 5))
        normal = np.array([start[1] - goal_centre[1], goal_centre[0] - start[0]]) / distance
        middle = (start + goal_centre) / 2
        side = rng.uniform(2.0, 3.0, size=2)
        targets = [
            _random_box(rng, np.clip(middle + s * d * normal, 1.0, WORKSPACE - 1.0), 1.0, 1.0)
            for s, d in ((1, side[0]), (-1, side[1]))
        ]
        regions |= {"target_one": targets[0], "target_two": targets[1]}
        obstacles = _obstacles(rng, start, goal_centre, [goal, *targets], 1)
        terms.insert(
            0,
            f"eventually[0,{n - dwell}](always[0,{dwell}](target_one) or "
            f"always[0,{dwell}](target_two))",
        )
        u_max = 6 * u_min
    elif kind == "reach-avoid":
        obstacles = _obstacles(rng, start, goal_centre, [goal], int(rng.integers(2, 5)))
        u_max = 4 * u_min
    else:
        obstacles = _obstacles(rng, start, goal_centre, [goal], int(rng.integers(1, 3)))
        u_max = rng.uniform(0.55, 0.9) * u_min
    names = [f"obstacle{k + 1}" for k in range(len(obstacles))]
    regions |= dict(zip(names, obstacles, strict=True))
    terms.append(f"always[0,{n}]({_all([f'not {o}' for o in names])})")
    v_max = 3 * distance / n
    x_bounds = (
        np.array([0.0, 0.0, -v_max, -v_max]),
        np.array([WORKSPACE, WORKSPACE, v_max, v_max]),
    )
    u_bounds = (np.full(2, -u_max), np.full(2, u_max))
    x0 = np.array([start[0], start[1], 0.0, 0.0])
    name = f"{kind} seed {seed} N={n}"
    return Example(name, _definitions(regions) + _all(terms), x0, n, u_bounds, x_bounds)


def certified_problems(
    count: int,
    horizons: range | list[int] = HORIZONS,
    kinds: tuple[str, ...] = KINDS,
    time_limit: float = 60.0,
    max_tries: int | None = None,
    progress: Callable[[Example, Certificate], None] | None = None,
) -> list[tuple[Example, Certificate]]:
    """The first ``count`` random problems (seeds 0, 1, ...; kind and horizon cycling through
    ``kinds`` and ``horizons``) whose optimum the MILP proves positive, with their certificates.

    Deterministic: the same arguments give the same problems (unless a time limit cuts a
    borderline MILP). Raises ``ProblemError`` when ``max_tries`` (default ``10 * count``)
    candidates give fewer than ``count``. ``progress`` is called with every candidate and its
    certificate (long runs report as they go).
    """
    count = _horizon(count, "count")
    horizons = list(horizons)
    if not horizons:
        raise ProblemError("horizons must not be empty")
    tries = 10 * count if max_tries is None else _horizon(max_tries, "max_tries")
    found: list[tuple[Example, Certificate]] = []
    for seed in range(tries):
        kind = kinds[seed % len(kinds)]
        horizon = horizons[(seed // len(kinds)) % len(horizons)]
        example = random_problem(seed, kind, horizon)
        cert = certify(example, time_limit)
        if progress is not None:
            progress(example, cert)
        if cert.positive:
            found.append((example, cert))
            if len(found) == count:
                return found
    raise ProblemError(f"only {len(found)} of {tries} random problems are MILP-certified positive")
