"""Mutation testing of the core modules with mutmut, one module at a time.

Each module is mutated against the test files that own it (``MODULES`` below), in a scratch
copy of the repository, so a mutant runs seconds of tests instead of the whole suite and the
working tree is never touched. Prints, per module, the mutants killed / tested and the kill
rate, and lists the surviving mutants (``--show`` prints their diffs). Long (minutes to hours
per module on 2 cores), so it is not part of the test suite or CI; see docs/testing.md.

    python tools/mutation.py mpc_stl/verify.py mpc_stl/receding.py --show
    python tools/mutation.py mpc_stl/stl/encoding.py --sample 3   # 3/10 of the mutants
    python tools/mutation.py mpc_stl/problem/costs.py              # a file of a listed package
    python tools/mutation.py mpc_stl/planners/nlp.py --function NLPPlanner.plan \
        --matching _search_ceiling                                # the lines that name it
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# module -> the test files that are meant to catch its bugs
MODULES: dict[str, list[str]] = {
    # the monitor's clearance check (verify.clearance_to) is tested through the monitor
    "mpc_stl/verify.py": [
        "tests/test_verify.py",
        "tests/test_verify_mutants.py",
        "tests/test_monitor.py",
    ],
    # the loop's policy is tested with scripted planners; test_receding's NLP runs take minutes
    "mpc_stl/receding.py": [
        "tests/test_fallback.py",
        "tests/test_monitor.py",
        "tests/test_receding_mutants.py",
        "tests/test_receding.py::test_boundaries_cover_the_task",
        "tests/test_receding.py::test_bad_settings",
    ],
    # BatchRobustness (the global search's scorer) is tested against robustness() row by row
    "mpc_stl/stl/semantics.py": [
        "tests/test_stl_semantics.py",
        "tests/test_semantics_mutants.py",
        "tests/test_stl_rtamt.py",
        "tests/test_strategies.py::test_batch_robustness_equals_robustness_row_by_row",
        "tests/test_strategies.py::test_batch_robustness_bad_shapes",
    ],
    "mpc_stl/stl/encoding.py": ["tests/test_stl_encoding.py"],
    "mpc_stl/stl/parser.py": ["tests/test_stl_parser.py"],
    # the formula tree serves the parser and every evaluator; the window kernels the numpy
    # semantics only (the encoding's tests reach them through their numpy references: slow)
    "mpc_stl/stl/ast.py": [
        "tests/test_stl_parser.py",
        "tests/test_stl_semantics.py",
        "tests/test_stl_rtamt.py",
    ],
    "mpc_stl/stl/windows.py": ["tests/test_stl_semantics.py", "tests/test_stl_rtamt.py"],
    "mpc_stl/milp.py": ["tests/test_milp.py"],
    "mpc_stl/problem/*": [
        "tests/test_problem.py",
        "tests/test_problem_mutants.py",
        "tests/test_strategies.py",
        "tests/test_global_solve.py",
    ],
    "hsmm/*": ["tests/test_hsmm.py", "tests/test_hsmm_durations.py"],
    # the planner's timing search and search-ceiling rule; its closed-loop runs (test_receding,
    # test_end_to_end) take minutes
    "mpc_stl/planners/nlp.py": ["tests/test_planner_nlp.py"],
}

# tests left out of a module's run: a minute each, run for every mutant of the functions they reach
DESELECT: dict[str, list[str]] = {
    # sqpmethod's full either-or solve alone takes about a minute; the ipopt case tests the same path
    "mpc_stl/problem/*": [
        "tests/test_strategies.py::test_time_limit_interrupts_the_nlp_solver[sqpmethod]"
    ],
}


def _copy_repository(target: Path) -> None:
    """The tracked files plus the working-tree changes, without build or run artefacts."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    for name in listed:
        source = ROOT / name
        if source.is_file():
            (target / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / name)


def _configure(copy: Path, module: str, tests: list[str]) -> None:
    """Append the ``[tool.mutmut]`` table for ``module`` to the copy's pyproject.toml."""
    args = ["-p", "no:cacheprovider", "-m", "not slow"]
    for test in DESELECT.get(owner(module), []):
        args += ["--deselect", test]
    table = (
        "\n[tool.mutmut]\n"
        'source_paths = ["mpc_stl", "hsmm", "scenarios"]\n'
        f"only_mutate = {json.dumps([module])}\n"
        f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n"
        f"pytest_add_cli_args = {json.dumps(args)}\n"
        'also_copy = ["hsmm", "scenarios"]\n'
        # figure styling (colours, font sizes): nothing a test could assert
        'do_not_mutate = ["hsmm/plot.py"]\n'
    )
    with (copy / "pyproject.toml").open("a", encoding="utf-8") as handle:
        handle.write(table)


def _results(copy: Path) -> dict[str, str]:
    """``mutant name -> status`` from ``mutmut results --all true``."""
    out = subprocess.run(
        [sys.executable, "-m", "mutmut", "results", "--all", "true"],
        cwd=copy,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    pairs = (line.strip().rsplit(": ", 1) for line in out.splitlines() if ": " in line)
    return {name: status for name, status in pairs}


def selection(tenths: int, functions: list[str] | tuple[str, ...] = ()) -> list[str]:
    """mutmut name patterns that select the mutants of ``functions`` (``name`` or
    ``Class.method``; every function when empty) whose number ends in ``1 .. tenths``.

    mutmut numbers the mutants of each function 1, 2, 3, ... in source order, so the last digit
    picks a systematic sample of ``tenths / 10`` of every function's mutants, the same on every
    run, starting with each function's first mutant (so no function is left out);
    ``tenths=10`` and no functions select them all (no pattern).
    """
    if not functions and tenths == 10:
        return []
    prefixes = [f"*.{_mangled(name)}__mutmut_" for name in functions] or ["*__mutmut_"]
    endings = ["*"] if tenths == 10 else [f"*{digit % 10}" for digit in range(1, tenths + 1)]
    return [prefix + ending for prefix in prefixes for ending in endings]


def _mangled(function: str) -> str:
    """mutmut's name of a function (``f`` -> ``x_f``) or method (``C.m`` -> ``xǁCǁm``)."""
    owner_class, _, name = function.rpartition(".")
    return f"x\u01c1{owner_class}\u01c1{name}" if owner_class else f"x_{name}"


def touching(copy: Path, module: str, text: str, patterns: list[str]) -> list[str]:
    """The mutants of the file ``module`` that ``patterns`` select (all when empty) and whose
    changed lines contain ``text``, generated by mutmut's own code in ``copy`` (so with the
    names and numbers of its run)."""
    import difflib
    import fnmatch

    import libcst
    from mutmut.configuration import reset_config
    from mutmut.mutation.diff_apply import read_mutant_function, read_original_function
    from mutmut.mutation.file_mutation import mutate_file_contents

    dotted = module.removesuffix(".py").replace("/", ".")
    with contextlib.chdir(copy):  # mutmut reads its [tool.mutmut] table from the working folder
        reset_config()
        mutated = mutate_file_contents(module, Path(module).read_text(encoding="utf-8"))
        tree = libcst.parse_module(mutated.code)
    selected = []
    for short in mutated.mutant_names:
        name = f"{dotted}.{short}"
        if patterns and not any(fnmatch.fnmatchcase(name, p) for p in patterns):
            continue
        before, after = (
            libcst.Module([read(tree, name)]).code.splitlines()
            for read in (read_original_function, read_mutant_function)
        )
        diff = difflib.unified_diff(before, after, lineterm="", n=0)
        changed = (line for line in diff if not line.startswith(("+++", "---", "@@")))
        if any(text in line for line in changed):
            selected.append(name)
    return selected


def owner(module: str) -> str:
    """The ``MODULES`` key whose tests own ``module``: itself, or the package holding the file
    (``mpc_stl/problem/costs.py`` -> ``mpc_stl/problem/*``)."""
    if module in MODULES:
        return module
    package = f"{Path(module).parent.as_posix()}/*"
    if module.endswith(".py") and package in MODULES and (ROOT / module).is_file():
        return package
    raise ValueError(
        f"no test files are listed for {module!r}: give one of {', '.join(MODULES)}, "
        "or a file of one of their packages"
    )


def mutate(module: str, args: argparse.Namespace) -> dict[str, str]:
    """Run mutmut on ``module`` in a scratch copy with the command line's selection (``--sample``,
    ``--function``, ``--matching``); returns the tested mutants' statuses."""
    tests = [t for t in MODULES[owner(module)] if (ROOT / t.split("::")[0]).exists()]
    if args.keep is not None:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    copy = Path(tempfile.mkdtemp(prefix="mutation-", dir=args.keep))
    _copy_repository(copy)
    _configure(copy, module, tests)
    chosen = selection(args.sample, args.function)
    if args.matching is not None:
        chosen = touching(copy, module, args.matching, chosen)
        if not chosen:
            print(f"{module}: no mutant of the selection changes a line holding {args.matching!r}")
            shutil.rmtree(copy, ignore_errors=True)
            return {}
    # one BLAS / OpenMP thread per worker: the workers are the parallelism, and a thread pool
    # inherited through mutmut's fork can spin, burning the CPU-time budget that decides a
    # timeout (mutmut counts a timeout as a kill)
    threads = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    subprocess.run(
        [
            sys.executable,
            *("-m", "mutmut", "run", "--max-children", str(args.max_children)),
            *chosen,
        ],
        cwd=copy,
        check=False,
        env={**os.environ, **threads},
    )
    statuses = {name: status for name, status in _results(copy).items() if status != "not checked"}
    survivors = [name for name, status in statuses.items() if status != "killed"]
    if args.show:
        for name in survivors:
            subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=copy, check=False)
    if args.keep is None:
        shutil.rmtree(copy, ignore_errors=True)
    else:
        print(f"{module}: scratch copy kept in {copy} (mutmut show NAME there)")
    return statuses


def source_module(mutant: str) -> str:
    """The dotted module a mutmut mutant name belongs to (``a.b.x_f__mutmut_3`` -> ``a.b``)."""
    match = re.match(r"(.*?)\.x[_\u01c1]", mutant)
    return match.group(1) if match else mutant


def _row(label: str, counts: Counter) -> str:
    """One line of the summary table; a timed-out mutant counts as killed, as in mutmut's score."""
    tested = sum(counts.values())
    killed, timeout, survived = counts["killed"], counts["timeout"], counts["survived"]
    other = tested - killed - timeout - survived
    rate = f"{100 * (killed + timeout) / tested:.0f} %" if tested else "-"
    return f"{label:34}{tested:>6}{killed:>8}{timeout:>8}{survived:>9}{other:>7}{rate:>12}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "modules",
        nargs="*",
        default=list(MODULES),
        help="keys of MODULES or single files of their packages (default: every key)",
    )
    parser.add_argument("--max-children", type=int, default=2, help="parallel mutant workers")
    parser.add_argument(
        "--sample",
        type=int,
        default=10,
        choices=range(1, 11),
        metavar="TENTHS",
        help="test TENTHS/10 of each function's mutants (by their number's last digit; default all)",
    )
    parser.add_argument(
        "--function",
        action="append",
        default=[],
        metavar="NAME",
        help="only the mutants of this function or Class.method (repeatable)",
    )
    parser.add_argument(
        "--matching",
        metavar="TEXT",
        help="only the mutants that change a line holding TEXT (a single file only)",
    )
    parser.add_argument("--show", action="store_true", help="print the surviving mutants' diffs")
    parser.add_argument("--keep", type=Path, help="keep the scratch copies under this folder")
    args = parser.parse_args()
    for module in args.modules:
        try:
            owner(module)
        except ValueError as err:
            parser.error(str(err))
        if args.matching is not None and "*" in module:
            parser.error(f"--matching needs single files, not the package {module}")
    summary: dict[str, Counter] = {}
    for module in args.modules:
        statuses = mutate(module, args)
        summary[module] = Counter(statuses.values())
        if "*" in module:  # one row per file of the package as well
            for name, status in statuses.items():
                summary.setdefault("  " + source_module(name), Counter())[status] += 1
        for name, status in statuses.items():
            if status != "killed":
                print(f"  {status:10} {name}")
    print(f"\n{'module':34}tested  killed timeout survived  other   kill rate")
    for module, counts in summary.items():
        print(_row(module, counts))


if __name__ == "__main__":
    main()
