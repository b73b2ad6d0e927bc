"""SIGINT / SIGTERM to a real ``mpc-stl run`` and ``mpc-stl compare`` process: it exits at
once with 130 / 143 and one line, its worker processes are gone, and no partial file is left
(a study keeps only complete cell records). Linux only: processes are found through /proc."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CODE = "import sys; from mpc_stl.cli import main; sys.exit(main(sys.argv[1:]))"
WAIT_S = 120  # bounds every wait below; a healthy run needs a small fraction of it

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid``."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int(
                    (entry / "stat").read_text().rsplit(")", 1)[1].split()[1]
                )
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = [], [pid]
    while frontier:
        kids = [child for child, parent in parents.items() if parent in frontier]
        found += kids
        frontier = kids
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(argv: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-c", CODE, *argv],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell gives a foreground job
    )


def _wait_for(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.2)


def _stop(process: subprocess.Popen, signum: int, group: bool = False) -> tuple[int, str]:
    """Signal the process (``group``: its whole process group, as Ctrl-C in a terminal does:
    the workers get it too) and wait for its exit status and stderr."""
    if group:
        os.killpg(process.pid, signum)
    else:
        process.send_signal(signum)
    try:
        status = process.wait(WAIT_S)
    except subprocess.TimeoutExpired:  # pragma: no cover - the failure this test is for
        process.kill()
        pytest.fail("the process did not stop")
    return status, process.stderr.read()


def _own_lines(err: str) -> list[str]:
    """stderr without the warning that the worker pool's resource tracker (a process of its
    own, sharing stderr) may print when it cleans up after the stopped workers, at any time
    relative to the CLI's last line."""
    lines = err.strip().splitlines()
    tracker = [i for i, line in enumerate(lines) if "resource_tracker" in line]
    skip = {j for i in tracker for j in (i, i + 1) if j < len(lines)}
    skip = {j for j in skip if "resource_tracker" in lines[j] or "warnings.warn" in lines[j]}
    return [line for j, line in enumerate(lines) if j not in skip]


@pytest.mark.parametrize(
    ("signum", "group"),
    [(signal.SIGTERM, False), (signal.SIGINT, False), (signal.SIGINT, True)],
    ids=["SIGTERM", "SIGINT", "ctrl-c"],
)
def test_compare_stops_its_workers_and_leaves_only_complete_cells(tmp_path, signum, group):
    out = tmp_path / "study"
    argv = ["compare", "--scenarios", "valet-a", "--seeds", "2", "--jobs", "2", "--untimed"]
    process = _start([*argv, "--out", str(out), "--quiet"])
    try:
        _wait_for(lambda: len(_children(process.pid)) >= 2, "the worker processes")
        time.sleep(1.0)  # let the workers start their cells
        workers = _children(process.pid)
        status, err = _stop(process, signum, group)
    finally:
        if process.poll() is None:  # pragma: no cover
            process.kill()
    assert status == 128 + signum, err
    assert _own_lines(err)[-1] == f"mpc-stl compare: stopped by {signum.name}"
    assert "Traceback" not in err
    assert "LokyProcess" not in err  # a worker does not report the Ctrl-C it also received
    _wait_for(lambda: not any(_alive(pid) for pid in workers), "the workers to exit")
    leftovers = [p.name for p in out.rglob("*") if p.name.startswith(".")]
    assert leftovers == []  # no temporary cell file
    for cell in (out / "cells").glob("*.json"):
        assert cell.read_text().rstrip().endswith("}")  # complete records only


def test_run_stopped_while_planning_writes_nothing(tmp_path):
    out = tmp_path / "run"
    # replanning every 0.1 s makes 200 plans: still planning when the signal comes
    process = _start(["run", "valet-a", "--mode", "periodic", "--period", "0.1", "--out", str(out)])
    try:
        first = process.stderr.readline()  # "valet-a: learning from demonstrations ..."
        assert "learning from demonstrations" in first
        time.sleep(1.5)
        status, err = _stop(process, signal.SIGTERM)
    finally:
        if process.poll() is None:  # pragma: no cover
            process.kill()
    assert status == 143, err
    assert err.strip().splitlines()[-1] == "mpc-stl run: stopped by SIGTERM"
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # no run folder, no hidden staging folder
