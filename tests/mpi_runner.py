"""Run a small version of a scene on 1 or N ranks and record what tests/test_mpi.py and
bench/scaling.py compare (``python tests/mpi_runner.py SCENE --steps N --out R.npz``,
under ``mpiexec -n 2`` for two ranks).

Records: the global particle count and an id checksum at every step, the final state of
every particle (sorted by id), the observables, traffic counters and, with
``--contacts``, the DEM contact table (pair ids, tangential displacement, owner ranks) at
every step.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# small versions of the three scenes (the same programs with a smaller box)
VARIANTS = {
    "lennard_jones": ("lennard_jones.ppme", [("[0, 20 a] x [0, 20 a] x [0, 20 a]",
                                              "[0, {L} a] x [0, {L} a] x [0, {L} a]")],
                      {"L": 6}),
    "gray_scott": ("gray_scott.ppme", [("grid(256, 256)", "grid({G}, {G})")], {"G": 48}),
    "dem_avalanche": ("dem_avalanche.ppme", [
        ("domain box = [0, 8.4] x [0, 3.0] x [0, 3.18] [m]",
         "domain box = [0, {X}] x [0, 0.6] x [0, 1.2] [m]"),
        ("box([0.12, 4.32] x [0.06, 2.94] x [0.12, 1.32] [m], 2 R)",
         "box([0.12, {GX}] x [0.06, 0.54] x [0.12, 0.6] [m], 2 R)"),
        ("box([0, 8.4] x [0.06, 2.94] x [0, 0] [m], 2 R)",
         "box([0, {X}] x [0.06, 0.54] x [0, 0] [m], 2 R)"),
        ("box([0, 0] x [0.06, 2.94] x [0.12, 3.12] [m], 2 R)",
         "box([0, 0] x [0.06, 0.54] x [0.12, 1.08] [m], 2 R)"),
        ("box([8.4, 8.4] x [0.06, 2.94] x [0.12, 3.12] [m], 2 R)",
         "box([{X}, {X}] x [0.06, 0.54] x [0.12, 1.08] [m], 2 R)"),
    ], {"X": 2.4, "GX": 1.08}),
    # the bench's sizes: 36 x 25 x 12 = 10,800 grains (the paper's block with 12 layers)
    "dem_avalanche_full": ("dem_avalanche.ppme", [
        ("box([0.12, 4.32] x [0.06, 2.94] x [0.12, 1.32] [m], 2 R)",
         "box([0.12, 4.32] x [0.06, 2.94] x [0.12, {Z}] [m], 2 R)")], {"Z": 1.44}),
}


def variant_source(scene: str, **size) -> str:
    fname, reps, defaults = VARIANTS[scene]
    text = (ROOT / "examples" / fname).read_text(encoding="utf-8")
    values = {**defaults, **size}
    for old, new in reps:
        if old not in text:
            raise SystemExit(f"mpi_runner: {fname} changed: {old!r} not found")
        text = text.replace(old, new.format(**values))
    return text


def load_simulation(scene: str, workdir: Path, **size):
    from ppme_analysis.cli.build import check_and_generate, load_module

    path = workdir / f"{scene}_small.ppme"
    text = variant_source(scene, **size)
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    ctx, source = check_and_generate(str(path))
    return load_module(with_halo_refresh(source), f"{scene}_small").Simulation


def with_halo_refresh(source: str) -> str:
    """Insert ``self._sync_grid(SET)`` before a kernel call that applies the grid stencil
    inline, where the code generator does not emit it yet (a no-op on one rank; under MPI
    the runtime refuses such a module otherwise)."""
    out = []
    for line in source.splitlines(keepends=True):
        m = re.search(r"S\[('[^']+')\]\.grid_shape\[0\]", line)
        if m and "_sync_grid(" not in (out[-1] if out else "") and "_sync_grid(" not in source:
            indent = line[: len(line) - len(line.lstrip())]
            # the arrays the kernel reads: the rk stage's ``cur`` buffers when it has them
            reads = ", cur" if "cur[" in line else ""
            out.append(f"{indent}self._sync_grid({m.group(1)}{reads})\n")
        out.append(line)
    return "".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", choices=sorted(VARIANTS))
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--out", required=True, help=".npz with the records (rank 0)")
    ap.add_argument("--frames", default=None, help="output folder for frames and CSV")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=SI_VALUE")
    ap.add_argument("--size", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--contacts", action="store_true", help="record the contact table per step")
    ap.add_argument("--pidfile", default=None, help="write PIDFILE.RANK once stepping")
    ap.add_argument("--nan-at", type=int, default=None, help="poison a velocity at this step")
    ap.add_argument("--nan-rank", type=int, default=1)
    ap.add_argument("--raise-at", type=int, default=None,
                    help="raise an error on rank --nan-rank only, at this step")
    ap.add_argument("--threshold", type=float, default=None, help="rebalance threshold")
    ap.add_argument("--timing", action="store_true", help="time the steps only")
    ap.add_argument("--warmup", type=int, default=0,
                    help="with --timing: steps run before the timed ones")
    a = ap.parse_args(argv)

    comm = None
    if int(os.environ.get("PMI_SIZE", "1")) > 1:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    rank = 0 if comm is None else comm.Get_rank()
    workdir = Path(a.out).resolve().parent
    size = {k: float(v) if "." in v else int(v) for k, v in (s.split("=") for s in a.size)}
    Simulation = load_simulation(a.scene, workdir, **size)
    params = {k: float(v) for k, v in (p.split("=") for p in a.param)}
    if a.threshold is not None:
        import ppme_runtime.mpi as rmpi

        rmpi.DEFAULT_IMBALANCE_THRESHOLD = a.threshold
    t_setup = time.perf_counter()
    sim = Simulation(params, a.frames, 0, comm=comm)
    t_setup = time.perf_counter() - t_setup
    mobile = next(n for n, ps in sim.scene.sets.items() if not ps.immobile)

    def allsum(x):
        return x if comm is None else comm.allreduce(x)

    counts, id_sums, id_sq = [], [], []
    contacts = []
    owners = []

    def record():
        ps = sim.scene.sets[mobile]
        ids = ps.arrays["id"][: ps.n_local].astype(np.int64)
        counts.append(allsum(int(ps.n_local)))
        id_sums.append(allsum(int(ids.sum())))
        id_sq.append(allsum(int((ids * ids).sum())))
        if a.contacts:
            rows = []
            for cname, cs in sim.scene.contacts.items():
                for key, (idi, idj, vals) in cs.export(sim.scene.sets).items():
                    kind = 0 if key[1] == mobile else 1
                    for i, j, v in zip(idi, idj, vals):
                        rows.append((sim.step, int(i), int(j), kind, *map(float, v), rank))
            allrows = rows if comm is None else sum(comm.allgather(rows), [])
            contacts.extend(allrows)
            own = np.stack([ids, np.full(ids.size, rank)], axis=1)
            allown = own if comm is None else np.concatenate(comm.allgather(own))
            owners.append(allown[np.argsort(allown[:, 0])][:, 1].copy())

    if a.pidfile:
        Path(f"{a.pidfile}.{rank}").write_text(str(os.getpid()))
    error = ""
    if a.timing and a.warmup:
        # the first calls of each kernel load it from numba's cache (~20 ms per process, or
        # compile it if the cache is stale): compilation, not stepping. The timed steps
        # follow a few steps and one rebuild (collective; the cycle's rebuild kernels load,
        # the physics is unchanged), on 1 and N ranks alike (bench/scaling.py)
        sim.run(a.warmup)
        if sim.scene is not None and sim.scene.lists:
            sim.scene.rebuild()
    times = getattr(sim.scene.exchange, "times", None)
    times0 = times.as_dict() if times is not None else {"wall": {}, "cpu": {}}
    COUNTERS = ("ghost_bytes", "full_ghost_bytes", "migrated", "contacts_migrated", "rebalances")
    # with --timing the traffic counters cover the timed steps only (not the warm-up)
    counters0 = {k: int(getattr(sim.scene.exchange, k, 0)) if a.timing else 0 for k in COUNTERS}
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        if a.timing:
            sim.run(a.steps)
        else:
            sim.prime()
            sim.check()
            sim.observe()
            record()
            for _ in range(a.steps):
                if a.nan_at is not None and sim.step + 1 == a.nan_at and rank == a.nan_rank:
                    ps = sim.scene.sets[mobile]
                    ps.arrays[sim.state[mobile][-1]][ps.n_local // 2] = np.nan
                if a.raise_at is not None and sim.step + 1 == a.raise_at and rank == a.nan_rank:
                    raise RuntimeError(f"deliberate failure on rank {rank} only")
                sim.step_once()
                record()
            if sim.parallel:
                from ppme_runtime.mpi import settle_checks

                settle_checks(sim)  # the last step's check (deferred under MPI), as run() does
    except FloatingPointError as e:  # NonFiniteError: the same on every rank
        error = str(e)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    if a.nan_at is not None:
        Path(f"{a.out}.err.{rank}").write_text(error)
    ps = sim.scene.sets[mobile]
    n = ps.n_local
    final = {name: ps.arrays[name][:n].copy() for name in ["id", "pos", *ps.props]}
    ex = sim.scene.exchange
    stats = {k: int(getattr(ex, k, 0)) - counters0[k] for k in COUNTERS}
    stats["rebuilds"] = sim.scene.rebuilds
    stats["cpu"] = cpu
    stats["wall"] = wall
    # seconds inside MPI calls and packing, per kind, during the steps (the bench's comm /
    # compute split)
    times1 = times.as_dict() if times is not None else {"wall": {}, "cpu": {}}
    stats["comm"] = {clock: {k: v - times0[clock].get(k, 0.0) for k, v in times1[clock].items()}
                     for clock in ("wall", "cpu")}
    # grid sets: the halo traffic of the stencils (one field per exchange)
    from ppme_runtime.mpi import MPIGridStencil

    grids = [op for op in dict.values(sim.ops) if isinstance(op, MPIGridStencil)]
    stats["halo_bytes"] = int(sum(op.halo_bytes for op in grids))
    stats["halo_exchanges"] = int(sum(op.exchanges for op in grids))
    stats["n_local"] = n
    if comm is not None:
        gathered = comm.gather(final, root=0)
        allstats = comm.gather(stats, root=0)
        walls = comm.gather(wall, root=0)
    else:
        gathered, allstats, walls = [final], [stats], [wall]
    if rank != 0:
        return 0
    merged = {k: np.concatenate([g[k] for g in gathered]) for k in final}
    order = np.argsort(merged["id"], kind="stable")
    out = {f"final_{k}": v[order] for k, v in merged.items()}
    out["counts"] = np.array(counts)
    out["id_sums"] = np.array(id_sums)
    out["id_sq"] = np.array(id_sq)
    rows = sim.rows
    for name, series in rows.items():
        keys = list(series[0][2])
        out[f"obs_{name}_step"] = np.array([s for s, _, _ in series])
        for k in keys:
            out[f"obs_{name}_{k}"] = np.array([np.asarray(v[k], float) for _, _, v in series])
    if a.contacts:
        out["contacts"] = np.array(contacts, dtype=float).reshape(-1, 8)
        out["owners"] = np.array(owners)
    out["stats"] = np.array(json.dumps({"ranks": allstats, "wall": max(walls), "steps": a.steps,
                                        "setup": t_setup, "balance": getattr(sim, "balance", []),
                                        "n_mobile": int(out["counts"][-1]) if counts else
                                        int(merged["id"].size)}))
    np.savez(a.out, **out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
