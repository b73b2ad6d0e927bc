"""FATROP in its optimal-control mode on a built-in's NLP, lifted stage-wise, against IPOPT.

Issue 11, item 4. FATROP's Riccati-based linear algebra needs the NLP in stage form: the
decision vector ordered ``x_0, u_0, x_1, u_1, ..., x_N``, every constraint row and objective
term reading one stage only, and the stages linked by ``x_{k+1} = F_k(x_k, u_k)``. The
transcription's NLP (``mpc_stl.problem.transcription``) is not: its STL auxiliaries (epigraph
variables) are read by rows of every sample, and the input-rate rows and costs read two
stages. This script lifts the built NLP automatically, from its sparsity:

- an auxiliary becomes a control of the earliest stage whose states its rows read, and is
  carried forward as a copy state (``c_{k+1} = c_k``) to the last stage that reads it;
- a state or input read by a row (or an objective term) of a later stage is carried the same
  way (the previous input, for the rates);
- every row and term then reads the copies of its own stage.

Then it replays the NLP solves of one untimed periodic run (0.5 s; each solve's start point,
bounds and multipliers captured from the planner) with the planner's IPOPT and with FATROP on
the lifted NLP, and prints CPU times, iterations, objectives and the constraint violation of
FATROP's point in the original NLP. ``--aux-bound B`` bounds the STL auxiliaries to +-B for
FATROP (with its defaults it drifts along their free directions and does not converge);
``--mu-init`` sets its initial barrier parameter (it has no warm-start option). The results
are in docs/realtime.md. Usage:

    python benchmarks/fatrop_lifted.py [SCENARIO ...] [--solves K] [--aux-bound B] [--mu-init MU]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

import scenarios
from mpc_stl.pipeline import learn_planner
from mpc_stl.problem import backends
from mpc_stl.receding import RunSettings, run


def additive_terms(expr: ca.SX) -> list[ca.SX]:
    """The terms of a scalar sum, split through ``+``, ``-``, negation and constant factors."""
    out, stack = [], [(expr, 1.0)]
    while stack:
        node, scale = stack.pop()
        if node.is_constant():
            continue
        if node.is_op(ca.OP_ADD):
            stack += [(node.dep(0), scale), (node.dep(1), scale)]
        elif node.is_op(ca.OP_SUB):
            stack += [(node.dep(0), scale), (node.dep(1), -scale)]
        elif node.is_op(ca.OP_NEG):
            stack.append((node.dep(0), -scale))
        elif node.is_op(ca.OP_MUL) and node.dep(0).is_constant():
            stack.append((node.dep(1), scale * float(node.dep(0))))
        elif node.is_op(ca.OP_MUL) and node.dep(1).is_constant():
            stack.append((node.dep(0), scale * float(node.dep(1))))
        else:
            out.append(scale * node)
    return out


def readers(exprs: ca.SX, z: ca.SX) -> list[list[int]]:
    """For each entry of ``exprs``, the decision entries it reads."""
    rows, cols = ca.jacobian_sparsity(exprs, z).get_triplet()
    out: list[list[int]] = [[] for _ in range(exprs.numel())]
    for r, c in zip(rows, cols, strict=True):
        out[r].append(c)
    return out


@dataclass
class Lifted:
    """A stage-wise NLP and the maps between its vectors and the original NLP's."""

    nlp: dict
    order: list[tuple[int, int]]  # per lifted entry: (original entry, stage of the copy or -1)
    stages: list[int]  # per lifted entry: its stage
    rows: list[int]  # per lifted row: the original row, or -1 for a copy row
    equality: list[bool]
    widest: tuple[int, int]  # the most states and the most controls of a stage
    rows_of: ca.Function  # (z, p) -> the original rows

    def arguments(self, args: dict) -> dict:
        """A solve's arguments of the original NLP for the lifted one (copies take the value
        of what they copy, with zero multipliers)."""
        src = np.array([i for i, _ in self.order])
        own = np.array([k < 0 for _, k in self.order])
        row = np.array(self.rows)
        copy = row < 0
        out = {"x0": args["x0"][src], "p": args["p"]}
        for name, fill in (("lbx", -np.inf), ("ubx", np.inf), ("lam_x0", 0.0)):
            out[name] = np.where(own, args[name][src], fill)
        for name in ("lbg", "ubg", "lam_g0"):
            out[name] = np.where(copy, 0.0, args[name][np.where(copy, 0, row)])
        # a switched-off row of the executed history (lbg = -inf, ubg = inf) that is a gap row
        # here: its states are pinned, so it keeps its value at the start
        off = np.asarray(self.equality) & ~copy & np.isinf(out["lbg"]) & np.isinf(out["ubg"])
        if np.any(off):
            value = np.asarray(self.rows_of(args["x0"], args["p"])).ravel()[row[off]]
            out["lbg"][off] = out["ubg"][off] = value
        return out

    def original(self, x: np.ndarray, n_z: int) -> np.ndarray:
        """The original decision vector of a lifted one."""
        z = np.zeros(n_z)
        for value, (i, k) in zip(x, self.order, strict=True):
            if k < 0:
                z[i] = value
        return z


def lift(built, free_rows: np.ndarray) -> Lifted:
    """The stage-wise form of one built NLP (``free_rows``: rows without bounds, dropped)."""
    lay = built.layout
    nx, nu, n = lay.nx, lay.nu, lay.N
    z, p, g = built.nlp["x"], built.nlp["p"], built.nlp["g"]
    n_z, n_dyn, n_xu = z.numel(), nx * n, lay.inputs.stop
    stage = np.full(n_z, -1)
    stage[: lay.states.stop] = np.repeat(np.arange(n + 1), nx)
    stage[lay.inputs] = np.repeat(np.arange(n), nu)
    row_reads = readers(g, z)
    free = set(free_rows)
    path = [r for r in range(n_dyn, g.numel()) if r not in free]
    for r in path:  # an auxiliary lives from the earliest stage whose states its rows read
        first = [stage[c] for c in row_reads[r] if c < n_xu]
        if not first:
            continue
        earliest = min(min(first), n - 1)
        for c in row_reads[r]:
            if c >= n_xu:
                stage[c] = earliest if stage[c] < 0 else min(stage[c], earliest)
    stage[stage < 0] = 0  # auxiliaries read with other auxiliaries only (and the margin)
    terms = additive_terms(built.nlp["f"])
    term_reads = readers(ca.vertcat(*terms), z)
    last = stage.copy()  # the last stage that reads each entry
    rows_at: list[list[int]] = [[] for _ in range(n + 1)]  # path rows by stage
    terms_at: list[list[int]] = [[] for _ in range(n + 1)]
    for at_stage, items, reads_of in (
        (rows_at, path, row_reads),
        (terms_at, range(len(terms)), term_reads),
    ):
        for item in items:
            reads = reads_of[item]
            at = max((stage[c] for c in reads), default=0)
            at_stage[at].append(item)
            for c in reads:
                last[c] = max(last[c], at)
    sym: dict[tuple[int, int], ca.SX] = {}
    order, stages, states_of, widest = [], [], [], (0, 0)
    for k in range(n + 1):
        states = [(i, -1) for i in range(k * nx, (k + 1) * nx)]
        states += [(i, k) for i in range(n_z) if stage[i] < k <= last[i]]
        controls = []
        if k < n:
            start = lay.inputs.start + k * nu
            controls = [(i, -1) for i in range(start, start + nu)]
            controls += [(i, -1) for i in range(n_xu, n_z) if stage[i] == k]
        for key in states + controls:
            sym[key] = ca.SX.sym(f"v{key[0]}_{key[1]}")
            order.append(key)
            stages.append(k)
        states_of.append(states)
        widest = (max(widest[0], len(states)), max(widest[1], len(controls)))

    def at(k: int, i: int) -> ca.SX:
        """Entry ``i`` as stage ``k`` reads it: its copy there, if it has one."""
        return sym.get((i, k), sym[(i, -1)])

    own = ca.vertcat(*[sym[(i, -1)] for i in range(n_z)])
    dynamics = ca.substitute(g[:n_dyn], z, own)  # x_{k+1} - F(x_k, u_k): reads own entries
    rows, eq, gs, f = [], [], [], ca.SX(0)
    for k in range(n + 1):
        if k < n:  # the gap rows to stage k + 1: the dynamics, then the copies
            for i, copy_stage in states_of[k + 1]:
                if copy_stage < 0:
                    r = k * nx + (i - (k + 1) * nx)
                    gs.append(dynamics[r])
                    rows.append(r)
                else:
                    gs.append(sym[(i, k + 1)] - at(k, i))
                    rows.append(-1)
                eq.append(True)
        read = sorted(
            {c for r in rows_at[k] for c in row_reads[r]}
            | {c for t in terms_at[k] for c in term_reads[t]}
        )
        mine, here = ca.vertcat(*[z[c] for c in read]), ca.vertcat(*[at(k, c) for c in read])

        def local(expr: ca.SX, mine=mine, here=here) -> ca.SX:
            """``expr`` reading stage ``k``'s copies."""
            return ca.substitute(expr, mine, here) if mine.numel() else expr

        if rows_at[k]:
            gs.append(local(ca.vertcat(*[g[r] for r in rows_at[k]])))
            rows += rows_at[k]
            eq += [False] * len(rows_at[k])
        if terms_at[k]:
            f += ca.sum1(local(ca.vertcat(*[terms[t] for t in terms_at[k]])))
    nlp = {"x": ca.vertcat(*[sym[key] for key in order]), "p": p, "f": f, "g": ca.vertcat(*gs)}
    rows_of = ca.Function("rows", [z, p], [g])
    return Lifted(nlp, order, stages, rows, eq, widest, rows_of)


def solve_with_timeout(solver: ca.Function, args: dict, timeout: float) -> dict | None:
    """One solve in a forked child (FATROP cannot be interrupted), with its CPU time; ``None``
    if it does not return within ``timeout`` seconds."""
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child() -> None:
        t = time.process_time()
        res = solver(**args)
        stats = solver.stats()
        send.send(
            {
                "x": np.asarray(res["x"]).ravel(),
                "cpu": time.process_time() - t,
                "iterations": stats["iter_count"],
                "success": stats["success"],
            }
        )

    proc = ctx.Process(target=child)
    proc.start()
    out = recv.recv() if recv.poll(timeout) else None
    proc.kill()
    proc.join()
    return out


def capture(name: str) -> tuple[object, list[dict]]:
    """The planner of an untimed periodic run of ``name`` and the arguments of its solves."""
    settings = RunSettings(mode="periodic", period=0.5, timed=False)
    sc = scenarios.load(name)
    planner, _ = learn_planner(sc, settings=settings)
    calls: list[dict] = []
    solve = backends.Backend.solve

    def recording(self, args, deadline=np.inf, second_start=False):
        calls.append({k: np.asarray(v, dtype=float).copy() for k, v in args.items()})
        return solve(self, args, deadline, second_start)

    backends.Backend.solve = recording
    try:
        run(sc, planner, settings)
    finally:
        backends.Backend.solve = solve
    return planner, calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["valet-a"])
    ap.add_argument("--solves", type=int, default=6, help="captured solves replayed")
    ap.add_argument("--max-iter", type=int, default=300, help="FATROP's iteration limit")
    ap.add_argument("--print-level", type=int, default=0, help="FATROP's print level")
    ap.add_argument("--mu-init", type=float, help="FATROP's initial barrier parameter")
    ap.add_argument("--aux-bound", type=float, help="bound the STL auxiliaries to +-B for FATROP")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a solve is killed")
    a = ap.parse_args()
    for name in a.scenarios:
        planner, calls = capture(name)
        problem = planner.problem
        encoding = planner.settings.encoding
        built = problem._transcription.built(encoding)
        if built.nlp is None:  # loaded from a compiled library: the lifting needs the graph
            problem._transcription._graph(encoding, built)
            built = problem._transcription.built(encoding)
        ipopt = problem._transcription.backend(built, planner.settings.encoding, "ipopt")
        first = calls[0]
        free = np.nonzero(np.isinf(first["lbg"]) & np.isinf(first["ubg"]))[0]
        t = time.process_time()
        lifted = lift(built, free)
        t_lift = time.process_time() - t
        t = time.process_time()
        fatrop = ca.nlpsol(
            "fatrop",
            "fatrop",
            lifted.nlp,
            {
                "structure_detection": "auto",
                "equality": lifted.equality,
                "fatrop.print_level": a.print_level,
                "fatrop.max_iter": a.max_iter,
                **({} if a.mu_init is None else {"fatrop.mu_init": a.mu_init}),
                "print_time": False,
            },
        )
        t_build = time.process_time() - t
        sizes = built.sizes()
        print(
            f"== {name}: NLP {sizes['variables']} variables, {sizes['constraints']} rows; "
            f"lifted {lifted.nlp['x'].numel()} variables, {lifted.nlp['g'].numel()} rows, "
            f"widest stage {lifted.widest[0]} states + {lifted.widest[1]} controls; "
            f"lift {t_lift:.2f} s, FATROP build {t_build:.2f} s CPU; {len(calls)} solves captured"
        )
        aux = np.array([j >= built.layout.aux.start for j, _ in lifted.order])  # and copies
        picks = np.unique(np.linspace(0, len(calls) - 1, a.solves).astype(int))
        print(
            " solve  start  | ipopt: iters  cpu [s]   objective  rho(enc) | fatrop: iters  cpu [s]  "
            "objective  rho(enc)  success  violation"
        )
        for i in picks:
            args = calls[i]
            t = time.process_time()
            raw = ipopt.solve(args)
            t_ip = time.process_time() - t
            f_ip = float(built.objective(raw.z, args["p"]))
            rho_ip = float(built.encoded(raw.z, args["p"]))
            mapped = lifted.arguments(args)
            if a.aux_bound is not None:
                mapped["lbx"][aux] = np.maximum(mapped["lbx"][aux], -a.aux_bound)
                mapped["ubx"][aux] = np.minimum(mapped["ubx"][aux], a.aux_bound)
            out = solve_with_timeout(fatrop, mapped, a.timeout)
            warm = "warm" if np.any(args["lam_g0"]) else "cold"
            head = (
                f" {i:5d}  {warm:5s}  | {raw.iterations:11d}  {t_ip:7.3f}  {f_ip:10.5f}  "
                f"{rho_ip:+8.4f} | "
            )
            if out is None:
                print(head + f"no return within {a.timeout:.0f} s (killed)", flush=True)
                continue
            z = lifted.original(out["x"], built.nlp["x"].numel())
            f_fa = float(built.objective(z, args["p"]))
            g_fa = np.asarray(lifted.rows_of(z, args["p"]), dtype=float).ravel()
            viol = max(0.0, float(np.max(args["lbg"] - g_fa)), float(np.max(g_fa - args["ubg"])))
            print(
                head + f"{out['iterations']:12d}  {out['cpu']:7.3f}  {f_fa:9.5f}  "
                f"{float(built.encoded(z, args['p'])):+8.4f}  {out['success']!s:7s}  {viol:9.2e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
