"""Parallel scaling of the three scenes: 1 rank against 2 ranks (mpiexec), printed.

    python bench/scaling.py                      # the issue's sizes
    python bench/scaling.py --scene lj --steps 100
    python bench/scaling.py --quick              # small sizes, a smoke test
    python bench/scaling.py --scene dem --ceiling  # also the machine's own co-run ceiling

For each scene: particle-steps per second on 1 and on 2 ranks (wall time of the stepping,
the slowest rank; setup and numba compilation excluded: the timed steps follow
``WARMUP`` untimed ones and one rebuild of the neighbour lists, in which each process
loads its kernels from numba's cache, as ``bench/scenes.py`` does before its windows), the
parallel efficiency
(rate on 2 ranks / (2 x rate on 1 rank)), CPU seconds per rank, and the ghost traffic per
step against what a full-property exchange of the same ghosts would send (the saving from
sending only the properties the liveness pass marks as read across neighbours).

Sizes: Lennard-Jones 32,000 atoms (LAMMPS in.lj), DEM avalanche 10,800 grains plus the
wall grains, Gray-Scott 256 x 256 for 400 steps (the example's grid; 512 x 512 on the same
box breaks the stability limit at dt = 1 s). The machine has 2 cores shared with other
jobs: the load average is printed next to the figures, and wall-clock efficiency falls when
another job takes a core. So a second table splits each rank's CPU time of the stepping
into compute and communication (seconds inside MPI calls, waiting included, and packing,
from ``MPIExchange.times``), with the CPU efficiency it implies: a result that can be
judged under load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNNER = ROOT / "tests" / "mpi_runner.py"

SCENES = {
    # name: (runner scene, size overrides, steps, quick size, quick steps, params)
    "lj": ("lennard_jones", ["L=20"], 200, ["L=8"], 100, []),
    "dem": ("dem_avalanche_full", [], 1000, [], 50, []),
    "gs": ("gray_scott", ["G=256"], 400, ["G=64"], 40, []),
}


WARMUP = 3  # untimed steps before the timed ones (numba cache loads, first messages)


def mpiexec() -> str | None:
    cand = Path(sys.executable).parent / "mpiexec"
    return str(cand) if cand.exists() else shutil.which("mpiexec")


def run(scene, ranks, steps, size, params, workdir) -> dict:
    out = Path(workdir) / f"{scene}_{ranks}.npz"
    # --warmup: the first call of each kernel in a process loads it from numba's cache
    # (~20 ms per rank); the timed steps come after a few untimed ones and one rebuild of
    # the lists, on 1 and 2 ranks alike
    cmd = [sys.executable, str(RUNNER), scene, "--steps", str(steps), "--out", str(out),
           "--timing", "--warmup", str(WARMUP)]
    for s in size:
        cmd += ["--size", s]
    for p in params:
        cmd += ["--param", p]
    if ranks > 1:
        cmd = [mpiexec(), "-n", str(ranks), *cmd]
    env = {k: v for k, v in os.environ.items() if k not in ("PMI_RANK", "PMI_SIZE")}
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=workdir, timeout=3600)
    if p.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stdout}{p.stderr}")
    with np.load(out) as z:
        return json.loads(str(z["stats"]))


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=sorted(SCENES), action="append")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ceiling", action="store_true",
                    help="also time two independent 1-rank runs at once (no MPI between them): "
                         "the efficiency this machine allows two busy cores")
    a = ap.parse_args(argv)
    if mpiexec() is None:
        print("bench/scaling.py needs mpiexec: pip install 'ppme[mpi]'", file=sys.stderr)
        return 2
    names = a.scene or list(SCENES)
    rows = []
    splits = []
    ceilings = []
    with tempfile.TemporaryDirectory(prefix="ppme-scaling-") as tmp:
        for name in names:
            scene, size, steps, qsize, qsteps, params = SCENES[name]
            if a.quick:
                size, steps = qsize, qsteps
            steps = a.steps or steps
            load_before = load()
            # first short runs compile (numba cache) so that the timed runs do not
            run(scene, 1, 2, size, params, tmp)
            run(scene, 2, 2, size, params, tmp)
            one = run(scene, 1, steps, size, params, tmp)
            two = run(scene, 2, steps, size, params, tmp)
            n = one["n_mobile"]
            r1 = n * steps / one["wall"]
            r2 = n * steps / two["wall"]
            ranks = two["ranks"]
            ghost = sum(r["ghost_bytes"] for r in ranks) / steps
            full = sum(r["full_ghost_bytes"] for r in ranks) / steps
            if ghost == 0 and sum(r["halo_bytes"] for r in ranks):
                # grid stencils send one field per exchange (U, then V, at each rk stage); a
                # full-property exchange would send all 5 columns (pos x 2, id, U, V) of the
                # halo once per stage instead
                halo = sum(r["halo_bytes"] for r in ranks)
                exchanges = sum(r["halo_exchanges"] for r in ranks)
                per_field = halo / max(exchanges, 1)
                ghost = halo / steps
                full = per_field * (exchanges / steps) / 2 * 5
            rows.append((name, n, steps, r1, r2, r2 / (2 * r1), one["ranks"][0]["cpu"],
                         [r["cpu"] for r in ranks], ghost, full,
                         max(r["n_local"] for r in ranks) / (n / 2),
                         sum(r["migrated"] for r in ranks), load_before, load()))
            splits.append((name, one["ranks"][0], ranks))
            if a.ceiling:
                ceilings.append((name, co_run_ceiling(scene, steps, size, params, tmp)))
    print(f"{'scene':6} {'particles':>9} {'steps':>5} {'1 rank p-s/s':>13} {'2 ranks p-s/s':>14} "
          f"{'effic.':>7} {'cpu 1r':>7} {'cpu 2r (per rank)':>18} {'ghost B/step':>13} "
          f"{'full B/step':>12} {'saving':>7} {'imbal.':>6} {'migr.':>6}  load before/after")
    for (name, n, steps, r1, r2, eff, c1, c2, ghost, full, imb, migr, l0, l1) in rows:
        saving = f"{full / ghost:.2f}x" if ghost else "-"
        print(f"{name:6} {n:9d} {steps:5d} {r1:13.3g} {r2:14.3g} {eff:7.0%} {c1:7.2f} "
              f"{' / '.join(f'{c:.2f}' for c in c2):>18} {ghost:13.4g} {full:12.4g} "
              f"{saving:>7} {imb:6.3f} {migr:6d}  {l0} / {l1}")
    print(f"\n{os.cpu_count()} cores; load average now {load()} (1, 5, 15 min). "
          "Efficiency = 2-rank rate / (2 x 1-rank rate), wall time of the stepping.")
    print_split(splits)
    for name, (alone, pair) in ceilings:
        print(f"{name:6} machine ceiling: two independent 1-rank runs at once took "
              f"{' / '.join(f'{w:.3f}' for w in pair)} s against {alone:.3f} s for one alone "
              f"(mean of one before and one after): {alone / max(pair):.0%} of one alone")
    return 0


def co_run_ceiling(scene, steps, size, params, tmp) -> tuple[float, list[float]]:
    """Wall time of one 1-rank run alone (the mean of one before and one after) and of each
    of two 1-rank runs started together. Their ratio bounds what 2 ranks can reach here:
    on a VM whose cores slow down when both are busy, no decomposition does better."""
    import threading

    before = run(scene, 1, steps, size, params, tmp)["wall"]
    pair: dict[int, float] = {}

    def one_of_two(k: int) -> None:
        d = Path(tmp) / f"corun{k}"
        d.mkdir(exist_ok=True)
        pair[k] = run(scene, 1, steps, size, params, d)["wall"]

    threads = [threading.Thread(target=one_of_two, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    after = run(scene, 1, steps, size, params, tmp)["wall"]
    return (before + after) / 2, [pair[0], pair[1]]


# what each kind of communication time is (MPIExchange.times, ppme_runtime/mpi.py)
COMM_KINDS = (("wait_step", "step reduction + ghost refresh (waited together)"),
              ("wait_ghosts", "ghost refresh outside _sync"),
              ("wait_check", "non-finite check"), ("wait_halo", "grid halo rows"),
              ("pack", "packing ghost rows, own periodic images"),
              ("migrate", "migration + balance at rebuilds"),
              ("wait_rebuild", "ghost build exchange at rebuilds"))


def print_split(splits) -> None:
    """Per rank: CPU seconds of the stepping split into compute and communication (time
    inside MPI calls, waiting for the other rank included, plus packing). mpich waits by
    spinning, so a rank's CPU time includes its waits; the compute part is what the rank
    would need if communication were free, and ``cpu efficiency`` =
    1-rank CPU / (2 x the larger rank's compute CPU) is the bound a quiet machine can reach.
    "Without waits" keeps packing and migration (work a quiet machine still does) and takes
    out only the waits, which on a loaded machine are mostly the other rank descheduled."""
    print("\nper-rank split of the stepping (CPU s; wall s in brackets):")
    print(f"{'scene':6} {'rank':>4} {'owned':>7} {'step cpu':>9} {'compute':>9} {'comm':>9} "
          f"{'comm %':>7}  comm by kind (cpu s)")
    for name, one, ranks in splits:
        compute = []
        working = []  # CPU without the waits (packing and migration are work)
        for r, st in enumerate(ranks):
            cpu_by = st.get("comm", {}).get("cpu", {})
            wall_by = st.get("comm", {}).get("wall", {})
            comm_cpu = sum(v for k, v in cpu_by.items() if k != "rebuild_total")
            comm_wall = sum(v for k, v in wall_by.items() if k != "rebuild_total")
            comp = st["cpu"] - comm_cpu
            compute.append(comp)
            working.append(st["cpu"] - sum(v for k, v in cpu_by.items() if k.startswith("wait")))
            kinds = ", ".join(f"{k} {cpu_by[k]:.3f}" for k, _ in COMM_KINDS if cpu_by.get(k))
            print(f"{name:6} {r:4d} {st['n_local']:7d} {st['cpu']:9.3f} {comp:9.3f} "
                  f"{comm_cpu:9.3f} {comm_cpu / max(st['cpu'], 1e-12):7.1%}  {kinds}"
                  f"  [wall: step {st.get('wall', float('nan')):.3f}, comm {comm_wall:.3f}]")
        print(f"{name:6} 1-rank cpu {one['cpu']:.3f} s: cpu efficiency "
              f"{one['cpu'] / (2 * max(st['cpu'] for st in ranks)):.0%} (with waits), "
              f"{one['cpu'] / (2 * max(working)):.0%} (without waits), "
              f"{one['cpu'] / (2 * max(compute)):.0%} (compute only)")
    print("kinds: " + "; ".join(f"{k} = {v}" for k, v in COMM_KINDS))


if __name__ == "__main__":
    sys.exit(main())
